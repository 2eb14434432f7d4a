"""The annotator's inbox (issue 38): what awaits one labeller (their rejected labels with the reviewer's comment,
their drafts, their submitted labels, the unlabelled images most uncertain first), drafts submitted in one batch
(all or none), a save that changes no pixel makes no version, a rejected label is not submitted again as it
was. Real app (TestClient), real SQLite file, the tiny real ONNX model."""

from __future__ import annotations

from tests.web.test_labels_api import api, as_, prediction_ids, save, upload  # noqa: F401  (the fixture)


def _labels(api, media_id):  # noqa: F811
    return api.get(f"/api/media/{media_id}/labels", **as_("analyst")).json()


def test_a_save_that_changes_nothing_makes_no_version(api):  # noqa: F811
    _, media_id, pred_id = upload(api, "same.png")
    pred = prediction_ids(api, media_id)
    r = save(api, media_id, pred, f"prediction:{pred_id}")
    assert r.status_code == 409 and f"no pixel differs from prediction {pred_id}" in r.json()["detail"], r.text
    assert "latest" not in r.json() and _labels(api, media_id) == []
    ids = pred.copy()
    ids[5:15, 5:25] = 15
    v1 = save(api, media_id, ids, f"prediction:{pred_id}").json()
    r = save(api, media_id, ids, f"label:{v1['id']}")
    assert r.status_code == 409 and "no pixel differs from v1" in r.json()["detail"]
    ids[0, 0] = 255 if ids[0, 0] != 255 else 0  # one pixel is a change
    assert save(api, media_id, ids, f"label:{v1['id']}").json()["version"] == 2
    assert [v["version"] for v in _labels(api, media_id)] == [1, 2]


def test_the_inbox_lists_rejected_drafts_submitted_and_the_uncertain_queue(api):  # noqa: F811
    media = [upload(api, f"{k}.png", seed=k) for k in range(4)]
    saved = []
    for _, media_id, pred_id in media[:3]:
        ids = prediction_ids(api, media_id)
        ids[10:20, 10:30] = 15
        saved.append(save(api, media_id, ids, f"prediction:{pred_id}").json())
    rejected, submitted, draft = saved
    for label in (rejected, submitted):
        assert api.post(f"/api/labels/{label['id']}/submit", **as_("annotator")).status_code == 200
    r = api.post(f"/api/labels/{rejected['id']}/review", json={"decision": "reject", "comment": "the van is a car"},
                 **as_("analyst"))
    assert r.json()["status"] == "rejected"
    assert api.post(f"/api/labels/{rejected['id']}/submit", **as_("annotator")).status_code == 409  # as it was

    box = api.get("/api/inbox", **as_("annotator")).json()
    (rej,) = box["rejected"]
    assert (rej["label_id"], rej["reviewer"], rej["comment"]) == (rejected["id"], "analyst", "the van is a car")
    assert rej["url"] == f"/media/{rejected['media_id']}?compare={rejected['id']}"
    assert [d["label_id"] for d in box["drafts"]] == [draft["id"]] and box["drafts"][0]["propagated_from"] is None
    assert [s["label_id"] for s in box["submitted"]] == [submitted["id"]]
    unlabelled = media[3][1]
    assert [q["media_id"] for q in box["queue"]] == [unlabelled]  # the only image nobody labelled
    score = api.get(f"/api/media/{unlabelled}", **as_("annotator")).json()["review"]["score"]
    assert box["queue"][0]["score"] == score and box["queue"][0]["url"] == f"/media/{unlabelled}?order=uncertainty"
    assert api.get("/api/inbox", **as_("analyst")).json()["rejected"] == []  # one's own work only
    assert api.get("/api/inbox", **as_("regulator")).status_code == 403
    page = api.get("/inbox", **as_("annotator"))
    assert page.status_code == 200 and "the van is a car" in page.text


def test_drafts_are_submitted_in_one_batch_all_or_none(api):  # noqa: F811
    drafts = []
    for k in range(3):
        _, media_id, pred_id = upload(api, f"b{k}.png", seed=k)
        ids = prediction_ids(api, media_id)
        ids[k:k + 10, 10:30] = 15
        drafts.append(save(api, media_id, ids, f"prediction:{pred_id}").json()["id"])
    theirs = drafts[2]
    r = api.post("/api/labels/submit", json={"label_ids": drafts}, **as_("analyst"))  # not the analyst's drafts
    assert r.status_code == 409 and "annotator's draft" in r.json()["detail"]
    assert api.post(f"/api/labels/{theirs}/submit", **as_("annotator")).status_code == 200
    r = api.post("/api/labels/submit", json={"label_ids": drafts}, **as_("annotator"))
    assert r.status_code == 409 and "only a draft" in r.json()["detail"]  # the third is submitted already
    statuses = {d["label_id"]: d for d in api.get("/api/inbox", **as_("annotator")).json()["drafts"]}
    assert set(statuses) == set(drafts[:2])  # nothing of the refused batch was submitted
    r = api.post("/api/labels/submit", json={"label_ids": drafts[:2]}, **as_("annotator"))
    assert r.status_code == 200 and [x["status"] for x in r.json()] == ["submitted", "submitted"]
    assert api.get("/api/inbox", **as_("annotator")).json()["drafts"] == []
    assert api.post("/api/labels/submit", json={"label_ids": []}, **as_("annotator")).status_code == 422
    assert api.post("/api/labels/submit", json={"label_ids": [10**9]}, **as_("annotator")).status_code == 404


def test_an_analyst_assigns_images_to_a_labeller_and_the_inbox_keeps_them_until_submitted(api):  # noqa: F811
    (_, first, pred_id), (_, second, _) = upload(api, "a1.png"), upload(api, "a2.png", seed=1)
    put = lambda mid, who, role="analyst": api.put(f"/api/media/{mid}/assignee", json={"username": who},  # noqa: E731
                                                   **as_(role))
    assert put(first, "annotator").json() == {"media_id": first, "assignee": "annotator"}
    assert put(second, "annotator").status_code == 200
    assert put(second, "annotator", role="annotator").status_code == 403  # analysts and admins assign
    r = put(first, "regulator")
    assert r.status_code == 422 and "not an active user who labels" in r.json()["detail"]
    assert put(first, "nobody-here").status_code == 422
    box = api.get("/api/inbox", **as_("annotator")).json()
    assert [a["media_id"] for a in box["assigned"]] == [first, second] and box["queue"] == []  # assigned: not queued
    assert api.get(f"/api/media/{first}", **as_("annotator")).json()["assignee"] == "annotator"

    ids = prediction_ids(api, first)
    ids[0:8, 0:8] = 15
    label = save(api, first, ids, f"prediction:{pred_id}").json()
    assert [a["media_id"] for a in api.get("/api/inbox", **as_("annotator")).json()["assigned"]] == [first, second]
    api.post(f"/api/labels/{label['id']}/submit", **as_("annotator"))  # submitted: no longer waiting on them
    assert [a["media_id"] for a in api.get("/api/inbox", **as_("annotator")).json()["assigned"]] == [second]
    assert put(second, None).json()["assignee"] is None
    box = api.get("/api/inbox", **as_("annotator")).json()
    assert box["assigned"] == [] and [q["media_id"] for q in box["queue"]] == [second]
    events = api.get("/api/audit?object_type=media", **as_("admin")).json()
    assigned = {(e["object_id"], e["before"], e["after"]) for e in events if e["action"] == "media.assign"}
    assert assigned == {(str(first), None, "annotator"), (str(second), None, "annotator"),
                        (str(second), "annotator", None)}
