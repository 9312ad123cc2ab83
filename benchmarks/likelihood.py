"""Fit and check the per-joint likelihood (``mbw.likelihood``) and the joint rules of selection on
finished runs of synthetic scenes.

For every iteration of each run it reads the labels (``iter_XX/labels.npz``: each joint's residual
under the prior, its decision) and what the iteration chose from (``iter_XX/candidates.npz``: the
detections and their heatmap peak), and the scene's ground truth. A joint is *right* when the
label is within 5% of the true box diagonal of the truth. It prints

* the likelihood model fitted on the ``--fit`` runs (the coefficients ``SelectConfig.likelihood``
  defaults to), and on every run its expected calibration error (ECE, 10 bins) and the average
  precision of ``1 - likelihood``, of the residual and of ``1 - peak`` at flagging wrong
  joints (higher is better);
* for the detector iterations, what a heatmap-peak floor (``select.min_peak``) would do
  to the accepted joints: their precision and their coverage of the right visible joints.

    python -m benchmarks.likelihood --fit /tmp/demo-s0 --runs /tmp/demo-s0 /tmp/demo-s1 \\
        --detector /tmp/demo-s0:1=ITER1.ckpt \\
        --scenes $MBW_CACHE/synth-2_v2_n300_320x240_s0_lf0.015_cn1 $MBW_CACHE/synth-2_v2_n300_320x240_s1_lf0.015_cn1

``--leave-one-out`` scores each run with the model fitted on the other ``--fit`` runs (every
iteration of each), to see how a fit pooled over scenes calibrates a scene it has not seen.
"""

from __future__ import annotations

import argparse
from dataclasses import asdict
from pathlib import Path

import numpy as np

from benchmarks.table import Report, add_json_argument


def detector_confidence(ckpt: Path, scene: Path, box: np.ndarray) -> np.ndarray:
    """(N, V, P) heatmap confidence of a detector checkpoint's predictions of every sample of the
    scene, cropped at ``box`` (the boxes the iteration predicted at: the previous iteration's)."""
    from mbw.datamodules import MBWZooDataModule
    from mbw.inference import predict_keypoints
    from mbw.models.detector import load_detector
    from mbw.sequence import all_samples

    dm = MBWZooDataModule(root=scene)
    dm.setup("fit")
    seq = dm.sequence
    model = load_detector(ckpt, dm.skeleton)
    _, conf = predict_keypoints(model, seq, all_samples(seq.num_frames, seq.num_views), box, progress=False)
    return conf


def joints_of(run: Path, scene: Path, detectors: dict[int, Path] | None = None) -> list[dict[str, np.ndarray]]:
    """Per iteration of ``run``: flat arrays of the labeled joints that are not manual: ratio
    (residual / threshold), confidence (NaN without a heatmap), right, trusted, visible. The
    confidence comes from ``iter_XX/candidates.npz``, or for a run written before those, from
    ``detectors[k]``, the checkpoint of iteration k's detector, run again."""
    from mbw.evaluation import likelihood_evidence, pseudo_label_joints
    from mbw.labels import LabelSet

    gt = np.load(scene / "ground_truth.npz")
    out = []
    prev_box = None
    for it in sorted((run / "iterations").glob("iter_*")):
        labels = LabelSet.load(it / "labels.npz")
        k = int(it.name[5:])
        n = labels.num_frames
        W_gt, vis = gt["W"][:n].astype(np.float64), gt["visible"][:n]
        conf = None
        cpath = it / "candidates.npz"
        if cpath.is_file():
            with np.load(cpath) as c:
                conf = c["peak"]
        elif detectors and k in detectors and prev_box is not None:
            conf = detector_confidence(detectors[k], scene, prev_box)
        prev_box = labels.box
        keep = pseudo_label_joints(labels, W_gt)
        out.append({"iteration": np.array(k), **likelihood_evidence(labels, W_gt, conf),
                    "trusted": labels.trusted[keep], "visible": vis[keep]})
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--runs", type=Path, nargs="+", required=True, help="finished runs on synthetic scenes")
    p.add_argument("--scenes", type=Path, nargs="+", required=True, help="each run's scene folder")
    p.add_argument("--fit", type=Path, nargs="*", default=[], help="runs (among --runs) to fit the model on")
    p.add_argument("--leave-one-out", action="store_true",
                   help="each run's model fitted on the --fit runs other than it (out of sample)")
    p.add_argument("--detector", nargs="*", default=[], metavar="RUN:K=CKPT",
                   help="for a run without candidates.npz: the checkpoint of its iteration K's detector")
    add_json_argument(p)
    args = p.parse_args()
    detectors: dict[Path, dict[int, Path]] = {}
    for spec in args.detector:
        run_k, ckpt = spec.split("=", 1)
        run_s, k = run_k.rsplit(":", 1)
        detectors.setdefault(Path(run_s), {})[int(k)] = Path(ckpt)
    if len(args.runs) != len(args.scenes):
        p.error("give one --scenes folder per run")
    if args.leave_one_out and len(args.fit) < 2:
        p.error("--leave-one-out needs at least two --fit runs")

    from mbw.likelihood import LikelihoodModel, calibration, fit_likelihood
    from mbw.metrics import average_precision

    data = {run: joints_of(run, scene, detectors.get(run)) for run, scene in zip(args.runs, args.scenes, strict=True)}

    def fitted(runs: list[Path]) -> LikelihoodModel:
        if not runs:
            return LikelihoodModel()
        cat = {k: np.concatenate([d[k] for run in runs for d in data[run]]) for k in ("ratio", "peak", "right")}
        return fit_likelihood(cat["ratio"], cat["peak"], cat["right"])

    model = fitted(args.fit)
    models = {run: fitted([r for r in args.fit if r != run]) if args.leave_one_out else model for run in data}
    report = Report("likelihood", args)
    report.data["model"] = asdict(model)
    report.note(f"likelihood model ({'fitted on ' + ', '.join(map(str, args.fit)) if args.fit else 'defaults'}): "
          + ", ".join(f"{k}={v:.3f}" for k, v in asdict(model).items())
          + ("; each run's table rows use the model fitted on the other --fit runs" if args.leave_one_out else ""))

    calib = report.table(["run", "iteration", "joints", "wrong", "ECE (model)", "ECE (run's own)", "AP 1-likelihood",
                          "AP residual", "AP 1-confidence"])
    for run, its in data.items():
        for d in its:
            lik = models[run](np.nan_to_num(d["ratio"], nan=1.0), d["peak"])
            wrong = ~d["right"]
            ece = calibration(lik, d["right"])[0]
            own = calibration(d["likelihood"], d["right"])[0] if np.isfinite(d["likelihood"]).any() else np.nan
            has_c = np.isfinite(d["peak"])
            ap_c = average_precision(1 - d["peak"][has_c], wrong[has_c]) if has_c.any() else np.nan
            calib.add(run.name, int(d["iteration"]), len(lik), wrong.mean(), ece, own,
                      average_precision(1 - lik, wrong), average_precision(d["ratio"], wrong), ap_c)
    print("\n" + calib.markdown())

    floors = report.table(["run", "iteration", "min_peak", "accepted joints", "precision", "coverage of right visible"],
                          formats={"min_peak": ".1f"})
    for run, its in data.items():
        for d in its:
            if not np.isfinite(d["peak"]).any():
                continue
            good = d["right"] & d["visible"]
            for floor in (0.0, 0.2, 0.3, 0.4, 0.5, 0.6):
                acc = d["trusted"] & ~(d["peak"] < floor)
                floors.add(run.name, int(d["iteration"]), floor, int(acc.sum()), d["right"][acc].mean(),
                           (acc & good).sum() / max(1, good.sum()))
    print("\n" + floors.markdown())

    levels = report.table(["run", "iteration", "every detected joint with likelihood >=", "joints", "precision",
                           "coverage of right visible"], formats={"every detected joint with likelihood >=": ".2f"})
    for run, its in data.items():
        for d in its:
            if not np.isfinite(d["peak"]).any():
                continue
            good = d["right"] & d["visible"]
            lik = models[run](np.nan_to_num(d["ratio"], nan=1.0), d["peak"])
            for t in (0.5, 0.7, 0.8, 0.9, 0.95):
                acc = lik >= t
                levels.add(run.name, int(d["iteration"]), t, int(acc.sum()), d["right"][acc].mean(),
                           (acc & good).sum() / max(1, good.sum()))
    print("\n" + levels.markdown())
    report.write(args.json)


if __name__ == "__main__":
    main()
