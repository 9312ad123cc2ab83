"""Speed of ``mbw label`` for 1280x720 frames: page load and click round trip, in headless Chromium.

A synthetic recording (2 views, ``--frames`` frames of 1280x720 JPEG, ``--distinct`` of them
rendered and the rest copies) with ground-truth labels on 6 frames, so the shape prior trains at
start; then ``python -m mbw label ROOT --no-browser`` serves it and Chromium measures

* page load: navigation start to the label page showing a frame (HTML, scripts, labels, both
  full-size images decoded and drawn), over ``--loads`` frames never shown before;
* click round trip: a click placed (``setPoint``) to the edit saved on disk and the prior's
  suggestions for the frame back and drawn (PUT + GET /api/suggest + redraw), over ``--clicks``.

``--detector`` serves it with ``--run RUN``: a run whose labels are the ground truth (with its
boxes) and whose ``detector.ckpt`` has conf/zoo_cpu.yaml's detector (hrnet_tiny_w16 at 128x128,
flip test; untrained: the cost does not depend on the weights). The detector then proposes in every view
with fewer than 3 clicks, run once per frame on its first display: a page load is that first
display (the detector included); the same frames loaded again are timed too (detections cached).

Prints a table (median, 90th percentile, max, in ms). Targets: page load < 300 ms, click < 100 ms.

    python -m benchmarks.label [--frames 600] [--loads 10] [--clicks 30] [--detector] [--json PATH]
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from benchmarks.table import Report, add_json_argument


def make_recording(root: Path, frames: int, distinct: int) -> None:
    import cv2

    from mbw.io.zoo import make_frames, save_zoo
    from mbw.synth.scene import generate_scene

    sc = generate_scene(views=2, frames=distinct, size=(1280, 720), seed=0)
    for v, name in enumerate(sc.view_names):
        d = root / "images" / name
        d.mkdir(parents=True)
        for i in range(distinct):
            ok, buf = cv2.imencode(".jpg", cv2.cvtColor(sc.render(i, v), cv2.COLOR_RGB2BGR),
                                   [cv2.IMWRITE_JPEG_QUALITY, 95])
            (d / f"{i:05d}.jpg").write_bytes(buf.tobytes())
        for i in range(distinct, frames):
            shutil.copy(d / f"{i % distinct:05d}.jpg", d / f"{i:05d}.jpg")
    W = np.full((frames, 2, sc.num_joints, 2), np.nan)
    labeled = np.linspace(0, distinct - 1, 6).round().astype(int)
    W[labeled] = sc.W[labeled]
    save_zoo(root / "annot", sc.view_names, make_frames(W))
    sc.skeleton.save(root / "skeleton.json")


def make_run(run: Path, root: Path, frames: int, distinct: int) -> None:
    """A finished run on ``root``: ground-truth labels and boxes, an untrained detector."""
    import torch

    from mbw.codecs.heatmaps import HeatmapCodec
    from mbw.io.zoo import make_frames, save_zoo
    from mbw.models.detector import KeypointDetector
    from mbw.skeleton import Skeleton
    from mbw.synth.scene import generate_scene

    sc = generate_scene(views=2, frames=distinct, size=(1280, 720), seed=0)
    idx = np.arange(frames) % distinct
    W, box = sc.W[idx].astype(np.float64), sc.box[idx].astype(np.float64)
    save_zoo(run / "labels", sc.view_names,
             make_frames(np.full_like(W, np.nan), W_pred=W, bbox=box, confidence=np.ones(W.shape[:2], bool)))
    torch.manual_seed(0)
    model = KeypointDetector.from_skeleton(Skeleton.load(root / "skeleton.json"), backbone="hrnet_tiny_w16",
                                           codec=HeatmapCodec(128, 32), flip_test=True)
    torch.save({"state_dict": model.state_dict(), "hyper_parameters": dict(model.hparams)}, run / "detector.ckpt")


def stats(ms: list[float]) -> tuple[float, float, float]:
    """Median, 90th percentile and maximum of ``ms``."""
    a = np.asarray(ms)
    return float(np.median(a)), float(np.percentile(a, 90)), float(a.max())


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=600)
    ap.add_argument("--distinct", type=int, default=40)
    ap.add_argument("--loads", type=int, default=10)
    ap.add_argument("--clicks", type=int, default=30)
    ap.add_argument("--detector", action="store_true", help="serve with --run: the run's detector proposes")
    add_json_argument(ap)
    args = ap.parse_args()

    from selenium import webdriver

    tmp = Path(tempfile.mkdtemp(prefix="mbw-label-bench-"))
    proc = None
    drv = None
    try:
        root = tmp / "rec"
        make_recording(root, args.frames, args.distinct)
        extra = []
        if args.detector:
            make_run(tmp / "run", root, args.frames, args.distinct)
            extra = ["--run", str(tmp / "run")]
        proc = subprocess.Popen([sys.executable, "-m", "mbw", "label", str(root), "--no-browser", *extra],
                                stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
                                env={**os.environ, "PYTHONUNBUFFERED": "1"})
        url = proc.stdout.readline().strip()
        base, token = url.split("/?")[0], url.split("token=")[1]
        opts = webdriver.ChromeOptions()
        for a in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
                  "--window-size=1600,900"):
            opts.add_argument(a)
        driver = shutil.which("chromedriver") or "/usr/bin/chromedriver"
        drv = webdriver.Chrome(service=webdriver.ChromeService(driver), options=opts)
        drv.get(f"{base}/api/info?token={token}")
        t0 = time.time()
        while '"ready"' not in drv.page_source and time.time() - t0 < 300:  # the prior trains at start
            time.sleep(0.5)
            drv.get(f"{base}/api/info")

        def shown(frame: int) -> bool:
            return drv.execute_script("return document.body.dataset.frame") == str(frame)

        def load(f: int) -> float:
            drv.get(f"{base}/label?frame={f}")
            while not shown(f):
                time.sleep(0.005)
            return drv.execute_script("return performance.now()")  # since navigation start

        frames = np.linspace(args.distinct + 1, args.frames - 1, args.loads + 1).astype(int)
        loads = [load(f) for f in frames][1:]  # the first load warms the server up
        sources = drv.execute_script("return S.source")
        again = [load(f) for f in frames[1:]] if args.detector else []
        clicks = []
        rng = np.random.default_rng(0)
        for k in range(args.clicks + 1):
            j, v = k % 20, (k // 20) % 2
            x, y = 400 + rng.uniform(0, 400), 200 + rng.uniform(0, 300)
            ms = drv.execute_async_script(
                "const done = arguments[arguments.length - 1]; const t = performance.now();"
                "S.cursor[arguments[0]] = arguments[1];"
                "setPoint(arguments[0], arguments[1], [arguments[2], arguments[3]], 'click');"
                "S.saving.then(() => done(performance.now() - t));", v, j, x, y)
            if k:
                clicks.append(ms)
        status = drv.execute_script("return document.getElementById('prior').textContent")
    finally:
        if drv is not None:
            drv.quit()
        if proc is not None:
            proc.terminate()
            proc.wait(30)
        shutil.rmtree(tmp, ignore_errors=True)
    report = Report("label", args)
    table = report.table(["measure", "median ms", "p90 ms", "max ms"], digits=0,
                         title=f"mbw label, 2 views x {args.frames} frames of 1280x720 JPEG; {status}; "
                               f"proposals from {sources}")
    what = "first display, the run's detector proposing" if args.detector else "navigation to frame drawn"
    table.add(f"page load ({what}), {len(loads)} frames", *stats(loads))
    if again:
        table.add(f"page load (the same frames again, detections cached), {len(again)} frames", *stats(again))
    table.add(f"click round trip (saved + suggestions drawn), {len(clicks)} clicks", *stats(clicks))
    print(table.markdown())
    report.write(args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
