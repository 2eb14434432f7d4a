"""Migration 0015 on data: frames of earlier runs become frame media (an opened one is kept, with its labels
re-pointed to the prediction of the frame it was opened from; a duplicate of one frame is kept detached), each
frame row gets its prediction, and the downgrade puts the files back on the frame rows and the JSON link back on
the labelled frame media. On SQLite and PostgreSQL."""

from __future__ import annotations

import json

import pytest
from alembic import command
from alembic.config import Config
from sqlalchemy import text

from app.db import MIGRATIONS_DIR, make_engine, upgrade
from app.storage import Storage
from tests.web.test_postgres import BACKENDS, _url, pg_url  # noqa: F401  (the fixture)

SHA = {k: k * 32 for k in ("aa", "bb", "cc", "dd")}
OLD_LINK = {"video_media_id": 1, "video_filename": "clip.mp4", "prediction_id": 10, "frame_id": 2, "position": 1,
            "index": 2, "t_s": 0.25}
NOTE = {"version": 1, "from_media_id": 9, "by": "annotator"}


def _media(conn, mid: int, kind: str, filename: str, video: dict | None) -> None:
    param = "CAST(:video AS JSON)" if conn.dialect.name == "postgresql" else ":video"
    conn.execute(text("INSERT INTO media (id, flight_id, kind, filename, mime, width, height, size_bytes, sha256, "
                      "preview_sizes, altitude_m, video, created_at) VALUES (:id, 1, :kind, :fn, 'image/jpeg', 16, "
                      f"12, 5, :sha, '[]', 30.0, {param}, '2026-01-01')"),
                 {"id": mid, "kind": kind, "fn": filename, "sha": SHA["aa"],
                  "video": None if video is None else json.dumps(video)})


def _prediction(conn, pid: int, media_id: int) -> None:
    conn.execute(text("INSERT INTO prediction (id, media_id, status, model_name, mask_sha256, confidence_sha256, "
                      "class_shares, created_at, finished_at) VALUES (:id, :m, 'done', 'tiny', :mask, :conf, "
                      "'[1.0]', '2026-01-01', '2026-01-02')"), {"id": pid, "m": media_id, "mask": SHA["bb"],
                                                               "conf": SHA["cc"]})


def _frame(conn, fid: int, run: int, position: int, index: int) -> None:
    conn.execute(text("INSERT INTO frame (id, media_id, prediction_id, position, \"index\", t_s, width, height, "
                      "image_sha256, preview_sizes, mask_sha256, confidence_sha256, class_shares, raw_shares, "
                      "raw_max, created_at) VALUES (:id, 1, :run, :pos, :idx, :t, 16, 12, :img, '[]', :mask, "
                      ":conf, '[0.5, 0.5]', '[1.0]', 2, '2026-01-01')"),
                 {"id": fid, "run": run, "pos": position, "idx": index, "t": index / 8, "img": SHA["aa"],
                  "mask": SHA["dd"] if run == 11 else SHA["bb"], "conf": SHA["cc"]})


def _json(value) -> object:
    return json.loads(value) if isinstance(value, str) else value  # SQLite gives the text, psycopg the value


@pytest.mark.parametrize("backend", BACKENDS)
def test_frames_and_opened_frame_media_move_to_frame_media_and_back(backend, request, tmp_path):
    url = _url(backend, request, tmp_path)
    storage = Storage(tmp_path / "files")
    storage.put("image", b"jpeg!", ext=".jpg", name=SHA["aa"])
    upgrade(url)
    cfg = Config()
    cfg.set_main_option("script_location", str(MIGRATIONS_DIR))
    cfg.attributes["engine"] = engine = make_engine(url)
    command.downgrade(cfg, "0014")
    with engine.begin() as conn:
        conn.execute(text("INSERT INTO flight (id, name, notes, created_at) VALUES (1, 'f', '', '2026-01-01')"))
        _media(conn, 1, "video", "clip.mp4", {"fps": 8.0})
        _prediction(conn, 10, 1)
        _prediction(conn, 11, 1)  # a second run
        _frame(conn, 1, 10, 0, 0)
        _frame(conn, 2, 10, 1, 2)
        _frame(conn, 3, 11, 0, 2)  # the second run samples frame 2 again
        _media(conn, 2, "frame", "clip_media1_frame000002_t0000.250s.jpg", OLD_LINK | {"propagated": NOTE})
        _prediction(conn, 12, 2)
        conn.execute(text("INSERT INTO label (id, media_id, version, prediction_id, mask_sha256, author, "
                          "created_at, changed_share, labelled_share, status) VALUES (1, 2, 1, 12, :sha, 'a', "
                          "'2026-01-03', 0.1, 1.0, 'draft')"), {"sha": SHA["dd"]})
        _media(conn, 3, "frame", "clip_media1_frame000002_t0000.250s.jpg", OLD_LINK)  # a duplicate, opened twice
        _prediction(conn, 13, 3)
        if conn.dialect.name == "postgresql":  # the explicit ids above: move the sequences past them
            for table in ("flight", "media", "prediction", "frame", "label"):
                conn.execute(text(f"SELECT setval(pg_get_serial_sequence('{table}', 'id'), "
                                  f"(SELECT max(id) FROM {table}))"))
    engine.dispose()

    upgrade(url, files_dir=storage.root)
    engine = make_engine(url)
    with engine.connect() as conn:
        frames = {r.id: r for r in conn.execute(text("SELECT * FROM media WHERE kind = 'frame'"))}
        assert {m: (r.video_media_id, r.frame_index) for m, r in frames.items()} == {2: (1, 2), 3: (1, None),
                                                                                    4: (1, 0)}
        assert _json(frames[2].video) == {"propagated": NOTE} and _json(frames[3].video) is None
        new = frames[4]
        assert (new.filename, new.size_bytes, new.sha256, new.altitude_m) == (
            "clip_media1_frame000000_t0000.000s.jpg", 5, SHA["aa"], 30.0)
        rows = {r.id: r for r in conn.execute(text("SELECT * FROM frame"))}
        assert {f: (r.video_media_id, r.media_id) for f, r in rows.items()} == {1: (1, 4), 2: (1, 2), 3: (1, 2)}
        preds = {r.id: r for r in conn.execute(text("SELECT * FROM prediction WHERE media_id != 1"))}
        assert 12 not in preds and 13 in preds  # the opened media's own prediction replaced; the duplicate's kept
        assert (preds[rows[2].frame_prediction_id].mask_sha256, preds[rows[3].frame_prediction_id].mask_sha256) == (
            SHA["bb"], SHA["dd"])
        assert rows[2].frame_prediction_id < rows[3].frame_prediction_id  # the newest run's is the latest
        assert conn.execute(text("SELECT prediction_id FROM label")).scalar() == rows[2].frame_prediction_id
        assert {r.media_id for r in preds.values()} == {2, 3, 4}
    cfg.attributes["engine"] = engine
    command.downgrade(cfg, "0014")
    with engine.connect() as conn:
        kept = {r.id: r for r in conn.execute(text("SELECT * FROM media WHERE kind = 'frame'"))}
        assert set(kept) == {2}  # the labelled frame media stays, with its link; the others go
        link = _json(kept[2].video)
        assert link == {"video_media_id": 1, "video_filename": "clip.mp4", "prediction_id": 11, "frame_id": 3,
                        "position": 0, "index": 2, "t_s": 0.25, "propagated": NOTE}
        back = {r.id: r for r in conn.execute(text("SELECT * FROM frame"))}
        assert {f: (r.media_id, r.image_sha256, r.mask_sha256, r.width) for f, r in back.items()} == {
            1: (1, SHA["aa"], SHA["bb"], 16), 2: (1, SHA["aa"], SHA["bb"], 16), 3: (1, SHA["aa"], SHA["dd"], 16)}
    upgrade(url)  # and up again
    engine.dispose()
