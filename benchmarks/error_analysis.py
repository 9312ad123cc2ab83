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
  the run's per-joint prior residual flagging such joints in the iteration's accepted pseudo-labels;
* with ``--hypotheses``: whether the correction stage (``benchmarks.correction``) can fix the
  gross joints (more than 5% off). On the final detector's predictions of every sample, and with
  ``--detector1 CKPT`` (iteration 1's detector) on iteration 1's accepted pseudo-labels: how often
  each kind of hypothesis (top-1 peak, top-2/3 peaks, the mirrored pass, the flow track, the prior's
  leave-one-out prediction, the left/right twin) lies within 5% of the truth where the label is
  gross, and what the corrected labels score (PCK AUC, share more than 5% off, kept joints'
  precision and coverage) for the full correction and with one part switched off. The prior is
  fitted as the run fits it (the run's prior settings, manual labels trusted).

    python -m benchmarks.error_analysis --run /tmp/demo --prior --confidence \\
        --scene $MBW_CACHE/synth-2_v2_n300_320x240_s0_lf0.015_cn1
    python -m benchmarks.error_analysis --run /tmp/demo --hypotheses --detector1 /tmp/epoch002.ckpt \\
        --scene $MBW_CACHE/synth-2_v2_n300_320x240_s0_lf0.015_cn1
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from benchmarks.table import Report, Table, add_json_argument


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
    p.add_argument("--hypotheses", action="store_true",
                   help="also measure the hypotheses and the correction of gross joints")
    p.add_argument("--detector1", type=Path, default=None,
                   help="with --hypotheses: iteration 1's detector checkpoint (the run keeps only the last "
                        "epoch's), to correct iteration 1's accepted pseudo-labels")
    p.add_argument("--detector", type=Path, default=None, help="with --hypotheses: default RUN/detector.ckpt")
    p.add_argument("--box-iteration", type=int, default=None,
                   help="with --hypotheses: the iteration whose boxes the detector's crops use (default: the last; "
                        "iteration k's detector predicted with iteration k-1's boxes)")
    p.add_argument("--k", type=int, default=3, help="heatmap peaks per joint")
    add_json_argument(p)
    args = p.parse_args()
    report = Report("error_analysis", args)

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

    report.note(f"run {args.run}, {it_dir.name}: {labels.num_frames} frames x {labels.num_views} views x {P} joints")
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
    _print(report, ["measure", "value"], rows)
    _print(report, ["joint", "gross share"],
           sorted(zip(sk.names, gross.mean((0, 1)), strict=True), key=lambda t: -t[1]))

    smoothing = report.table(["temporal smoothing", "PCK AUC", "PCK@0.05"], digits=4)
    smoothing.add("none", pck_auc(W, W_gt, diag), pck(W, W_gt, diag, 0.05))
    for how in ("median", "mean"):
        for window in (3, 5, 7, 9):
            Ws = smooth(W, window, how)
            auc, p05 = pck_auc(Ws, W_gt, diag), pck(Ws, W_gt, diag, 0.05)
            smoothing.add(f"moving {how}, {window} frames", auc, p05)
    print("\n" + smoothing.markdown())

    if args.prior:
        from mbw.prior import PriorConfig, PriorScoringConfig, PriorTrainingConfig, ShapePriorFilter

        manual = labels.manual
        flt = ShapePriorFilter(PriorConfig(seed=0, training=PriorTrainingConfig(max_steps=args.prior_steps),
                                           scoring=PriorScoringConfig(denoise_factor=None)))
        res = flt.fit(W.astype(np.float32), manual).score(W.astype(np.float32))
        report.note(f"\nprior fitted (manual labels trusted, threshold {flt.threshold:.3f})")
        R = np.where(manual[..., None, None], W, res.W_hat.astype(np.float64))
        replaced = [("nothing", W), ("every joint", R)] + [
            (f"joints with residual > {t}", np.where(((res.residual > t) & ~manual[..., None])[..., None], R, W))
            for t in (0.02, 0.05, 0.08, 0.12)]
        _print(report, ["replaced by the reprojection", "PCK AUC", "PCK@0.05"],
               [(name, pck_auc(X, W_gt, diag), pck(X, W_gt, diag, 0.05)) for name, X in replaced], digits=4)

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
        report.note(f"\nfinal detector: {bad.mean():.3f} of its joints more than 5% off")
        dropped = []
        for q in (0.05, 0.1, 0.2, 0.3):
            drop = conf < np.quantile(conf, q)
            dropped.append((f"lowest {q:.0%} confidence", drop.mean(), bad[drop].mean(), drop[bad].mean()))
        pseudo = labels.accepted & ~labels.manual  # (N, V): what the next detector trains on
        res = np.nan_to_num(labels.residual, nan=0.0)[pseudo]
        bad_labels = (err > 0.05)[pseudo]
        for t in (0.03, 0.05):
            drop = res > t
            dropped.append((f"accepted pseudo-labels' prior residual > {t}", drop.mean(), bad_labels[drop].mean(),
                            drop[bad_labels].mean()))
        _print(report, ["dropped", "share of joints", "wrong among dropped", "wrong ones found"], dropped)
        _print(report, ["flag of joints more than 5% off", "average precision", "share of such joints"], [
            ("detector confidence (low first)", average_precision(-conf.ravel(), bad.ravel()), bad.mean()),
            ("accepted pseudo-labels' prior residual (high first)", average_precision(res, bad_labels),
             bad_labels.mean())])

    if args.hypotheses:
        hypothesis_analysis(args, report, labels, sk, W_gt, diag)
    report.write(args.json)


def _print(report: Report, columns: list[str], rows, digits: int = 3) -> Table:
    """A table of ``rows`` (tuples in column order), kept by ``report`` and printed after a blank line."""
    table = report.table(columns, digits=digits)
    for r in rows:
        table.add(*r)
    print("\n" + table.markdown())
    return table


def hypothesis_analysis(args: argparse.Namespace, report: Report, labels, sk, W_gt: np.ndarray,
                        diag: np.ndarray) -> None:
    """``--hypotheses``: see the module docstring."""
    import time

    import torch

    from benchmarks.correction import (
        CorrectConfig,
        Kind,
        correct,
        hypothesis_set,
        leave_one_out,
        predict_hypotheses,
        swap_test,
    )
    from benchmarks.final_3d import run_prior_config
    from mbw.datamodules import MBWZooDataModule
    from mbw.inference import predict_keypoints
    from mbw.labels import JointState, LabelSet
    from mbw.metrics import pck_auc
    from mbw.models.detector import load_detector
    from mbw.prior import ShapePriorFilter
    from mbw.sequence import all_samples
    from mbw.swaps import limb_chains

    torch.set_num_threads(1)
    dm = MBWZooDataModule(root=args.scene)
    dm.setup("fit")
    seq = dm.sequence
    samples = all_samples(seq.num_frames, seq.num_views)
    manual = labels.manual
    W_manual = labels.W  # manual samples are bit-identical in every iteration's labels
    tracks = sorted((args.run / "cache").glob("tracks-*.npz"))
    W_flow = np.load(tracks[0])["W"].astype(np.float32) if tracks else None
    perm = sk.flip_permutation()
    chains = limb_chains(sk.pairs, sk.bones)
    prior_cfg = run_prior_config(args.run)
    N = labels.num_frames

    def case(title: str, ckpt: Path, box: np.ndarray, candidate: np.ndarray | None, where: np.ndarray) -> None:
        t0 = time.perf_counter()
        model = load_detector(ckpt, dm.skeleton)
        Wd, _ = predict_keypoints(model, seq, samples, box, progress=False)
        hyp = predict_hypotheses(model, seq, samples, box, k=args.k, progress=False)
        cand = (Wd if candidate is None else candidate).astype(np.float32)
        cand = np.where(manual[..., None, None], W_manual, cand)
        flt = ShapePriorFilter(prior_cfg).fit(np.where(manual[..., None, None], W_manual, Wd), manual)

        def reproject(W: np.ndarray) -> np.ndarray:
            return flt.predict(W)["W_hat"]

        loo = leave_one_out(reproject, cand)
        t_setup = time.perf_counter() - t0
        err = np.linalg.norm(cand - W_gt, axis=-1) / diag[..., None]  # (N, V, P)
        sel = where[..., None] & np.isfinite(err)  # (N, V, P) the joints this case is about
        gross = sel & (err > 0.05)
        report.note(f"\n#### {title}\n\n{int(sel.sum())} joints, {gross.sum() / max(1, sel.sum()):.3f} more than "
                    f"5% off (setup: detector passes, prior fit, leave-one-out predictions: {t_setup:.0f} s)")

        def near(xy: np.ndarray | None) -> np.ndarray:  # (N, V, P, K, 2) -> (N, V, P) any within 5%
            if xy is None:
                return np.zeros(err.shape, bool)
            d = np.linalg.norm(xy - W_gt[..., None, :], axis=-1) / diag[..., None, None]
            return (np.nan_to_num(d, nan=np.inf) <= 0.05).any(-1)

        kinds = {
            "top-1 peak": near(hyp.xy[..., :1, :]),
            "top-2/3 peaks": near(hyp.xy[..., 1:, :]),
            "mirrored pass, top-1": near(None if hyp.xy_flip is None else hyp.xy_flip[..., :1, :]),
            "mirrored pass, any of top-3": near(hyp.xy_flip),
            "flow track": near(None if W_flow is None else W_flow[:N, ..., None, :]),
            "prior's leave-one-out prediction": near(loo[..., None, :]),
            "left/right twin's label": near(cand[:, :, perm][..., None, :]),
        }
        kinds["any of these"] = np.any(list(kinds.values()), 0)
        kinds["any but the prior's"] = np.any([v for k, v in kinds.items()
                                               if k not in ("prior's leave-one-out prediction", "any of these")], 0)
        vis = np.load(args.scene / "ground_truth.npz")["visible"][:N].astype(bool)
        _print(report, ["hypothesis within 5% of the truth", f"share of the {int(gross.sum())} gross joints",
                        "of the visible ones", "of the occluded ones"],
               [(name, ok[gross].mean(), ok[gross & vis].mean(), ok[gross & ~vis].mean())
                for name, ok in kinds.items()])

        predictions = []
        for name, W in (("reprojection, from the true joints", reproject(W_gt.astype(np.float32))),
                        ("leave-one-out, from the true joints", leave_one_out(reproject, W_gt.astype(np.float32))),
                        ("reprojection, from the labels", reproject(cand)),
                        ("leave-one-out, from the labels", loo)):
            e = (np.linalg.norm(W - W_gt, axis=-1) / diag[..., None])[sel]
            predictions.append((name, np.median(e), (e <= 0.05).mean()))
        _print(report, ["the prior's prediction of a joint", "median error", "within 5%"], predictions)

        # the swap test's view of the chains that really are swapped in one view
        R = reproject(cand)
        _, swapped = swap_test(cand, chains, reproject)
        n_true = n_kept = 0
        ratios = []
        for c, chain in enumerate(chains):
            joints = sorted({j for pr in chain for j in pr})
            cp = np.arange(len(perm))
            for a, b in chain:
                cp[a], cp[b] = b, a
            for v in range(cand.shape[1]):
                Ws = cand.copy()
                Ws[:, v] = cand[:, v][:, cp]
                e0 = (np.linalg.norm(cand[:, v][:, joints] - W_gt[:, v][:, joints], axis=-1) / diag[:, v, None])
                e1 = (np.linalg.norm(Ws[:, v][:, joints] - W_gt[:, v][:, joints], axis=-1) / diag[:, v, None])
                really = where[:, v] & (e0.mean(-1) > 0.05) & (e1.mean(-1) < 0.5 * e0.mean(-1))
                Rs = reproject(Ws)
                before = np.nanmean(np.linalg.norm(cand[:, :, joints] - R[:, :, joints], axis=-1), (1, 2))
                after = np.nanmean(np.linalg.norm(Ws[:, :, joints] - Rs[:, :, joints], axis=-1), (1, 2))
                n_true += int(really.sum())
                n_kept += int((really & swapped[:, v, c]).sum())
                ratios.append((after / before)[really])
        r = np.concatenate(ratios) if ratios else np.zeros(0)
        report.note(f"\nchains (a whole limb's left/right pairs) really swapped in one view: {n_true} of "
              f"{int(where.sum()) * len(chains)} (sample, chain); the swap test keeps {n_kept} of them; the prior's "
              f"residual after swapping them back / before: median {np.median(r) if r.size else np.nan:.2f}")

        base = hypothesis_set(cand, hyp.xy, hyp.value, hyp.xy_flip, hyp.value_flip, W_flow[:N] if W_flow is not None
                              else None, None, perm)
        variants = {
            "full correction (defaults)": (CorrectConfig(), False, chains),
            "with the prior's prediction as a hypothesis": (CorrectConfig(), True, chains),
            "without the swap test": (CorrectConfig(), False, []),
            "without the motion cost (no Viterbi)": (CorrectConfig(motion_weight=0.0), False, chains),
            "one round": (CorrectConfig(rounds=1), False, chains),
            "reject cost 0.1 (more rejections)": (CorrectConfig(reject_cost=0.1), False, chains),
            "no corrections, only rejections (reject cost 0.1)": (
                CorrectConfig(kind_cost={k.name: 0.0 if k == Kind.CANDIDATE else 1.0 for k in Kind}, reject_cost=0.1),
                False, []),
        }
        print()
        corrected = report.table(["labels", "PCK AUC (0-0.2)", "joints > 5% off", "> 10% off", "kept joints",
                                  "kept joints > 5% off", "gross fixed", "good broken", "s"], stream=True,
                                 formats={"PCK AUC (0-0.2)": ".4f", "s": ".0f"})

        def row(name: str, W: np.ndarray, kept: np.ndarray, seconds: float) -> None:
            e = np.linalg.norm(W - W_gt, axis=-1) / diag[..., None]
            auc = pck_auc(W, W_gt, diag, mask=np.broadcast_to(where[..., None], err.shape))
            bad = e > 0.05
            corrected.add(name, auc, bad[sel].mean(), (e > 0.1)[sel].mean(), kept[sel].mean(), bad[sel & kept].mean(),
                          (~bad & gross).sum() / max(1, gross.sum()),
                          (bad & sel & ~gross).sum() / max(1, (sel & ~gross).sum()), seconds)

        row("as labeled (no correction)", cand, np.isfinite(cand).all(-1), 0)
        for name, (cfg, prior_kind, ch) in variants.items():
            t1 = time.perf_counter()
            res = correct(base, reproject, ch, cfg, prior_kind=prior_kind)
            sec = time.perf_counter() - t1
            kept = np.isin(res.decision, (JointState.ACCEPTED, JointState.CORRECTED)) | manual[..., None]
            W = np.where(manual[..., None, None], W_manual, res.W)  # rejected joints keep their label
            row(name, W, kept, sec)
            if name == "full correction (defaults)":
                dec = res.decision[sel]
                shares = (f"{JointState(c).name.lower()} {float((dec == c).mean()):.3f}" for c in JointState if c)
                corrected.add("... decisions: " + ", ".join(shares))
        best = np.where(kinds["any of these"][..., None], _closest(base, loo, W_gt), cand)
        row("oracle: the hypothesis nearest the truth", best, np.isfinite(best).all(-1), 0)

    its = sorted((args.run / "iterations").glob("iter_*"))
    box_it = its[-1] if args.box_iteration is None else args.run / "iterations" / f"iter_{args.box_iteration:02d}"
    last = LabelSet.load(box_it / "labels.npz")
    final = args.detector or args.run / "detector.ckpt"
    if final.is_file():
        title = "The final detector's" if args.detector is None else f"{final.name}'s"
        case(f"{title} predictions of all samples (boxes of {box_it.name})", final, last.box, None, ~manual)
    else:
        report.note(f"\n(no {final}: the run has not finished; only iteration 1 is analysed)")
    if args.detector1 is not None:
        it0 = LabelSet.load(args.run / "iterations" / "iter_00" / "labels.npz")
        it1 = LabelSet.load(args.run / "iterations" / "iter_01" / "labels.npz")
        model = load_detector(args.detector1, dm.skeleton)
        Wd1, _ = predict_keypoints(model, seq, samples, it0.box, progress=False)
        cand = np.where(it1.accepted[..., None, None], it1.W, Wd1)
        case("Iteration 1's accepted pseudo-labels (with iteration 1's detector)", args.detector1, it0.box, cand,
             it1.accepted & ~manual)


def _closest(hyp, loo: np.ndarray, W_gt: np.ndarray) -> np.ndarray:
    """(N, V, P, 2) the hypothesis (or the prior's prediction) nearest the truth."""
    xy = np.concatenate([hyp.xy, loo[..., None, :]], -2)
    d = np.nan_to_num(np.linalg.norm(xy - W_gt[..., None, :], axis=-1), nan=np.inf)
    return np.take_along_axis(xy, d.argmin(-1)[..., None, None], -2)[..., 0, :]


if __name__ == "__main__":
    main()
