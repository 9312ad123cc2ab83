"""The app's HTTP API through Starlette's test client: session token, host check, labels saved
with a version check, malformed requests answered 4xx with nothing written, no traversal."""

from __future__ import annotations

import numpy as np
import pytest
from starlette.testclient import TestClient

from mbw.cli.label import build_state
from mbw.io.zoo import load_zoo
from mbw.label.priors import PriorService
from mbw.label.server import create_app
from mbw.prior import PriorConfig, PriorModelConfig, PriorTrainingConfig

STATES: list = []


@pytest.fixture(autouse=True)
def _join_training_threads():
    yield
    while STATES:  # a prior still training at interpreter exit would abort it
        STATES.pop().priors.wait(120)


def quick_priors() -> PriorService:
    """A prior that trains in a second or two (the tests check the plumbing, not its accuracy)."""
    cfg = PriorConfig(seed=0, model=PriorModelConfig(dims=(48, 24)),
                      training=PriorTrainingConfig(candidate_weight=0.0, max_steps=100, steps_per_epoch=20,
                                                   batch_size=16))
    return PriorService(min_frames=4, config=cfg)


def client(root, run=None):
    state = build_state(root, run, priors=quick_priors())
    STATES.append(state)
    c = TestClient(create_app(state), base_url="http://127.0.0.1")
    return c, state


def authed(root, run=None):
    c, state = client(root, run)
    assert c.get(f"/api/info?token={state.token}").status_code == 200  # sets the cookie
    return c, state


def empty(P: int = 20) -> list:
    return [[None] * P for _ in range(2)]


def test_token_required(root) -> None:
    c, state = client(root)
    for path in ("/", "/label", "/api/info", "/api/frame/0", "/api/image/0/0.jpg", "/static/labeler.js"):
        r = c.get(path)
        assert r.status_code == 403 and "token" in r.json()["error"], path
    assert c.get("/api/info?token=wrong").status_code == 403
    assert c.put("/api/frame/0", json={"version": "none", "W": empty()}).status_code == 403
    assert c.get(f"/label?token={state.token}").status_code == 200
    assert c.get("/api/info").status_code == 200  # the cookie from the page carries the token
    r = c.get(f"/api/info?token={state.token}", headers={"host": "evil.example:80"})
    assert r.status_code == 400  # only 127.0.0.1 and localhost are served (DNS rebinding)
    assert not (root / "annot").exists()


def test_label_a_frame_and_conflict(root) -> None:
    c, _ = authed(root)
    f = c.get("/api/frame/4").json()
    W = empty()
    W[0][0] = [10.5, 20.0]
    r = c.put("/api/frame/4", json={"version": f["version"], "W": W})
    assert r.status_code == 200
    assert load_zoo(root / "annot").W_gt[4, 0, 0].tolist() == [10.5, 20.0]
    stale = c.put("/api/frame/4", json={"version": f["version"], "W": empty()})
    assert stale.status_code == 409
    assert stale.json()["W"][0][0] == [10.5, 20.0] and stale.json()["version"] == r.json()["version"]
    assert load_zoo(root / "annot").W_gt[4, 0, 0].tolist() == [10.5, 20.0]
    assert c.get("/api/info").json()["labeled"] == [4]


@pytest.mark.parametrize(
    "body",
    [b"{not json", b"[1, 2]", b'{"W": []}', b'{"version": "x", "W": [[null]]}',
     b'{"version": 3, "W": null}', b'{"version": "x", "W": [[["a", 1]]]}'],
)
def test_malformed_requests_write_nothing(root, body) -> None:
    c, _ = authed(root)
    r = c.put("/api/frame/0", content=body, headers={"content-type": "application/json"})
    assert r.status_code == 400 and r.json()["error"]
    assert not (root / "annot").exists()


def test_out_of_range_and_traversal(root) -> None:
    c, _ = authed(root)
    W = empty()
    W[1][2] = [10000.0, 5.0]
    v = c.get("/api/frame/0").json()["version"]
    r = c.put("/api/frame/0", json={"version": v, "W": W})
    assert r.status_code == 400 and "outside" in r.json()["error"]
    assert c.get("/api/frame/40").status_code == 400
    assert c.get("/api/frame/-1").status_code == 404
    assert c.get("/api/image/2/0.jpg").status_code == 404
    assert c.get("/api/image/0/0.jpg?w=abc").status_code == 400
    for path in ("/static/../server.py", "/static/%2e%2e/server.py", "/static/..%2f..%2fserver.py",
                 "/api/image/0/..%2f..%2fskeleton.json"):
        r = c.get(path)
        assert r.status_code == 404 and b"create_app" not in r.content, path
    assert not (root / "annot").exists()


def test_images(root) -> None:
    c, _ = authed(root)
    full = c.get("/api/image/1/3.jpg")
    assert full.status_code == 200 and full.content == (root / "images" / "CAM_2" / "0003.jpg").read_bytes()
    thumb = c.get("/api/image/1/3.jpg?w=40")
    assert thumb.headers["content-type"] == "image/jpeg" and thumb.content[:3] == b"\xff\xd8\xff"


def test_skeleton_defined_in_the_app_then_labels(root) -> None:
    (root / "skeleton.json").unlink()
    c, _ = authed(root)
    assert c.get("/api/info").json()["skeleton"] is None
    assert c.put("/api/frame/0", json={"version": "none", "W": empty(2)}).status_code == 400
    bad = c.put("/api/skeleton", json={"names": ["a", "a"]})
    assert bad.status_code == 400
    r = c.put("/api/skeleton", json={"names": ["head", "tail"], "bones": [[0, 1]], "pairs": []})
    assert r.status_code == 200 and (root / "skeleton.json").exists()
    v = c.get("/api/frame/0").json()["version"]
    assert c.put("/api/frame/0", json={"version": v, "W": [[[1, 2], None], [None, None]]}).status_code == 200


def test_pick_and_selection(root) -> None:
    import time

    c, state = authed(root)
    for _ in range(100):
        r = c.get("/api/pick").json()
        if r["state"] == "done":
            break
        time.sleep(0.05)
    assert r["state"] == "done" and len(r["frames"]) == 3 and r["selection"] is None
    assert c.get("/api/info").json()["selection"] == r["frames"]
    assert c.put("/api/selection", json={"frames": [5, 1]}).json()["selection"] == [1, 5]
    assert c.put("/api/selection", json={"frames": ["5"]}).status_code == 400
    assert c.get("/api/info").json()["selection"] == [1, 5]


def test_suggestions_once_enough_frames(scene, root) -> None:
    sc, _ = scene
    c, state = authed(root)
    for i in (0, 6, 12, 18):
        v = c.get(f"/api/frame/{i}").json()["version"]
        assert c.put(f"/api/frame/{i}", json={"version": v, "W": sc.W[i].tolist()}).status_code == 200
    state.priors.wait(120)
    assert state.priors.state == "ready"
    W = np.full((2, 20, 2), np.nan)
    W[0] = sc.W[25, 0]
    W[1, :6] = sc.W[25, 1, :6]
    v = c.get("/api/frame/25").json()["version"]
    payload = [[None if np.isnan(p).any() else p.tolist() for p in view] for view in W]
    c.put("/api/frame/25", json={"version": v, "W": payload})
    s = c.get("/api/suggest/25").json()
    assert s["source"] == ["prior", "prior"] and s["prior"]["state"] == "ready"
    ghost = np.array([[np.nan, np.nan] if p is None else p for p in s["W"][1]])
    assert np.isfinite(ghost[6:]).all() and np.isnan(ghost[:6]).all()


def test_review_api(root, run_dir) -> None:
    c, _ = authed(root, run_dir)
    r = c.get("/api/review").json()
    assert r["rows"][0]["frame"] in range(10, 15) and len(r["accepted"]) == 2 and len(r["accepted"][0]) == 40
    assert r["rows"][0]["residual"] == pytest.approx(0.2)  # frames_to_label.csv's column, the worst sample's
    assert "--data.root" in r["command"]
    f = c.get("/api/frame/12").json()
    assert f["run"]["status"][1][0] == "rejected" and f["W"][1][0] is None
    s = c.get("/api/suggest/12").json()
    assert s["source"] == ["run", "run"]  # no clicks yet: the run's labels are the proposals
    c2, _ = authed(root)
    assert c2.get("/api/review").status_code == 404


def test_the_runs_detector_proposes_in_views_not_known_yet(scene, root, run_dir, detector_checkpoint) -> None:
    sc, _ = scene
    detector_checkpoint(run_dir / "detector.ckpt", sc.skeleton)
    c, state = authed(root, run_dir)
    assert state.detector is not None
    c.get("/api/frame/12")  # the first display starts the detector
    s = c.get("/api/suggest/12").json()
    assert s["source"] == ["detector", "detector"]
    W = np.array([[[np.nan, np.nan] if p is None else p for p in view] for view in s["W"]], float)
    np.testing.assert_allclose(W, state.detector.get(12), atol=1e-3)
    assert np.abs(W - state.run.W[12]).max() > 1.0  # not the run's stored labels
    v = c.get("/api/frame/12").json()["version"]
    clicks = [sc.W[12, 0, 0].tolist(), None] + [None] * 18
    c.put("/api/frame/12", json={"version": v, "W": [clicks, [None] * 20]})
    s = c.get("/api/suggest/12").json()
    assert s["W"][0][0] is None and s["W"][0][1] is not None  # a clicked joint is not proposed
    assert list(state.detector.seconds) == [12]  # detected once

    def broken(frame: int):
        raise RuntimeError("no memory")

    state.detector._detect = broken  # a failing detector: the run's stored labels stand in
    s = c.get("/api/suggest/13").json()
    assert s["source"] == ["run", "run"] and "no memory" in s["detector_error"]


def test_videos_instead_of_frame_folders(root) -> None:
    import shutil

    import cv2

    for name in ("CAM_1", "CAM_2"):
        files = sorted((root / "images" / name).glob("*.jpg"))
        out = cv2.VideoWriter(str(root / "images" / f"{name}.avi"), cv2.VideoWriter_fourcc(*"MJPG"), 30, (160, 120))
        for f in files:
            out.write(cv2.imread(str(f)))
        out.release()
        shutil.rmtree(root / "images" / name)
    c, state = authed(root)
    assert c.get("/api/info").json()["num_frames"] == 40
    r = c.get("/api/image/1/39.jpg")
    assert r.status_code == 200 and r.content[:3] == b"\xff\xd8\xff"
    img = cv2.imdecode(np.frombuffer(r.content, np.uint8), cv2.IMREAD_COLOR)
    assert img.shape == (120, 160, 3)
