"""Flow-propagation benchmark: accuracy on synthetic scenes, end-point error, throughput.

Prints markdown tables:

1. synthetic demo scene (``mbw.synth.generate_scene``, 2 views x 300 frames, 320x240, 1.5% of
   frames labeled): per backend, the candidates' error against ground truth by distance (frames)
   to the nearest manual label; ``coverage`` = joints (inside the image) with a candidate,
   ``precision`` = candidates within 5% of the ground-truth box diagonal, ``recall`` = joints
   with a candidate within 5%; also with the checks off, to show what they remove;
2. end-point error on scikit-image's ``stereo_motorcycle`` (Middlebury 2014, disparity as
   horizontal flow; ships with scikit-image, nothing is downloaded);
3. throughput in frame pairs per second (each step tracks forward, then backward for the check,
   plus the patch check) at 320x240 and 1280x720, 20 points.

Run: ``python -m benchmarks.flow [--frames 300] [--raft-weights raft_large.pth] [--json PATH]``.
RAFT rows appear only when a local weights file is given (random weights cannot track).
"""

from __future__ import annotations

import argparse
import os
import time

import cv2
import numpy as np

from benchmarks.table import Report, Table, add_json_argument
from mbw.models.flow import FlowPropagation, propagate
from mbw.models.flow_backends import TrackRequest, build_backend
from mbw.synth import generate_scene
from mbw.tracking import FlowConfig

BINS = [(1, 5), (6, 10), (11, 20), (21, 40), (41, 80), (81, 10_000)]


class SceneSequence:
    """A rendered synthetic scene as a frame sequence (frames rendered once, kept in memory)."""

    def __init__(self, scene) -> None:
        self.scene = scene
        self._frames: dict[tuple[int, int], np.ndarray] = {}

    @property
    def num_views(self) -> int:
        return self.scene.num_views

    @property
    def num_frames(self) -> int:
        return self.scene.num_frames

    def frame(self, view: int, index: int) -> np.ndarray:
        key = (view, index)
        if key not in self._frames:
            self._frames[key] = self.scene.render(index, view)
        return self._frames[key]

    def image_size(self, view: int) -> tuple[int, int]:
        return self.scene.size


def synthetic_table(report: Report, frames: int, raft_weights: str | None, seed: int) -> Table:
    scene = generate_scene(views=2, frames=frames, size=(320, 240), seed=seed)
    seq = SceneSequence(scene)
    for v in range(seq.num_views):  # render up front so timings below are tracking only
        for i in range(seq.num_frames):
            seq.frame(v, i)
    w, h = scene.size
    gt = scene.W  # (N, V, P, 2)
    inside = np.isfinite(gt).all(-1) & (gt[..., 0] >= 0) & (gt[..., 0] <= w - 1)
    inside &= (gt[..., 1] >= 0) & (gt[..., 1] <= h - 1)
    diag = np.hypot(scene.box[..., 2] - scene.box[..., 0], scene.box[..., 3] - scene.box[..., 1])  # (N, V)
    manual = scene.manual
    runs: list[tuple[str, dict]] = [
        ("lk (defaults)", {}),
        ("lk, no checks", {"fb_threshold": 1e9, "min_ncc": None}),
        ("lk, fb check only", {"min_ncc": None}),
        ("lk, max_distance 15", {"max_distance": 15}),
        ("lk, fb 0.5, ncc 0.9, max_distance 8", {"fb_threshold": 0.5, "min_ncc": 0.9, "max_distance": 8}),
        ("lk, no drift removal", {"drift": None}),
        ("lk, drift gate 0.1", {"drift_gate": 0.1}),
        ("lk, agree 0.05", {"agree": 0.05}),
        ("dis (defaults)", {"backend": "dis"}),
        ("dis, no checks", {"backend": "dis", "fb_threshold": 1e9, "min_ncc": None}),
    ]
    if raft_weights:
        runs.append(("raft", {"backend": "raft", "weights": raft_weights}))
    bins = [f"prec d{a}-{b if b < 10_000 else 'max'}" for a, b in BINS]
    table = report.table(
        ["backend", "time s", "coverage", "precision (5% diag)", "recall (5% diag)", "median err px", *bins],
        title=f"Synthetic scene: 2 views x {frames} frames, 320x240, seed {seed}, manual frames "
              f"{scene.manual_frames.tolist()}; errors over non-manual joints inside the image.",
        formats={"time s": ".1f", "median err px": ".2f", **{b: lambda v: f"{v[0]:.3f} ({v[1]})" for b in bins}},
        empty="-")
    for name, kw in runs:
        t = time.perf_counter()
        r = propagate(seq, scene.W_manual, manual, FlowConfig(**kw), progress=False)
        dt = time.perf_counter() - t
        err = np.linalg.norm(r.W - gt, axis=-1)  # (N, V, P)
        rel = err / diag[..., None]
        cand = r.valid & inside & ~manual[..., None]
        denom = inside & ~manual[..., None]
        good = cand & (rel <= 0.05)
        dist = np.broadcast_to(r.distance[..., None], err.shape)
        cells = []
        for a, b in BINS:
            sel = cand & (dist >= a) & (dist <= b)
            cells.append([good[sel].mean(), int(sel.sum())] if sel.any() else None)
        table.add(name, dt, cand.sum() / denom.sum(), good.sum() / max(cand.sum(), 1), good.sum() / denom.sum(),
                  np.median(err[cand]), *cells)
    return table


def motorcycle_table(report: Report, raft_weights: str | None) -> Table:
    from skimage.data import stereo_motorcycle

    left, right, disp = stereo_motorcycle()  # (H, W, 3) uint8 x2, (H, W) float32 (inf unknown)
    h, w = disp.shape
    # left pixel x matches right pixel x - d: horizontal flow -d, vertical 0
    gt = np.stack([-disp, np.zeros_like(disp)], -1)
    valid = np.isfinite(disp)
    ys, xs = np.mgrid[8 : h - 8 : 8, 8 : w - 8 : 8]
    pts = np.stack([xs.ravel(), ys.ravel()], -1).astype(np.float32)
    pts = pts[valid[pts[:, 1].astype(int), pts[:, 0].astype(int)]]
    target = pts + gt[pts[:, 1].astype(int), pts[:, 0].astype(int)]
    names = ["lk", "dis"] + (["raft"] if raft_weights else [])
    epe = ["dense EPE px (all valid px)", "point EPE px (all)", "point EPE px (passing)"]
    table = report.table(
        ["backend", epe[0], epe[1], "pass check", epe[2], "passing within 3 px"],
        title=f"stereo_motorcycle (Middlebury, {w}x{h}, disparity {np.nanmin(disp[valid]):.0f}-"
              f"{disp[valid].max():.0f} px as horizontal flow): {len(pts)} grid points every 8 px.",
        formats=dict.fromkeys(epe, ".2f"), empty="-")
    for name in names:
        b = build_backend(name, weights=raft_weights if name == "raft" else None)
        a, c = b.prepare(left), b.prepare(right)
        dense = None
        if hasattr(b, "flows"):
            fwd, _ = b.flows([(a, c)])[0]
            dense = np.linalg.norm(fwd - gt, axis=-1)[valid].mean()
        # forward point EPE, and among points passing the forward-backward check (2 px)
        new, err, ok = b.track([TrackRequest(a, c, pts)])[0]
        pe = np.linalg.norm(new - target, axis=-1)
        passing = ok & (err <= 2.0)
        table.add(name, dense, np.nanmean(pe), passing.mean(), np.nanmean(pe[passing]), (pe[passing] <= 3).mean())
    return table


def _texture(h: int, w: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    img = cv2.GaussianBlur(rng.random((h // 4 + 8, w // 4 + 8, 3)).astype(np.float32), (0, 0), 1.0)
    img = cv2.resize(img, (w + 32, h + 32), interpolation=cv2.INTER_CUBIC)
    return ((img - img.min()) / np.ptp(img) * 255).astype(np.uint8)


def throughput_table(report: Report, raft_weights: str | None, steps: int = 100, raft_720p: bool = False) -> Table:
    import torch

    gpu = torch.cuda.is_available()
    sizes = ["320x240 spread", "1280x720 spread", "1280x720 compact"]
    table = report.table(
        ["backend", "device", *sizes], formats=dict.fromkeys(sizes, ".3g"),
        title="Frame pairs per second for one track of 20 points: forward + backward LK/flow for the check,"
              " the patch check, RGB->gray; frames already decoded in memory. `spread`: points over the"
              " central 60% of the frame; `compact`: points in a 200x200 box (one animal), where LK"
              " tracks on a crop.")
    configs = [((320, 240), "spread"), ((1280, 720), "spread"), ((1280, 720), "compact")]
    for name in ["lk", "dis", "raft_small", "raft_large"]:
        row = []
        for (w, h), layout in configs:
            n = steps
            if name.startswith("raft"):
                if (w, h) != (320, 240) and not (gpu or raft_720p):
                    row.append("not run (CPU)")
                    continue
                n = 20 if gpu else 3
            if name == "dis":
                n = min(steps, 20)
            tex = _texture(h, w)
            frames = [
                np.ascontiguousarray(tex[(i % 16) : (i % 16) + h, (2 * i % 32) : (2 * i % 32) + w])
                for i in range(n + 2)
            ]
            weights = raft_weights if (raft_weights and name == "raft_large") else None
            m = FlowPropagation(_ListSequence(frames), backend=name, weights=weights)
            m.backend.to("cuda" if gpu else "cpu")
            rng = np.random.default_rng(0)
            if layout == "spread":
                pts = rng.uniform([w * 0.2, h * 0.2], [w * 0.8, h * 0.8], (20, 2))
            else:
                pts = rng.uniform([w / 2 - 100, h / 2 - 100], [w / 2 + 100, h / 2 + 100], (20, 2))
            pts = pts.astype(np.float32)
            m.step([(0, n + 1, n, pts)])  # warm-up on a pair the loop never uses
            m._frames.clear()
            if gpu:
                torch.cuda.synchronize()
            t = time.perf_counter()
            p = pts
            for i in range(n):
                new, _, ok = m.step([(0, i, i + 1, p)])[0]
                p = np.where(ok[:, None], new, p)
            row.append(n / (time.perf_counter() - t))
        note = " (random weights: speed only)" if name.startswith("raft") else ""
        dev = "cuda" if (gpu and name.startswith("raft")) else "cpu"
        table.add(f"{name}{note}", dev, *row)
    return table


class _ListSequence:
    def __init__(self, frames: list[np.ndarray]) -> None:
        self.frames = frames

    num_views = 1

    @property
    def num_frames(self) -> int:
        return len(self.frames)

    def frame(self, view: int, index: int) -> np.ndarray:
        return self.frames[index]

    def image_size(self, view: int) -> tuple[int, int]:
        return self.frames[0].shape[1], self.frames[0].shape[0]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=300)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--raft-weights", default=None, help="local RAFT large .pth (optional)")
    parser.add_argument("--skip", nargs="*", default=[], choices=["synthetic", "motorcycle", "throughput"])
    add_json_argument(parser)
    args = parser.parse_args()
    report = Report("flow", args)
    threads = __import__("torch").get_num_threads()
    report.note(f"machine: {os.cpu_count()} CPU cores visible, torch threads {threads}\n")
    if "synthetic" not in args.skip:
        print(synthetic_table(report, args.frames, args.raft_weights, args.seed).markdown() + "\n")
        report.note("`prec dA-B`: precision of candidates A..B frames from the nearest label (count).\n\n")
    if "motorcycle" not in args.skip:
        print(motorcycle_table(report, args.raft_weights).markdown() + "\n")
        report.note("`point EPE (all)`: forward track of every grid point that the tracker kept in the image.\n\n")
    if "throughput" not in args.skip:
        print(throughput_table(report, args.raft_weights).markdown())
    report.write(args.json)


if __name__ == "__main__":
    main()
