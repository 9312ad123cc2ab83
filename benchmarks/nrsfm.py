"""Benchmark of the multi-view NRSfM shape prior: its 3D and its outlier scores, against baselines.

Sets: the real Cheetah and Monkey sequences of ``../shared/data/multiview-keypoints``
(relative to the repository root; absent sets are skipped), the synthetic quadruped
(``synth``: handheld pinhole cameras, 320x240) and the synthetic person (``human``: 17
Human3.6M joints, static cameras with lens distortion, 1000x1000, 3D in mm), 700 frames each
by default. For each set, 2 and 3 views and ``--trusted`` fractions of trusted frames (evenly
spaced frames seen in every view; 1-2 px jitter, never corrupted). Regimes: ``clean`` (1-2 px
jitter on every candidate), ``gross`` and ``subtle`` (30% of the other samples corrupted by
``benchmarks/corrupt.py``).

Clean rows (3D): PA-MPJPE in % of the ground-truth shape's mean joint distance from its
centroid (per-frame similarity Procrustes, one mirror per sequence) of the prior over all,
trusted and other frames, its per-frame mirror-flip rate (frames whose mirror image fits
better than the sequence's choice), and of the baselines: the best constant pose (oracle:
generalised Procrustes mean of the ground truth), per-frame Tomasi-Kanade with metric upgrade
(``mbw.geometry.factorize_views``), the linear rank-3K NRSfM over all frames
(``mbw.lowrank``, K = 2, 3, 10: LR6, LR9, LR30) and DLT triangulation with the true
(undistorted) cameras on the synthetic sets. ``reproj`` = the prior's *full* reprojection
(S through each view's camera, every joint) against the true 2D, % of the box diagonal.

Corrupted rows (outliers; outlier = worst joint more than 5% of the box diagonal off): average
precision of ranking outliers first, over non-trusted samples, for the prior and the baselines
(triangulation with DLT-fitted or true cameras, Tomasi-Kanade, multi-view PCA, 2D low-rank
rank 6 and 9, LR9 with the prior's per-(view, joint) standardisation, the 3D rank-30 linear
NRSfM with a robust loss); ``cov@p95`` = share of clean samples a threshold could accept at
precision >= 0.95 (best threshold in hindsight); ``accepted``, ``clean accepted``, ``acc
precision`` at the prior's calibrated threshold; ``reproj acc med`` = median full
reprojection error of the accepted clean samples.

Usage: ``python -m benchmarks.nrsfm [--sets Cheetah Monkey synth human] [--views 2 3]
[--trusted 0.01 0.02] [--regimes clean gross subtle] [--seeds 0 1 2]
[--prior training.max_steps=3000 ...] [--no-baselines] [--json PATH]``. Prints markdown tables (``--json``:
their rows, and every row's full measurements).
"""

from __future__ import annotations

import argparse
import resource
import sys
import time
from pathlib import Path

import numpy as np
import torch

from benchmarks.corrupt import corrupt
from benchmarks.lowrank import low_rank_nrsfm
from benchmarks.table import Report, add_json_argument
from mbw.boxes import box_diagonal
from mbw.filters import (
    LowRankFilter,
    MultiViewPCAFilter,
    TomasiKanadeFilter,
    TriangulationFilter,
    joint_scales,
    make_result,
    sample_scores,
    standardize,
)
from mbw.geometry import factorize_views, procrustes, triangulate_dlt
from mbw.io.zoo import load_zoo
from mbw.metrics import MIRROR, average_precision, best_mirror, pa_mpjpe
from mbw.prior import PriorConfig, ShapePriorFilter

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


def load_synth(views: int, frames: int, category: str = "quadruped", seed: int = 0,
               size: tuple[int, int] = (320, 240)) -> dict | None:
    """A synthetic scene's 2D, 3D and true cameras (``proj`` (N, V, 3, 4) on undistorted
    pixels; ``K`` and ``dist`` to undistort the human's lens)."""
    try:
        from mbw.synth.scene import generate_scene
    except ImportError:
        return None
    sc = generate_scene(views=views, frames=frames, seed=seed, category=category, size=size)
    K = sc.K[None].repeat(sc.num_frames, 0)  # (N, V, 3, 3)
    proj = K @ np.concatenate([sc.R, sc.t[..., None]], -1)  # (N, V, 3, 4)
    kind = sc.params.get("cameras", "handheld")
    lens = ", lens distortion" if np.any(sc.dist != 0) else ""
    return {
        "W": sc.W.astype(np.float32),
        "S": sc.S,
        "proj": proj,
        "K": sc.K,
        "dist": sc.dist,
        "pairs": sc.skeleton.pairs,
        "note": f"{frames} frames, {size[0]}x{size[1]}, {kind} cameras{lens}",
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


def constant_pose(S: np.ndarray, rounds: int = 5) -> np.ndarray:
    """The best single pose (P, 3) for every frame (an oracle baseline): the generalised
    Procrustes mean of the ground-truth shapes S (N, P, 3)."""
    St = torch.as_tensor(S - np.nanmean(S, 1, keepdims=True), dtype=torch.float64)
    ok = torch.isfinite(St).all(-1)
    ref = St[int(ok.sum(-1).argmax())]
    for _ in range(rounds):
        al = procrustes(St, ref.expand_as(St), mask=ok)[0]
        ref = torch.where(ok.unsqueeze(-1), al, 0.0).sum(0) / ok.sum(0).clamp_min(1).unsqueeze(-1)
    return ref.numpy()


def triangulate_true(data: dict, W: np.ndarray) -> np.ndarray:
    """DLT triangulation (N, P, 3) with the scene's true cameras, after undistorting W."""
    from mbw.synth.cameras import undistort

    K, dist = data["K"], data["dist"]
    Wu = W.astype(np.float64)
    if np.any(dist != 0):
        Wu = undistort(Wu, K[None], dist[None])
    return triangulate_dlt(torch.as_tensor(Wu), torch.as_tensor(data["proj"])).numpy()


def pa_stats(pred: np.ndarray, S: np.ndarray, radius: float, trusted_frames: np.ndarray) -> dict:
    """PA-MPJPE (% of the shape radius; one mirror per sequence) over all, trusted and other
    frames, and the per-frame mirror-flip rate (frames whose mirror image fits better than the
    sequence's mirror choice)."""
    pred, _ = best_mirror(pred, S)
    a = pa_mpjpe(pred, S, choose_mirror=False, per_frame=True)
    b = pa_mpjpe(pred * MIRROR, S, choose_mirror=False, per_frame=True)
    ok = np.isfinite(a)
    return {
        "PA": 100 * float(np.nanmean(a)) / radius,
        "PA trusted": 100 * float(np.nanmean(a[trusted_frames & ok])) / radius,
        "PA other": 100 * float(np.nanmean(a[~trusted_frames & ok])) / radius,
        "flip rate": float((b[ok] < a[ok]).mean()),
    }


def reproj_error(W_hat: np.ndarray, W_true: np.ndarray, mask: np.ndarray) -> tuple[float, float]:
    """Median and mean (% of the box diagonal) of |W_hat - W_true| over joints of ``mask`` (N, V)."""
    e = np.linalg.norm(W_hat - W_true, axis=-1) / box_diagonal(W_true)[..., None]
    e = e[mask & np.isfinite(e).all(-1)] if e.ndim == 3 else e
    e = e[np.isfinite(e)]
    return (100 * float(np.median(e)), 100 * float(e.mean())) if e.size else (float("nan"),) * 2


def coverage_at_precision(score: np.ndarray, outlier: np.ndarray, precision: float = 0.95) -> float:
    """The largest share of clean samples that a threshold on ``score`` accepts while at least
    ``precision`` of the accepted are clean (threshold-free: the best threshold in hindsight)."""
    s = np.where(np.isfinite(score), score, np.inf)
    order = np.argsort(s, kind="stable")
    clean = ~outlier[order]
    tp = np.cumsum(clean)
    prec = tp / np.arange(1, len(s) + 1)
    ok = prec >= precision
    return float(tp[ok].max() / max(clean.sum(), 1)) if ok.any() else 0.0


def run_set(
    name: str, data: dict, views: int, trusted_frac: float, cfg: PriorConfig, seed: int,
    regimes: list[str], baselines: bool = True,
) -> list[dict]:
    W, S = data["W"], data["S"].astype(np.float64)
    trusted = choose_trusted(W, trusted_frac, None)
    tframes = trusted.any(1)
    radius = np.nanmean(np.linalg.norm(S - np.nanmean(S, 1, keepdims=True), axis=-1))
    rows = []
    base = {"set": name, "views": views, "trusted %": 100 * trusted_frac, "frames": W.shape[0],
            "trusted": int(tframes.sum()), "seed": seed, "note": data["note"]}
    present = np.isfinite(W).all(-1).any(-1)
    for regime in regimes:
        rng = np.random.default_rng(seed + (1 if regime == "clean" else 2))
        c = corrupt(W, "none" if regime == "clean" else regime, 0.0 if regime == "clean" else 0.3, rng,
                    protect=trusted)
        evalmask = present & ~trusted
        row = {**base, "regime": regime}
        t0, cpu0 = time.perf_counter(), resource.getrusage(resource.RUSAGE_SELF).ru_utime
        flt = ShapePriorFilter(cfg).fit(c.W, trusted)
        row["train_cpu_s"] = resource.getrusage(resource.RUSAGE_SELF).ru_utime - cpu0  # fit, user CPU
        res = flt.score(c.W)
        out = flt.predict(c.W)
        row["train_s"] = flt.train_seconds
        row["total_s"] = time.perf_counter() - t0
        pa = pa_stats(out["S"], S, radius, tframes)
        row.update({f"{k} prior": v for k, v in pa.items()})
        clean_acc = res.accept & evalmask & ~c.outlier
        row["reproj med"], row["reproj mean"] = reproj_error(out["W_hat"], W, present)
        row["reproj acc med"] = reproj_error(out["W_hat"], W, clean_acc)[0]
        row["threshold"] = flt.threshold
        if regime == "clean":
            if baselines:
                row["PA const"] = 100 * pa_mpjpe(np.repeat(constant_pose(S)[None], len(S), 0), S) / radius
                tk = factorize_views(torch.as_tensor(c.W, dtype=torch.float64), rank=3)[0].numpy()
                row["PA TK"] = 100 * pa_mpjpe(tk, S) / radius
                for K in (2, 3, 10):
                    lr = low_rank_nrsfm(c.W, num_basis=K, seed=seed)
                    row[f"PA LR{3 * K}"] = 100 * pa_mpjpe(lr.S, S) / radius
                    if K == 10:
                        row["reproj LR30"] = reproj_error(lr.W_hat, W, present)[0]
                if "dist" in data:
                    row["PA tri"] = 100 * pa_mpjpe(triangulate_true(data, c.W), S) / radius
        else:
            labels = c.outlier[evalmask]
            row["outliers"] = float(labels.mean())
            row["AP prior"] = average_precision(res.score[evalmask], labels)
            acc = res.accept & evalmask
            row["accepted"] = float(acc[evalmask].mean())
            row["clean accepted"] = float(acc[evalmask & ~c.outlier].sum() / max((evalmask & ~c.outlier).sum(), 1))
            row["acc precision"] = float((~c.outlier[acc]).mean()) if acc.any() else float("nan")
            row["cov@p95 prior"] = coverage_at_precision(res.score[evalmask], labels)
            if baselines:
                filters = {
                    "TK": TomasiKanadeFilter(),
                    "MVPCA": MultiViewPCAFilter(rank=3),
                    "LR6": LowRankFilter(rank=6),
                    "LR9": LowRankFilter(rank=9),
                }
                if "dist" in data or "proj" in data:
                    filters["tri"] = TriangulationFilter(data["proj"])
                # the 3D rank-30 linear NRSfM (robust loss) as a filter: its reprojection residual
                lr = low_rank_nrsfm(c.W, num_basis=10, loss="gm", scale=0.1, seed=seed)
                r = make_result(c.W, lr.W_hat, np.inf)
                row["AP LR30 3D"] = average_precision(np.nan_to_num(r.score, nan=1e6)[evalmask], labels)
                row["cov@p95 LR30 3D"] = coverage_at_precision(r.score[evalmask], labels)
                for key, b in filters.items():
                    try:
                        r = b.fit(c.W, trusted).score(c.W)
                        sc = np.where(np.isfinite(r.score), r.score, 1e6)  # unscorable ranks as an outlier
                        row[f"AP {key}"] = average_precision(sc[evalmask], labels)
                        if key in ("LR6", "LR9"):
                            row[f"cov@p95 {key}"] = coverage_at_precision(sc[evalmask], labels)
                        if key == "LR9":  # the prior's per-(view, joint) standardization
                            std = sample_scores(standardize(r.residual, joint_scales(r.residual)))
                            row["AP LR9 std"] = average_precision(np.nan_to_num(std, nan=1e6)[evalmask], labels)
                    except (ValueError, np.linalg.LinAlgError) as exc:
                        print(f"{name} V={views} {key}: {exc}", file=sys.stderr)
                        row[f"AP {key}"] = float("nan")
        row["peak MB"] = peak_mb()
        rows.append(row)
        print(f"{name} V={views} {100 * trusted_frac:g}% {regime}: "
              + ", ".join(f"{k}={v:.3f}" if isinstance(v, float) else f"{k}={v}" for k, v in row.items()),
              file=sys.stderr, flush=True)
    return rows


COLUMNS_3D = [
    "set", "views", "trusted %", "seed", "PA prior", "PA trusted prior", "PA other prior", "flip rate prior",
    "PA const", "PA TK", "PA LR6", "PA LR9", "PA LR30", "PA tri", "reproj med", "reproj mean", "reproj LR30",
    "train_s", "train_cpu_s",
]
COLUMNS_OUT = [
    "set", "views", "trusted %", "seed", "regime", "outliers", "AP prior", "AP tri", "AP TK", "AP MVPCA",
    "AP LR6", "AP LR9", "AP LR9 std", "AP LR30 3D", "cov@p95 prior", "cov@p95 LR9", "cov@p95 LR30 3D",
    "accepted", "clean accepted",
    "acc precision", "reproj acc med", "PA prior", "threshold", "train_s", "train_cpu_s",
]


def _cell(k: str, v) -> str:
    """A cell of column ``k``: PA, times and the trusted share with one decimal, reprojections with two, other
    floats with three."""
    if isinstance(v, np.floating):
        v = float(v)
    if not isinstance(v, float):
        return str(v)
    if k.startswith(("PA", "train_", "reproj", "trusted %")):
        return f"{v:.1f}" if k.startswith(("PA", "train_", "trusted %")) else f"{v:.2f}"
    return f"{v:.3f}"


def table(report: Report, rows: list[dict], columns: list[str], title: str) -> str:
    """``rows`` (each row's ``columns``) as a table of ``report``, in markdown."""
    t = report.table(columns, title=title, formats={c: (lambda v, c=c: _cell(c, v)) for c in columns})
    for r in rows:
        t.add(**{k: r.get(k) for k in columns})
    return t.markdown()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sets", nargs="+", default=["Cheetah", "Monkey", "synth", "human"])
    p.add_argument("--views", nargs="+", type=int, default=[2, 3])
    p.add_argument("--trusted", nargs="+", type=float, default=[0.01, 0.02])
    p.add_argument("--regimes", nargs="+", default=["clean", "gross", "subtle"],
                   choices=["clean", "gross", "subtle"])
    p.add_argument("--max-frames", type=int, default=700)
    p.add_argument("--synth-frames", type=int, default=700)
    p.add_argument("--seeds", nargs="+", type=int, default=[0])
    p.add_argument("--prior", nargs="*", default=[], metavar="PART.FIELD=VALUE",
                   help="PriorConfig overrides, e.g. training.max_steps=4000 model.dims=256,128,64")
    p.add_argument("--no-baselines", action="store_true", help="only the prior (faster)")
    add_json_argument(p)
    args = p.parse_args(argv)
    report = Report("nrsfm", args)
    torch.set_num_threads(1)
    rows, notes = [], []
    for seed in args.seeds:
        cfg = PriorConfig(seed=seed).with_overrides(args.prior)
        for name in args.sets:
            for v in args.views:
                if name in ("synth", "human"):
                    data = (load_synth(v, args.synth_frames) if name == "synth"
                            else load_synth(v, args.synth_frames, "human", size=(1000, 1000)))
                else:
                    data = load_real(name, v, args.max_frames)
                if data is None:
                    print(f"skipping {name} with {v} views (not available)", file=sys.stderr)
                    continue
                if seed == args.seeds[0]:
                    notes.append(f"{name} V={v}: {data['note']}")
                for frac in args.trusted:
                    rows.extend(run_set(name, data, v, frac, cfg, seed, args.regimes, not args.no_baselines))
    clean = [r for r in rows if r["regime"] == "clean"]
    corr = [r for r in rows if r["regime"] != "clean"]
    if clean:
        print(table(report, clean, COLUMNS_3D,
                    "3D from clean candidates (PA-MPJPE in % of the shape radius; reprojection in % of the box)"))
        print()
    if corr:
        print(table(report, corr, COLUMNS_OUT, "Outlier filtering (30% of the non-trusted samples corrupted)"))
        print()
    if args.prior:
        report.note(f"prior overrides: {' '.join(args.prior)}")
    for n in notes:
        report.note(f"- {n}")
    report.data["rows"] = rows
    report.write(args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
