"""Benchmark of the multi-view NRSfM shape prior as an outlier filter, against baselines.

Sets: the real Cheetah and Monkey sequences of ``../shared/data/multiview-keypoints``
(relative to the repository root; absent sets are skipped) and a synthetic scene from
:mod:`mbw.synth`. For each set, 2 and 3 views, ``--trusted`` of the frames are trusted labels
(clean), and 30% of the other samples are corrupted (``benchmarks/corrupt.py``: gross and
subtle regimes, all over 1-2 px jitter). Reported per row:

* outlier AP (precision-recall AUC; outlier = worst joint off by > 5% of the box diagonal) of
  the prior and of each baseline (triangulation with cameras fitted by DLT to the 3D ground
  truth for the real sets, true cameras for the synthetic set; Tomasi-Kanade; multi-view PCA;
  low-rank rank 3K for K = 2 and 3);
* PA-MPJPE of the prior's 3D (per-frame similarity Procrustes, one mirror choice per sequence)
  from clean (jitter-only) candidates and from the corrupted ones, as % of the ground-truth
  shape's mean joint distance from its centroid;
* the mean 2D joint error (% of box diagonal) of the accepted non-trusted samples before and
  after denoising (``FilterResult.W_hat``: joints whose standardized residual exceeds the
  threshold, and missing joints, replaced by the reprojection) and of the full reprojection
  (``2D reproj``), the accepted fraction and the precision (inlier share) of the accepted;
* the prior's training time and the process' peak resident memory.

Usage: ``python benchmarks/nrsfm.py [--sets Cheetah Monkey synth] [--views 2 3]
[--max-frames 700] [--trusted 0.02]``. Prints a markdown table.
"""

from __future__ import annotations

import argparse
import resource
import sys
import time
from pathlib import Path

import numpy as np

from mbw.filters import (
    LowRankFilter,
    MultiViewPCAFilter,
    TomasiKanadeFilter,
    TriangulationFilter,
    joint_scales,
    sample_scores,
    standardize,
)
from mbw.io.zoo import load_zoo
from mbw.metrics import average_precision, pa_mpjpe
from mbw.prior import PriorConfig, ShapePriorFilter

try:  # run as a script (python benchmarks/nrsfm.py) or as a module (python -m benchmarks.nrsfm)
    from corrupt import box_diagonal, corrupt
except ImportError:
    from benchmarks.corrupt import box_diagonal, corrupt

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared" / "data" / "multiview-keypoints"


def fit_dlt(S: np.ndarray, W: np.ndarray) -> np.ndarray:
    """One 3x4 projection matrix from all frames: S (N, P, 3), W (N, P, 2) -> (3, 4)."""
    X = S.reshape(-1, 3).astype(np.float64)
    x = W.reshape(-1, 2).astype(np.float64)
    ok = np.isfinite(X).all(-1) & np.isfinite(x).all(-1)
    X, x = X[ok], x[ok]
    mx, sx = X.mean(0), X.std() + 1e-9
    mu, su = x.mean(0), x.std() + 1e-9
    Xn, xn = (X - mx) / sx, (x - mu) / su
    Xh = np.c_[Xn, np.ones(len(Xn))]
    A = np.zeros((2 * len(Xn), 12))
    A[0::2, 0:4], A[0::2, 8:12] = Xh, -xn[:, :1] * Xh
    A[1::2, 4:8], A[1::2, 8:12] = Xh, -xn[:, 1:] * Xh
    Pn = np.linalg.svd(A, full_matrices=False)[2][-1].reshape(3, 4)
    T = np.array([[1 / su, 0, -mu[0] / su], [0, 1 / su, -mu[1] / su], [0, 0, 1]])
    U = np.block([[np.eye(3) / sx, -mx[:, None] / sx], [np.zeros((1, 3)), np.ones((1, 1))]])
    return np.linalg.inv(T) @ Pn @ U


def load_real(name: str, views: int, max_frames: int) -> dict | None:
    path = SHARED / name
    if not path.is_dir():
        return None
    z = load_zoo(path)
    if z.num_views < views:
        return None
    S = np.stack([np.asarray(f["S_GT"], np.float64) for f in z.frames[0]]).astype(np.float32)
    W = z.W_gt[:, :views]
    keep = np.isfinite(W).all(-1).any(-1).sum(-1) >= 1
    idx = np.flatnonzero(keep)
    stride = max(1, int(np.ceil(len(idx) / max_frames)))
    idx = idx[::stride]
    W, S = W[idx], S[idx]
    proj = np.stack([fit_dlt(S, W[:, v]) for v in range(views)])
    return {"W": W, "S": S, "proj": proj, "note": f"{len(idx)} of {z.num_frames} frames (every {stride})"}


def load_synth(views: int, frames: int) -> dict | None:
    try:
        from mbw.synth.scene import generate_scene
    except ImportError:
        return None
    sc = generate_scene(views=views, frames=frames, seed=0)
    K = sc.K[None].repeat(sc.num_frames, 0)  # (N, V, 3, 3)
    proj = K @ np.concatenate([sc.R, sc.t[..., None]], -1)  # (N, V, 3, 4)
    return {
        "W": sc.W.astype(np.float32),
        "S": sc.S,
        "proj": proj,
        "note": f"{frames} frames, handheld cameras",
    }


def choose_trusted(W: np.ndarray, fraction: float, rng: np.random.Generator) -> np.ndarray:
    N, V = W.shape[:2]
    full = np.flatnonzero(np.isfinite(W).all(-1).all(-1).all(-1))
    if full.size == 0:
        full = np.flatnonzero(np.isfinite(W).all(-1).any(-1).all(-1))
    k = max(4, int(round(fraction * N)))
    frames = full[np.linspace(0, full.size - 1, k).round().astype(int)] if full.size >= k else full
    trusted = np.zeros((N, V), bool)
    trusted[frames] = True
    return trusted & np.isfinite(W).all(-1).any(-1)


def peak_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def run_set(
    name: str, data: dict, views: int, trusted_frac: float, cfg: PriorConfig, seed: int
) -> list[dict]:
    W, S = data["W"], data["S"]
    rng = np.random.default_rng(seed)
    trusted = choose_trusted(W, trusted_frac, rng)
    radius = np.nanmean(np.linalg.norm(S - np.nanmean(S, 1, keepdims=True), axis=-1))
    rows = []
    clean = corrupt(W, "none", 0.0, np.random.default_rng(seed + 1), protect=trusted)
    prior = ShapePriorFilter(cfg).fit(clean.W, trusted)
    pa_clean = 100 * pa_mpjpe(prior.score(clean.W).S, S) / radius
    for regime in ("gross", "subtle"):
        c = corrupt(W, regime, 0.3, np.random.default_rng(seed + 2), protect=trusted)
        evalmask = np.isfinite(c.W).all(-1).any(-1) & ~trusted
        labels = c.outlier[evalmask]
        row = {
            "set": name,
            "views": views,
            "regime": regime,
            "frames": W.shape[0],
            "trusted": int(trusted.any(1).sum()),
            "outliers": float(labels.mean()),
            "note": data["note"],
        }
        t0 = time.perf_counter()
        flt = ShapePriorFilter(cfg).fit(c.W, trusted)
        res = flt.score(c.W)
        row["train_s"] = flt.train_seconds
        row["total_s"] = time.perf_counter() - t0
        row["AP prior"] = average_precision(res.score[evalmask], labels)
        row["PA clean"] = pa_clean
        row["PA corr"] = 100 * pa_mpjpe(res.S, S) / radius
        acc = res.accept & evalmask
        diag = box_diagonal(W)[..., None]
        before = np.linalg.norm(c.W - W, axis=-1) / diag
        after = np.linalg.norm(res.W_hat - W, axis=-1) / diag
        m = acc[..., None] & np.isfinite(before)
        row["2D before"] = 100 * float(before[m].mean()) if m.any() else float("nan")
        row["2D after"] = 100 * float(after[m].mean()) if m.any() else float("nan")
        reproj = np.linalg.norm(flt.predict(c.W)["W_hat"] - W, axis=-1) / diag
        row["2D reproj"] = 100 * float(reproj[m].mean()) if m.any() else float("nan")
        row["accepted"] = float(acc[evalmask].mean())
        row["acc precision"] = float((~c.outlier[acc]).mean()) if acc.any() else float("nan")
        row["threshold"] = flt.threshold
        baselines = {
            "AP tri": TriangulationFilter(data["proj"]),
            "AP TK": TomasiKanadeFilter(),
            "AP MVPCA": MultiViewPCAFilter(rank=3),
            "AP LR6": LowRankFilter(rank=6),
            "AP LR9": LowRankFilter(rank=9),
        }
        for key, b in baselines.items():
            try:
                r = b.fit(c.W, trusted).score(c.W)
                s = np.where(np.isfinite(r.score), r.score, 1e6)  # an unscorable sample ranks as an outlier
                row[key] = average_precision(s[evalmask], labels)
                if key == "AP LR9":  # the same per-(view, joint) standardization as the prior's score
                    std = sample_scores(standardize(r.residual, joint_scales(r.residual)))
                    row["AP LR9 std"] = average_precision(np.nan_to_num(std, nan=1e6)[evalmask], labels)
            except (ValueError, np.linalg.LinAlgError) as exc:
                print(f"{name} V={views} {key}: {exc}", file=sys.stderr)
                row[key] = float("nan")
        row["peak MB"] = peak_mb()
        rows.append(row)
        print(
            f"{name} V={views} {regime}: "
            + ", ".join(f"{k}={v:.3f}" if isinstance(v, float) else f"{k}={v}" for k, v in row.items()),
            file=sys.stderr,
        )
    return rows


COLUMNS = [
    "set",
    "views",
    "regime",
    "frames",
    "trusted",
    "outliers",
    "AP prior",
    "AP tri",
    "AP TK",
    "AP MVPCA",
    "AP LR6",
    "AP LR9",
    "AP LR9 std",
    "PA clean",
    "PA corr",
    "2D before",
    "2D after",
    "2D reproj",
    "accepted",
    "acc precision",
    "threshold",
    "train_s",
    "peak MB",
]


def table(rows: list[dict]) -> str:
    out = ["| " + " | ".join(COLUMNS) + " |", "|" + "---|" * len(COLUMNS)]
    for r in rows:
        cells = []
        for k in COLUMNS:
            v = r.get(k, "")
            if isinstance(v, np.floating):
                v = float(v)
            if isinstance(v, float):
                cells.append(
                    f"{v:.0f}"
                    if k == "peak MB"
                    else f"{v:.1f}"
                    if k in ("train_s", "PA clean", "PA corr")
                    else f"{v:.2f}"
                    if k in ("2D before", "2D after", "2D reproj")
                    else f"{v:.3f}"
                )
            else:
                cells.append(str(v))
        out.append("| " + " | ".join(cells) + " |")
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sets", nargs="+", default=["Cheetah", "Monkey", "synth"])
    p.add_argument("--views", nargs="+", type=int, default=[2, 3])
    p.add_argument("--max-frames", type=int, default=700)
    p.add_argument("--trusted", type=float, default=0.02)
    p.add_argument("--max-steps", type=int, default=None)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    cfg = PriorConfig(seed=args.seed)
    if args.max_steps is not None:
        cfg.training.max_steps = args.max_steps
    rows, notes = [], []
    for name in args.sets:
        for v in args.views:
            data = (
                load_synth(v, min(args.max_frames, 400))
                if name == "synth"
                else load_real(name, v, args.max_frames)
            )
            if data is None:
                print(f"skipping {name} with {v} views (not available)", file=sys.stderr)
                continue
            notes.append(f"{name} V={v}: {data['note']}")
            rows.extend(run_set(name, data, v, args.trusted, cfg, args.seed))
    print(table(rows))
    print()
    for n in notes:
        print(f"- {n}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
