"""Where the error of a finished run on a synthetic scene is: which joints, what kind, and what
post-processing would (not) fix it.

Reads the labeled set of one iteration of a run (default the last), the scene's ground truth and
skeleton, and prints, all normalised by the true box diagonal:

* PCK AUC (thresholds 0-0.2), PCK@0.05, the share of gross joints (error above 10%) and the
  share of samples whose every joint is within 5% (the accepted-precision test), with the median
  of each sample's worst joint;
* what the gross joints are: on their left/right partner's true position (a swap), on any other
  joint's true position, occluded;
* the gross share per joint;
* PCK AUC after temporal smoothing of every joint (moving median and moving mean, 3-9 frames):
  if smoothing does not help, the errors are correlated over time, not jitter;
* with ``--prior``: a shape prior fitted as the run fits it (manual labels trusted, the labels as
  candidates) and PCK AUC when its reprojection replaces every joint, or only the joints whose
  residual is above a threshold;
* with ``--confidence``: the run's final detector (``RUN/detector.ckpt``) predicts every sample
  again, and how well its per-joint heatmap confidence flags its own joints that are more than
  5% off (precision and recall of dropping the least confident, and average precision), against
  the run's per-joint prior residual flagging such joints in the iteration's accepted pseudo-labels.

    python benchmarks/error_analysis.py --run /tmp/demo --prior --confidence \\
        --scene $MBW_CACHE/synth-2_v2_n300_320x240_s0_lf0.015_cn1
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view


def smooth(W: np.ndarray, window: int, how: str) -> np.ndarray:
    """(N, ...) smoothed along axis 0 by a centred moving median or mean (edges padded)."""
    half = window // 2
    padded = np.concatenate([np.repeat(W[:1], half, 0), W, np.repeat(W[-1:], half, 0)], 0)
    win = sliding_window_view(padded, window, axis=0)  # (N, ..., window)
    return np.median(win, -1) if how == "median" else win.mean(-1)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--run", type=Path, required=True, help="a finished run on a synthetic scene")
    p.add_argument("--scene", type=Path, required=True,
                   help="the scene folder (ground_truth.npz, skeleton.json), e.g. $MBW_CACHE/synth-...")
    p.add_argument("--iteration", type=int, default=None, help="default: the last one")
    p.add_argument("--prior", action="store_true", help="also fit a prior and try its reprojection")
    p.add_argument("--prior-steps", type=int, default=800)
    p.add_argument("--confidence", action="store_true",
                   help="also rate the final detector's confidence as a flag of wrong joints")
    args = p.parse_args()

    from mbw.boxes import box_diagonal
    from mbw.labels import LabelSet
    from mbw.metrics import average_precision, pck, pck_auc
    from mbw.skeleton import Skeleton

    its = sorted((args.run / "iterations").glob("iter_*"))
    it_dir = its[-1] if args.iteration is None else args.run / "iterations" / f"iter_{args.iteration:02d}"
    labels = LabelSet.load(it_dir / "labels.npz")
    root = args.scene
    gt = np.load(root / "ground_truth.npz")
    sk = Skeleton.load(root / "skeleton.json")
    W_gt = gt["W"][: labels.num_frames].astype(np.float64)
    vis = gt["visible"][: labels.num_frames]
    W = labels.W.astype(np.float64)
    diag = box_diagonal(W_gt)
    err = np.linalg.norm(W - W_gt, axis=-1) / diag[..., None]  # (N, V, P)
    worst = np.nanmax(err, -1)
    gross = err > 0.1
    perm = np.asarray(sk.flip_permutation())
    swapped = gross & (np.linalg.norm(W - W_gt[:, :, perm], axis=-1) / diag[..., None] < 0.05)
    d_all = np.linalg.norm(W[:, :, :, None] - W_gt[:, :, None], axis=-1) / diag[..., None, None]
    P = W.shape[2]
    d_all[:, :, np.arange(P), np.arange(P)] = np.inf
    near_other = gross & (d_all.min(-1) < 0.05)

    print(f"run {args.run}, {it_dir.name}: {labels.num_frames} frames x {labels.num_views} views x {P} joints")
    print("\n| measure | value |\n|---|---|")
    rows = [
        ("PCK AUC (0-0.2)", pck_auc(W, W_gt, diag)),
        ("PCK@0.05", pck(W, W_gt, diag, 0.05)),
        ("joints off by more than 10% (gross)", gross.mean()),
        ("samples with every joint within 5%", float((worst <= 0.05).mean())),
        ("median over samples of the worst joint's error", float(np.nanmedian(worst))),
        ("gross joints on their left/right partner's true position", swapped.sum() / max(1, gross.sum())),
        ("gross joints on some other joint's true position", near_other.sum() / max(1, gross.sum())),
        ("gross joints that are occluded", (gross & ~vis).sum() / max(1, gross.sum())),
        ("occluded joints (all)", float((~vis).mean())),
    ]
    for name, val in rows:
        print(f"| {name} | {val:.3f} |")

    print("\n| joint | gross share |\n|---|---|")
    for name, val in sorted(zip(sk.names, gross.mean((0, 1)), strict=True), key=lambda t: -t[1]):
        print(f"| {name} | {val:.3f} |")

    print("\n| temporal smoothing | PCK AUC | PCK@0.05 |\n|---|---|---|")
    print(f"| none | {pck_auc(W, W_gt, diag):.4f} | {pck(W, W_gt, diag, 0.05):.4f} |")
    for how in ("median", "mean"):
        for window in (3, 5, 7, 9):
            Ws = smooth(W, window, how)
            auc, p05 = pck_auc(Ws, W_gt, diag), pck(Ws, W_gt, diag, 0.05)
            print(f"| moving {how}, {window} frames | {auc:.4f} | {p05:.4f} |")

    if args.prior:
        from mbw.prior import PriorConfig, PriorScoringConfig, PriorTrainingConfig, ShapePriorFilter

        manual = labels.manual
        flt = ShapePriorFilter(PriorConfig(seed=0, training=PriorTrainingConfig(max_steps=args.prior_steps),
                                           scoring=PriorScoringConfig(denoise_factor=None)))
        res = flt.fit(W.astype(np.float32), manual).score(W.astype(np.float32))
        print(f"\nprior fitted (manual labels trusted, threshold {flt.threshold:.3f})")
        print("\n| replaced by the reprojection | PCK AUC | PCK@0.05 |\n|---|---|---|")
        print(f"| nothing | {pck_auc(W, W_gt, diag):.4f} | {pck(W, W_gt, diag, 0.05):.4f} |")
        R = np.where(manual[..., None, None], W, res.W_hat.astype(np.float64))
        print(f"| every joint | {pck_auc(R, W_gt, diag):.4f} | {pck(R, W_gt, diag, 0.05):.4f} |")
        for t in (0.02, 0.05, 0.08, 0.12):
            X = np.where(((res.residual > t) & ~manual[..., None])[..., None], R, W)
            print(f"| joints with residual > {t} | {pck_auc(X, W_gt, diag):.4f} | {pck(X, W_gt, diag, 0.05):.4f} |")

    if args.confidence:
        from mbw.datamodules import MBWZooDataModule
        from mbw.inference import predict_keypoints
        from mbw.models.detector import load_detector
        from mbw.sequence import all_samples

        dm = MBWZooDataModule(root=root)
        dm.setup("fit")
        model = load_detector(args.run / "detector.ckpt", dm.skeleton)
        seq = dm.sequence
        Wd, conf = predict_keypoints(model, seq, all_samples(seq.num_frames, seq.num_views), labels.box, progress=False)
        conf = conf.reshape(err.shape)
        bad = np.linalg.norm(Wd - W_gt, axis=-1) / diag[..., None] > 0.05
        print(f"\nfinal detector: {bad.mean():.3f} of its joints more than 5% off")
        print("\n| dropped | share of joints | wrong among dropped | wrong ones found |\n|---|---|---|---|")
        for q in (0.05, 0.1, 0.2, 0.3):
            drop = conf < np.quantile(conf, q)
            print(f"| lowest {q:.0%} confidence | {drop.mean():.3f} | {bad[drop].mean():.3f} | "
                  f"{drop[bad].mean():.3f} |")
        pseudo = labels.accepted & ~labels.manual  # (N, V): what the next detector trains on
        res = np.nan_to_num(labels.score, nan=0.0)[pseudo]
        bad_labels = (err > 0.05)[pseudo]
        for t in (0.03, 0.05):
            drop = res > t
            print(f"| accepted pseudo-labels' prior residual > {t} | {drop.mean():.3f} | "
                  f"{bad_labels[drop].mean():.3f} | {drop[bad_labels].mean():.3f} |")
        print("\n| flag of joints more than 5% off | average precision | share of such joints |\n|---|---|---|")
        print(f"| detector confidence (low first) | {average_precision(-conf.ravel(), bad.ravel()):.3f} | "
              f"{bad.mean():.3f} |")
        ap = average_precision(res, bad_labels)
        print(f"| accepted pseudo-labels' prior residual (high first) | {ap:.3f} | {bad_labels.mean():.3f} |")


if __name__ == "__main__":
    main()
