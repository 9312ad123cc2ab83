"""Do the ensembles that cost no extra training tell wrong joints apart better than the heatmap
peak does? (Issue 23, items 3 and 4.)

For each finished run on a synthetic scene, the last iteration's detected pseudo-label joints
(present, not manual, from the detector) and these signals of each:

* ``ratio``: the residual under the iteration's prior over its threshold (log), what the
  likelihood uses;
* ``peak``: the final detector's heatmap peak (flip-averaged, as the run predicted), what the
  likelihood uses;
* ``iterations``: the distance from the label to the previous iteration's detection of the same
  joint (the detectors of the last two iterations as an ensemble; log, over the box diagonal);
* ``flip``: the distance between the final detector's prediction on the crop and on its mirror
  image (the flip pass as an ensemble; log, over the box diagonal);
* ``second mode``: the flip-averaged heatmap's highest value more than 3 heatmap pixels from its
  peak, over the peak;
* ``twin``: the heatmap's value at the left/right twin's peak, over its own peak.

The final detector (``RUN/detector.ckpt``) predicts every sample again at the boxes the last
iteration predicted at (the previous iteration's); the printed ``max |re-prediction - run|`` checks
that this reproduces the run's own detections. Wrong: more than 5% of the true box diagonal off.

The first table gives each signal's average precision at ranking the wrong joints first. The
second fits a logistic model on feature sets, within each ``--groups`` label, on all runs of the
group but one, and gives its average precision and expected calibration error on the one left
out (out of sample, as the issue asks).

    python -m benchmarks.ensemble_signals --runs RUN... --scenes SCENE... --groups demo demo human ... [--json PATH]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from benchmarks.table import Report, add_json_argument

SIGNALS = ("ratio", "peak", "iterations", "flip", "second mode", "twin")
#: signals where a higher value means more likely right (their AP ranks by the negative)
HIGHER_IS_RIGHT = ("peak",)
FEATURE_SETS = (("ratio", "peak"), ("ratio", "peak", "iterations"), ("ratio", "peak", "flip"),
                ("ratio", "peak", "second mode", "twin"), SIGNALS)


def _log_distance(a: np.ndarray, b: np.ndarray, diag: np.ndarray) -> np.ndarray:
    d = np.linalg.norm(np.asarray(a, np.float64) - b, axis=-1) / diag
    return np.log(np.nan_to_num(d, nan=1.0) + 1e-3)


def final_detector_signals(run: Path, scene: Path, box: np.ndarray) -> dict[str, np.ndarray]:
    """The final detector's predictions of every sample at ``box`` (N, V, 4): ``W`` (flip-averaged)
    and ``W_plain``, ``W_mirror`` (N, V, P, 2) full-image pixels; ``peak``, ``second mode`` and
    ``twin`` (N, V, P)."""
    import torch

    from mbw.datamodules import MBWZooDataModule
    from mbw.datamodules.crops import KeypointCropDataset
    from mbw.models.detector import load_detector
    from mbw.sequence import all_samples

    dm = MBWZooDataModule(root=scene)
    dm.setup("fit")
    seq = dm.sequence
    model = load_detector(run / "detector.ckpt", dm.skeleton).eval()
    n, v, p = seq.num_frames, seq.num_views, model.hp.num_joints
    out = {k: np.full((n, v, p, 2), np.nan, np.float32) for k in ("W", "W_plain", "W_mirror")}
    out |= {k: np.full((n, v, p), np.nan, np.float32) for k in ("peak", "second mode", "twin")}
    ds = KeypointCropDataset(seq, all_samples(n, v), None, box, codec=model.codec, augment=False, num_joints=p)
    perm = model.skeleton.flip_permutation()
    with torch.inference_mode():
        for batch in torch.utils.data.DataLoader(ds, batch_size=64, shuffle=False):
            images, A = batch["image"], batch["affine"].float()  # (B, 3, S, S), (B, 2, 3) crop -> image
            f, w = batch["frame"].numpy(), batch["view"].numpy()
            plain = model(images).float()  # (B, P, h, h)
            mirror = model(images.flip(-1)).float().flip(-1)[:, perm]
            mean = 0.5 * (plain + mirror)
            for key, hm in (("W", mean), ("W_plain", plain), ("W_mirror", mirror)):
                xy, pk = model.codec.decode(hm)  # (B, P, 2) crop px, (B, P)
                out[key][f, w] = (xy @ A[:, :, :2].transpose(1, 2) + A[:, None, :, 2]).numpy()
                if key == "W":
                    out["peak"][f, w] = pk.numpy()
            h, wd = mean.shape[-2:]
            flat = mean.flatten(-2)  # (B, P, h*w)
            top = flat.max(-1).values.clamp_min(1e-6)  # (B, P)
            at = flat.argmax(-1)  # (B, P)
            ys, xs = torch.meshgrid(torch.arange(h), torch.arange(wd), indexing="ij")
            far = (ys.flatten() - (at // wd)[..., None]) ** 2 + (xs.flatten() - (at % wd)[..., None]) ** 2 > 9
            second = torch.where(far, flat, torch.zeros_like(flat)).max(-1).values
            out["second mode"][f, w] = (second.clamp_min(0) / top).numpy()
            twin = flat.gather(-1, at[:, perm, None])[..., 0]  # each joint's map at its twin's peak
            out["twin"][f, w] = (twin.clamp_min(0) / top).numpy()
    return out


def run_signals(run: Path, scene: Path) -> tuple[dict[str, np.ndarray], float]:
    """Flat signals and ``right`` of the last iteration's detected pseudo-label joints, and the
    largest difference between the re-predicted and the run's own detections (pixels)."""
    from mbw.evaluation import likelihood_evidence, pseudo_label_joints
    from mbw.io.ground_truth import load_ground_truth
    from mbw.labels import LabelSet

    its = sorted((run / "iterations").glob("iter_*"))
    if len(its) < 3:
        raise SystemExit(f"{run}: needs two detector iterations (iter_01, iter_02, ...)")
    labels = LabelSet.load(its[-1] / "labels.npz")
    with np.load(its[-1] / "candidates.npz") as c:
        W_run = c["W_raw"]
    with np.load(its[-2] / "candidates.npz") as c:
        W_before = c["W"]
    det = final_detector_signals(run, scene, LabelSet.load(its[-2] / "labels.npz").box)
    W_gt = np.asarray(load_ground_truth(scene).W[: labels.num_frames], np.float64)
    # ratio, peak (NaN but for detections) and right of the pseudo-label joints, flat
    ev = likelihood_evidence(labels, W_gt, det["peak"])
    b = labels.box.astype(np.float64)
    diag = np.hypot(b[..., 2] - b[..., 0], b[..., 3] - b[..., 1])[..., None]  # the labels' own box, not the truth's
    flat = pseudo_label_joints(labels, W_gt)  # the joints ev holds, in its order
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.log(np.clip(ev["ratio"], 1e-3, None))
    signals = {"ratio": ratio, "peak": ev["peak"], "iterations": _log_distance(labels.W, W_before, diag)[flat],
               "flip": _log_distance(det["W_plain"], det["W_mirror"], diag)[flat],
               "second mode": det["second mode"][flat], "twin": det["twin"][flat], "right": ev["right"]}
    keep = np.isfinite(ratio) & np.isfinite(ev["peak"])  # detections with a residual
    return {k: a[keep] for k, a in signals.items()}, float(np.nanmax(np.abs(det["W"] - W_run)))


def _design(d: dict[str, np.ndarray], feats: tuple[str, ...]) -> np.ndarray:
    return np.column_stack([np.ones(len(d["right"]))] + [d[k].astype(np.float64) for k in feats])


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--runs", type=Path, nargs="+", required=True, help="finished runs on synthetic scenes")
    p.add_argument("--scenes", type=Path, nargs="+", required=True, help="each run's scene folder")
    p.add_argument("--groups", nargs="+", required=True,
                   help="a label per run: models are fitted and tested within a group, leaving one run out")
    add_json_argument(p)
    args = p.parse_args()
    if not len(args.runs) == len(args.scenes) == len(args.groups):
        p.error("give one --scenes folder and one --groups label per run")

    from mbw.likelihood import calibration, fit_logistic
    from mbw.metrics import average_precision

    report = Report("ensemble_signals", args)
    single = report.table(["run", "joints", "wrong", "max |re-prediction - run| px"]
                          + [f"AP {s}" for s in SIGNALS], stream=True)
    data = {}
    for run, scene in zip(args.runs, args.scenes, strict=True):
        d, diff = run_signals(run, scene)
        data[run] = d
        wrong = ~d["right"]
        single.add(run.name, len(wrong), wrong.mean(), diff,
                   *(average_precision(-d[s] if s in HIGHER_IS_RIGHT else d[s], wrong) for s in SIGNALS))
    models = report.table(["group", "features", "left-out run", "AP 1-p", "ECE"], stream=True)
    for group in dict.fromkeys(args.groups):
        members = [r for r, g in zip(args.runs, args.groups, strict=True) if g == group]
        for feats in FEATURE_SETS:
            for test in members:
                train = [r for r in members if r != test] or [test]
                coef = fit_logistic(np.concatenate([_design(data[r], feats) for r in train]),
                                    np.concatenate([data[r]["right"] for r in train]).astype(np.float64))
                prob = 1.0 / (1.0 + np.exp(-(_design(data[test], feats) @ coef)))
                models.add(group, " + ".join(feats), test.name, average_precision(1 - prob, ~data[test]["right"]),
                           calibration(prob, data[test]["right"])[0])
    report.write(args.json)


if __name__ == "__main__":
    main()
