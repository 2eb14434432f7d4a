"""Video engine: probing (and refusing bad files), sampling, homography, risk memory, H.264 output, pipeline."""

from __future__ import annotations

import csv
import json
import os
from pathlib import Path

import av
import cv2
import numpy as np
import pytest

from app.ml.segmenter import Segmenter
from app.risk.tables import default_table
from app.video.memory import RiskMemory, estimate_homography
from app.video.pipeline import process_video
from app.video.probe import VideoError, is_video_name, probe_video
from app.video.sampling import iter_frames, sample_times
from app.video.writer import AnnotatedVideoWriter, compose_frame
from tests.conftest import SHARED, need_shared, texture

pytestmark = pytest.mark.video

W, H, N, FPS = 320, 240, 64, 16
PAN = (2, 1)  # camera pan per frame (x, y) in pixels
SAMPLE = SHARED / "data" / "video" / "nadir_junction.mp4"



def synthetic_frame(k: int, world: np.ndarray) -> np.ndarray:
    """Frame k: a view of ``world`` panned by k * PAN, with a bright square moving across it."""
    x0, y0 = k * PAN[0], k * PAN[1]
    gray = world[y0 : y0 + H, x0 : x0 + W]
    rgb = np.stack([gray, (gray * 0.8).astype(np.uint8), (gray * 0.6).astype(np.uint8)], axis=2).copy()
    sx, sy = 20 + 4 * k, 100
    rgb[sy : sy + 24, sx : sx + 24] = (250, 250, 250)
    return rgb


@pytest.fixture(scope="module")
def synthetic_video(tmp_path_factory) -> Path:
    """64 frames, 320x240, 16 fps (4 s), MPEG-4 Part 2 written by OpenCV."""
    path = tmp_path_factory.mktemp("video") / "moving.mp4"
    world = texture(W + N * PAN[0] + 8, H + N * PAN[1] + 8)
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), FPS, (W, H))
    assert vw.isOpened()
    for k in range(N):
        vw.write(cv2.cvtColor(synthetic_frame(k, world), cv2.COLOR_RGB2BGR))
    vw.release()
    return path


@pytest.fixture(scope="module")
def h264_video(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("video") / "h264.mp4"
    world = texture(W + N * PAN[0] + 8, H + N * PAN[1] + 8, seed=3)
    with AnnotatedVideoWriter(path, W, H, FPS) as w:
        for k in range(N):
            w.write(synthetic_frame(k, world))
    return path


# --- probing ------------------------------------------------------------------------------------------------

def test_probe_synthetic(synthetic_video):
    info = probe_video(synthetic_video)
    assert (info.codec, info.width, info.height, info.fps, info.frame_count) == ("mpeg4", W, H, FPS, N)
    assert info.duration_s == pytest.approx(N / FPS)
    with pytest.raises(VideoError, match="longer than"):
        probe_video(synthetic_video, max_duration_s=2.0)
    # frames over the pixel limit are refused from the stream header (images stop at 64 Mpx the same way)
    with pytest.raises(VideoError, match=r"frames of 320x240 have 76,800 pixels, over the limit of 76,799"):
        probe_video(synthetic_video, max_pixels=W * H - 1)
    assert probe_video(synthetic_video, max_pixels=W * H).width == W


def test_probe_mkv_without_frame_count(tmp_path):
    path = tmp_path / "clip.mkv"
    with av.open(str(path), "w") as c:
        s = c.add_stream("libx264", rate=10)
        s.width, s.height, s.pix_fmt = 64, 48, "yuv420p"
        for k in range(12):
            img = np.full((48, 64, 3), k * 20, np.uint8)
            for p in s.encode(av.VideoFrame.from_ndarray(img, format="rgb24")):
                c.mux(p)
        for p in s.encode():
            c.mux(p)
    info = probe_video(path)
    assert info.frame_count == 12 and info.codec == "h264" and info.fps == 10
    avi = tmp_path / "clip.avi"
    vw = cv2.VideoWriter(str(avi), cv2.VideoWriter_fourcc(*"MJPG"), 10, (64, 48))
    for k in range(9):
        vw.write(np.full((48, 64, 3), k * 20, np.uint8))
    vw.release()
    assert (probe_video(avi).codec, probe_video(avi).frame_count) == ("mjpeg", 9)
    assert is_video_name("a.MOV") and is_video_name("b.mkv") and not is_video_name("c.png")


def test_corrupt_files_are_refused(tmp_path, h264_video):
    rnd = tmp_path / "random.mp4"
    rnd.write_bytes(np.random.default_rng(0).integers(0, 256, 20000, dtype=np.uint8).tobytes())
    empty = tmp_path / "empty.mp4"
    empty.write_bytes(b"")
    text = tmp_path / "notes.mov"
    text.write_text("this is not a video\n" * 100)
    data = h264_video.read_bytes()  # moov first (+faststart): the index claims all 64 frames
    half = tmp_path / "truncated.mp4"
    half.write_bytes(data[: len(data) // 2])
    head = tmp_path / "head.mp4"
    head.write_bytes(data[:2000])
    for path, why in [(rnd, "not a readable video"), (empty, "empty"), (text, "not a readable video"),
                      (half, "truncated"), (head, "cannot be decoded|not a readable|truncated"),
                      (tmp_path / "missing.mp4", "not found")]:
        with pytest.raises(VideoError, match=why) as e:
            probe_video(path)
        assert path.name in str(e.value)
    assert probe_video(half, allow_truncated=True).frame_count < N


# --- sampling -----------------------------------------------------------------------------------------------

def test_sample_times(synthetic_video):
    info = probe_video(synthetic_video)
    two = sample_times(info)  # default 2 frames/s
    assert [i for i, _ in two] == list(range(0, N, 8)) and [t for _, t in two] == [k * 0.5 for k in range(8)]
    every = sample_times(info, None)
    assert len(every) == N and every[-1] == (N - 1, (N - 1) / FPS)
    assert sample_times(info, 2.0, start_s=1.0, end_s=2.5) == [(16, 1.0), (24, 1.5), (32, 2.0)]
    assert [i for i, _ in sample_times(info, None, 1.0, 1.5)] == list(range(16, 24))
    assert len(sample_times(info, 100.0)) == N  # above the video's rate: every frame
    for bad in [dict(start_s=5.0), dict(start_s=2.0, end_s=1.0), dict(start_s=-1.0)]:
        with pytest.raises(ValueError):
            sample_times(info, 2.0, **bad)


def test_iter_frames_sequential(synthetic_video):
    got = list(iter_frames(synthetic_video, [0, 8, 63]))
    assert [(i, t) for i, t, _ in got] == [(0, 0.0), (8, 0.5), (63, 63 / FPS)]
    world = texture(W + N * PAN[0] + 8, H + N * PAN[1] + 8)
    for i, _, rgb in got:
        assert rgb.shape == (H, W, 3)
        assert np.abs(rgb.astype(int) - synthetic_frame(i, world)).mean() < 8  # lossy codec, right frame


# --- homography and memory ----------------------------------------------------------------------------------

def test_homography_recovers_translation():
    world = texture(500, 400, seed=1)
    dx, dy = 9, -6
    prev = world[50 : 50 + H, 60 : 60 + W]
    cur = world[50 - dy : 50 - dy + H, 60 - dx : 60 - dx + W]  # content moves by (dx, dy)
    h = estimate_homography(prev, cur)
    assert h is not None
    pts = cv2.perspectiveTransform(np.float32([[[0, 0]], [[W, 0]], [[W, H]], [[0, H]], [[160, 120]]]), h)
    expected = np.float32([[0, 0], [W, 0], [W, H], [0, H], [160, 120]]) + [dx, dy]
    assert np.abs(pts.reshape(-1, 2) - expected).max() < 1.5
    flat = np.full((H, W), 128, np.uint8)
    assert estimate_homography(flat, flat) is None  # no features: no alignment


def test_memory_keeps_person_where_it_was():
    world = texture(W + 40, H + 40, seed=2)
    mem = RiskMemory(window=2, decay=0)
    d = (6, 3)  # camera moves right/down by d each frame, so the ground moves by -d in the image

    def frame(k):
        return world[k * d[1] : k * d[1] + H, k * d[0] : k * d[0] + W]

    risk0 = np.ones((H, W), np.uint8)
    risk0[100:120, 100:120] = 5  # a person at ground position (100, 100) in frame 0
    out0 = mem.update(risk0, frame(0))
    assert (out0 == risk0).all() and mem.last is None
    empty = np.ones((H, W), np.uint8)  # the person has gone (walked off / occluded)
    out1 = mem.update(empty, frame(1))
    assert mem.last.homography is not None and mem.last.inliers >= 15
    # in frame 1 the ground position (100, 100) is at (100 - 6, 100 - 3)
    assert (out1[100 - 3 + 1 : 120 - 3 - 1, 100 - 6 + 1 : 120 - 6 - 1] == 5).all()
    assert (out1 == 5).sum() == pytest.approx(400, abs=45)
    assert out1[0:60, 0:60].max() == 1  # nothing remembered elsewhere
    out2 = mem.update(empty, frame(2))
    assert (out2[100 - 6 + 1 : 120 - 6 - 1, 100 - 12 + 1 : 120 - 12 - 1] == 5).all()
    out3 = mem.update(empty, frame(3))  # age 3 > window 2: forgotten
    assert out3.max() == 1


def test_memory_decay_and_given_homography():
    mem = RiskMemory(window=5, decay=1)
    gray = np.zeros((40, 40), np.uint8)
    risk = np.zeros((40, 40), np.uint8)
    risk[10:20, 10:20] = 5
    shift = np.array([[1, 0, 4], [0, 1, 0], [0, 0, 1]], np.float64)
    mem.update(risk, gray)
    zero = np.zeros_like(risk)
    out = mem.update(zero, gray, homography=shift)
    assert out[15, 18] == 4 and out[15, 12] == 0  # moved by 4 px, one level lost
    out = mem.update(zero, gray, homography=shift)
    assert out[15, 22] == 3 and out.max() == 3


# --- writer and pipeline ------------------------------------------------------------------------------------

def test_compose_frame_even_and_labelled():
    rgb = np.full((241, 321, 3), 100, np.uint8)
    risk = np.zeros((241, 321), np.uint8)
    risk[:, 160:] = 5
    one = compose_frame(rgb, risk, 1.5, 3)
    two = compose_frame(rgb, risk, 1.5, 3, remembered=risk, max_width=400)
    assert one.shape[0] % 2 == 0 and one.shape[1] % 2 == 0
    assert two.shape[1] <= 400 and two.shape[1] % 2 == 0 and two.shape[0] % 2 == 0


def _open_video(path: Path) -> tuple[str, str, int]:
    with av.open(str(path)) as c:
        s = c.streams.video[0]
        return s.codec_context.name, s.codec_context.pix_fmt, sum(1 for _ in c.decode(s))


def test_pipeline_synthetic_and_resume(synthetic_video, tiny_model, tmp_path):
    seg = Segmenter.from_path(tiny_model, threads=1)
    table = default_table()
    calls = []
    summary = process_video(synthetic_video, seg, table, tmp_path / "full", rate_fps=4.0,
                            on_frame=lambda d, t, fr: calls.append((d, t, fr.index)))
    assert summary["status"] == "done" and summary["done"] == summary["total"] == 16
    assert "path" not in summary["video"] and str(synthetic_video.parent) not in json.dumps(summary)  # issue 35
    assert calls == [(k + 1, 16, 4 * k) for k in range(16)]
    out = tmp_path / "full"
    assert sorted(p.name for p in out.iterdir()) == ["annotated.mp4", "shares.csv", "shares.json"]
    assert _open_video(out / "annotated.mp4") == ("h264", "yuv420p", 16)
    rows = list(csv.DictReader((out / "shares.csv").read_text().splitlines()))
    assert len(rows) == 16 and rows[1]["frame_index"] == "4" and float(rows[1]["t_s"]) == 0.25
    for r in rows:
        raw = [float(r[f"raw_share_{lv}"]) for lv in range(6)]
        mem = [float(r[f"remembered_share_{lv}"]) for lv in range(6)]
        assert sum(raw) == pytest.approx(1, abs=1e-4) and sum(mem) == pytest.approx(1, abs=1e-4)
        assert int(r["remembered_max_level"]) >= int(r["raw_max_level"])
    full = json.loads((out / "shares.json").read_text())
    assert len(full["frames"]) == 16 and full["video"]["frame_count"] == N
    assert sum(f["aligned"] for f in full["frames"][1:]) >= 12  # the panning texture aligns

    # cancel after 5 frames (segments of 2), then resume: same results as the uninterrupted run
    part = tmp_path / "part"
    n = {"k": 0}

    def cancel():
        n["k"] += 1
        return n["k"] > 5

    s1 = process_video(synthetic_video, seg, table, part, rate_fps=4.0, should_cancel=cancel, chunk_frames=2)
    assert s1["status"] == "cancelled" and s1["done"] == 5
    assert not (part / "annotated.mp4").exists()
    seen = []
    s2 = process_video(synthetic_video, seg, table, part, rate_fps=4.0, chunk_frames=2, resume_from=5,
                       on_frame=lambda d, t, fr: seen.append(d))
    assert s2["status"] == "done" and s2["resumed_from"] == 5 and seen == list(range(6, 17))
    resumed = json.loads((part / "shares.json").read_text())["frames"]
    for a, b in zip(full["frames"], resumed, strict=True):
        assert (a["index"], a["raw_shares"], a["remembered_shares"]) == (b["index"], b["raw_shares"],
                                                                        b["remembered_shares"])
    assert _open_video(part / "annotated.mp4") == ("h264", "yuv420p", 16)
    assert not (part / ".video-work").exists()


def test_resume_joins_segments_encoded_with_different_delays(synthetic_video, tiny_model, tmp_path):
    """A 2-frame first segment has no B-frames, the next one has: their joined timestamps still increase."""
    seg = Segmenter.from_path(tiny_model, threads=1)
    n = {"k": 0}

    def cancel():
        n["k"] += 1
        return n["k"] > 2

    s1 = process_video(synthetic_video, seg, default_table(), tmp_path, rate_fps=4.0, should_cancel=cancel)
    assert s1["status"] == "cancelled" and s1["done"] == 2
    s2 = process_video(synthetic_video, seg, default_table(), tmp_path, rate_fps=4.0, resume_from=2)
    assert s2["status"] == "done" and s2["resumed_from"] == 2
    assert _open_video(tmp_path / "annotated.mp4") == ("h264", "yuv420p", 16)


def test_pipeline_time_range_without_memory(synthetic_video, tiny_model, tmp_path):
    seg = Segmenter.from_path(tiny_model, threads=1)
    summary = process_video(synthetic_video, seg, default_table(), tmp_path, rate_fps=None, start_s=1.0,
                            end_s=1.5, memory=None)
    assert summary["total"] == 8 and summary["remembered"] is None and summary["output_fps"] == FPS
    frames = json.loads((tmp_path / "shares.json").read_text())["frames"]
    assert [f["index"] for f in frames] == list(range(16, 24))
    assert _open_video(tmp_path / "annotated.mp4") == ("h264", "yuv420p", 8)
    with pytest.raises(VideoError, match="start_s"):
        process_video(synthetic_video, seg, default_table(), tmp_path, start_s=10.0)


def test_shared_sample_end_to_end(tiny_model, tmp_path):
    need_shared(SAMPLE)
    info = probe_video(SAMPLE)
    assert (info.codec, info.width, info.height, info.fps, info.frame_count) == ("h264", 1920, 1080, 25.0, 177)
    seg = Segmenter.from_path(tiny_model, threads=1)
    summary = process_video(SAMPLE, seg, default_table(), tmp_path, rate_fps=2.0, memory=RiskMemory(window=4))
    assert summary["status"] == "done" and summary["total"] == 15
    assert _open_video(tmp_path / "annotated.mp4") == ("h264", "yuv420p", 15)
    frames = json.loads((tmp_path / "shares.json").read_text())["frames"]
    assert [f["index"] for f in frames][:3] == [0, 12, 25]
    assert sum(bool(f["aligned"]) for f in frames[1:]) >= 10  # real footage aligns frame to frame
    assert os.path.getsize(tmp_path / "shares.csv") > 0
