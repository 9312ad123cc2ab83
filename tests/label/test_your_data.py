"""The README's "Your data" section, step by step, with mbw only: two synchronized videos copied
into ``ROOT/images/CAM_<k>.mp4``; ``python -m mbw label ROOT --no-browser`` started as a user
would; the skeleton defined, the suggested frames picked and every joint clicked through the app's
HTTP API the way its page does (one PUT per click, each based on the version the last one
returned), at the ground-truth positions; then the README's ``mbw fit --config conf/zoo_cpu.yaml
--data.root ROOT`` (at a tiny size) to the end; the run then opens for review (``mbw label --run``)
with its detector proposing."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest
import torch

from mbw.cli import main
from mbw.io.video import write_video
from mbw.io.zoo import load_zoo
from mbw.synth.scene import generate_scene
from tests.cli.test_fit import TINY

REPO = Path(__file__).resolve().parents[2]


class App:
    """A client of a running ``mbw label``, as its pages call it."""

    def __init__(self, url: str) -> None:
        self.base, self.token = url.split("/?")[0], url.split("token=")[1]

    def __call__(self, method: str, path: str, body: dict | None = None) -> dict:
        req = urllib.request.Request(f"{self.base}{path}?token={self.token}", method=method,
                                     data=None if body is None else json.dumps(body).encode(),
                                     headers={"Content-Type": "application/json"})
        with urllib.request.urlopen(req, timeout=30) as r:
            return json.load(r)


@pytest.fixture
def label_server():
    """Start ``mbw label ARGS --no-browser``; yields a function ARGS -> :class:`App`."""
    procs = []

    def start(*args: str) -> App:
        proc = subprocess.Popen([sys.executable, "-m", "mbw", "label", *args, "--no-browser"], cwd=REPO,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                env={**os.environ, "PYTHONUNBUFFERED": "1", "OMP_NUM_THREADS": "1"})
        procs.append(proc)
        url = proc.stdout.readline().strip()
        assert url.startswith("http://127.0.0.1:"), proc.stderr.read()
        return App(url)

    yield start
    for proc in procs:
        proc.terminate()
        proc.wait(30)


def test_two_videos_to_a_finished_fit(tmp_path, label_server) -> None:
    sc = generate_scene(views=2, frames=30, size=(128, 96), seed=1)
    # 1. one folder per recording, one video per camera
    root = tmp_path / "ROOT"
    (root / "images").mkdir(parents=True)
    for v, (name, cam) in enumerate([("left", "CAM_1"), ("right", "CAM_2")]):
        write_video(tmp_path / f"{name}.mp4", (sc.render(i, v) for i in range(sc.num_frames)))
        shutil.copy(tmp_path / f"{name}.mp4", root / "images" / f"{cam}.mp4")

    # 2. label the suggested frames in the app
    app = label_server(str(root))
    info = app("GET", "/api/info")
    assert info["views"] == ["CAM_1", "CAM_2"] and info["num_frames"] == 30 and info["skeleton"] is None
    sk = sc.skeleton.to_dict()
    app("PUT", "/api/skeleton", {"names": sk["names"], "bones": sk["bones"], "pairs": sk["pairs"]})
    t0 = time.time()
    while (pick := app("GET", "/api/pick"))["state"] == "running" and time.time() - t0 < 30:
        time.sleep(0.1)
    assert pick["state"] == "done" and len(pick["frames"]) == 3, pick
    frames = app("PUT", "/api/selection", {"frames": pick["frames"]})["selection"]
    clicked = np.full((30, 2, sc.num_joints, 2), np.nan)
    for i in frames:
        got = app("GET", f"/api/frame/{i}")
        version, W = got["version"], got["W"]
        for v in range(2):
            for j in np.flatnonzero(sc.visible[i, v]):  # "x" (not visible) leaves the others empty
                W[v][j] = [round(float(c), 2) for c in sc.W[i, v, j]]
                version = app("PUT", f"/api/frame/{i}", {"version": version, "W": W})["version"]
                clicked[i, v, j] = W[v][j]
        app("GET", f"/api/suggest/{i}")
    assert app("GET", "/api/info")["labeled"] == frames
    zoo = load_zoo(root / "annot")
    np.testing.assert_allclose(zoo.W_gt, clicked, atol=1e-4)  # saved as float32

    # 3. run the method (the README's command at a tiny size, one torch thread)
    run = tmp_path / "runs" / "mine"
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        assert main(["fit", "--config", str(REPO / "conf" / "zoo_cpu.yaml"), "--data.root", str(root),
                     "--trainer.default_root_dir", str(run), *TINY, "--bootstrap.report", "false"]) == 0
    finally:
        torch.set_num_threads(threads)
    out = load_zoo(run / "labels")
    assert out.view_names == ["CAM_1", "CAM_2"] and out.num_frames == 30
    assert np.isfinite(out.W_pred).all(-1).any()
    seen = np.isfinite(clicked)
    np.testing.assert_allclose(out.W_pred[seen], clicked[seen], atol=1e-3)  # the clicks are kept as labels
    assert (run / "detector.ckpt").is_file() and (run / "frames_to_label.csv").is_file()

    # 4. review what it flagged: the run opens in the app, and its detector proposes in views
    # without clicks (no prior here: it would train on the run's labels in the background)
    from mbw.cli.label import build_state
    from mbw.label.priors import PriorService

    state = build_state(root, run, priors=PriorService(min_frames=10**6))
    assert state.run is not None and state.run.rows and state.detector is not None
    frame = next(i for i in range(30) if i not in frames)
    proposal = state.proposal(frame)
    assert proposal["source"] == ["detector", "detector"]
    assert all(p is not None for view in proposal["W"] for p in view)
    state.detector.close()
