"""Screenshots of the three pages of ``mbw label`` for the README (headless Chromium).

    python -m mbw synth --out /tmp/rec
    python -m mbw fit --config conf/demo.yaml --trainer.default_root_dir /tmp/run
    python docs/img/screenshots.py --root /tmp/rec --run /tmp/run --out docs/img

Works on a copy of ROOT (nothing is written to it). On the label page it clicks a few joints of
one frame where ``ROOT/ground_truth.npz`` (written by ``mbw synth``) says they are, with the
left/right pair furthest apart swapped and the nose clicked on the tail in view 2, so the picture
shows the prior's ghost points and a flag.
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--root", type=Path, required=True)
    ap.add_argument("--run", type=Path, default=None, help="a run on ROOT (without: no review picture)")
    ap.add_argument("--out", type=Path, default=Path("docs/img"))
    ap.add_argument("--frame", type=int, default=150)
    args = ap.parse_args()
    from selenium import webdriver
    from selenium.webdriver.common.by import By

    tmp = Path(tempfile.mkdtemp(prefix="mbw-shots-"))
    root = tmp / "rec"
    shutil.copytree(args.root, root)
    gt = np.load(root / "ground_truth.npz")["W"]  # (N, V, P, 2)
    run = ["--run", str(args.run)] if args.run is not None else []
    proc = subprocess.Popen([sys.executable, "-m", "mbw", "label", str(root), *run, "--no-browser"],
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    opts = webdriver.ChromeOptions()
    for a in ("--headless=new", "--no-sandbox", "--disable-gpu", "--window-size=1400,860", "--hide-scrollbars"):
        opts.add_argument(a)
    drv = webdriver.Chrome(service=webdriver.ChromeService(shutil.which("chromedriver") or "/usr/bin/chromedriver"),
                           options=opts)
    try:
        url = proc.stdout.readline().strip()
        base = url.split("/?")[0]
        drv.get(url.replace("/?", "/pick?"))
        t0 = time.time()
        while not drv.find_elements(By.CSS_SELECTOR, ".card") and time.time() - t0 < 60:
            time.sleep(0.3)
        time.sleep(1.0)
        args.out.mkdir(parents=True, exist_ok=True)
        drv.save_screenshot(str(args.out / "label-pick.png"))

        while '"ready"' not in drv.page_source and time.time() - t0 < 300:  # the prior trains at start
            drv.get(f"{base}/api/info")
            time.sleep(1.0)
        f = args.frame
        drv.get(f"{base}/label?frame={f}")
        while drv.execute_script("return document.body.dataset.frame") != str(f):
            time.sleep(0.1)
        pts = gt[f].copy()
        pairs = drv.execute_script("return S.pairs")
        names = drv.execute_script("return S.names")
        a, b = max(pairs, key=lambda ab: np.linalg.norm(pts[1, ab[0]] - pts[1, ab[1]]))  # the twins furthest apart
        pts[1, [a, b]] = pts[1, [b, a]]  # a left/right mix-up in view 2
        tail = names.index("tail_tip")
        pts[1, 0] = pts[1, tail] + [4.0, -3.0]  # and the nose clicked at the tail's tip
        clicks = {0: range(0, 12), 1: [0, 3, 4, 5, 6, a, b]}
        for v, joints in clicks.items():
            for j in joints:
                drv.execute_script("S.cursor[arguments[0]] = arguments[1];"
                                   "setPoint(arguments[0], arguments[1], arguments[2], 'click');",
                                   v, j, pts[v, j].tolist())
                drv.execute_script("return S.saving.then(() => true)")
        time.sleep(1.5)
        drv.save_screenshot(str(args.out / "label-label.png"))

        if args.run is not None:
            drv.get(f"{base}/review")
            while drv.execute_script("return document.body.dataset.frame") is None:
                time.sleep(0.1)
            time.sleep(1.0)
            drv.save_screenshot(str(args.out / "label-review.png"))
    finally:
        drv.quit()
        proc.terminate()
        proc.wait(30)
        shutil.rmtree(tmp, ignore_errors=True)
    print(f"wrote the pictures to {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
