"""Which detector settings make the best first bootstrap iteration on the demo scene.

Trains the detector the way iteration 1 of ``mbw fit`` sees it: on the labeled set of a finished
demo run's iteration 0 (the manual labels plus the flow tracks the prior accepted, with their
boxes), then predicts every sample of the scene and scores the predictions against the ground
truth (PCK AUC over thresholds 0-0.2, PCK@0.05 and PCK@0.1, box-diagonal normalised; ``AUC
unlabeled`` leaves the training samples out). Each setting is one line of ``--settings``, a
comma-separated list of ``key=value`` overrides of the baseline (``hrnet_tiny_w8``, 3 epochs of
3200 crops, lr 2e-3, sigma 1.5, 128 px crops, 32 px heatmaps). Two label variants isolate the
flow tracks' share of the error: ``labels=gt_same`` (the ground truth at the same samples) and
``labels=gt_spread`` (the ground truth on as many frames spread evenly over the video), and
``labels=gt_all`` gives the ceiling of the detector at a training budget (the ground truth on every
sample, as if a perfect filter had accepted them all; ``AUC unlabeled`` is then undefined); every
variant keeps the iteration's boxes. ``iteration=K`` trains on the labeled set of the run's
iteration K instead of 0 (what iteration K+1 of ``mbw fit`` trains on, here from scratch). Two
variants ask whether masking single joints of pseudo-labels would help: ``drop_residual=T``
drops (marks missing, so the loss ignores them) every joint of an accepted pseudo-label whose
residual under the run's prior is above T (a box-diagonal fraction, what the method could do);
``labels=mask_true`` drops those whose true error is above 5% (an oracle: the most it could buy).

    python -m mbw fit --config conf/demo.yaml --trainer.default_root_dir /tmp/demo   # once
    python -m benchmarks.detector_settings --run /tmp/demo \\
        --settings "" "labels=gt_same" "backbone=hrnet_tiny_w16" "backbone=hrnet_tiny_w16,lr=5e-3"

Prints a markdown table (``--json PATH``: its rows); each setting takes 1.5-5 minutes on 2 CPU cores.
"""

from __future__ import annotations

import argparse
import logging
import tempfile
import time
import warnings
from dataclasses import asdict, dataclass

import numpy as np
import torch

from benchmarks.detector_training import detector_trainer, parse_setting
from benchmarks.table import Report, add_json_argument


@dataclass(frozen=True)
class Setting:
    """One detector training run (the baseline is the demo's detector before this study)."""

    backbone: str = "hrnet_tiny_w8"
    epochs: int = 3
    samples_per_epoch: int = 3200
    lr: float = 2e-3
    sigma: float = 1.5
    input_size: int = 128
    heatmap_size: int = 32
    batch_size: int = 16
    flip_test: bool = False
    labels: str = "flow"  # flow (the run's labels) | gt_same | gt_spread | gt_all | mask_true
    iteration: int = 0
    drop_residual: float = float("inf")
    seed: int = 0  # torch's, the DataModule's (sampling, augmentation, held-out split) and the detector's

    @classmethod
    def parse(cls, text: str) -> Setting:
        return parse_setting(cls(), text)


def training_labels(run: str, W_gt: np.ndarray, s: Setting):
    """The labeled set of the run's iteration ``s.iteration``, or a variant of it."""
    from mbw.boxes import box_diagonal
    from mbw.labels import LabelSet

    labels = LabelSet.load(f"{run}/iterations/iter_{s.iteration:02d}/labels.npz")
    mode = s.labels
    pseudo = (labels.accepted & ~labels.manual)[..., None]  # (N, V, 1)
    if np.isfinite(s.drop_residual):
        drop = pseudo & (np.nan_to_num(labels.residual, nan=0.0) > s.drop_residual)
        labels.W = np.where(drop[..., None], np.nan, labels.W).astype(np.float32)
    if mode == "gt_same":
        labels.W = np.where(labels.accepted[..., None, None], W_gt, np.nan).astype(np.float32)
    elif mode == "gt_spread":
        frames = np.linspace(0, len(W_gt) - 1, int(labels.accepted.sum()) // labels.num_views).round().astype(int)
        acc = np.zeros_like(labels.accepted)
        acc[frames] = True
        labels.accepted = acc
        labels.W = np.where(acc[..., None, None], W_gt, np.nan).astype(np.float32)
    elif mode == "gt_all":  # the ceiling: a perfect filter that accepted every sample
        labels.accepted = np.ones_like(labels.accepted)
        labels.W = W_gt.astype(np.float32)
    elif mode == "mask_true":
        err = np.linalg.norm(labels.W - W_gt, axis=-1) / box_diagonal(W_gt.astype(np.float64))[..., None]
        labels.W = np.where((pseudo & (err > 0.05))[..., None], np.nan, labels.W).astype(np.float32)
    elif mode != "flow":
        raise SystemExit(f"labels must be flow, gt_same, gt_spread, gt_all or mask_true, not {mode!r}")
    return labels


def run_setting(s: Setting, run: str, cache: str | None) -> dict[str, float]:
    from mbw.boxes import box_diagonal
    from mbw.codecs.heatmaps import HeatmapCodec
    from mbw.datamodules import SyntheticDataModule
    from mbw.inference import predict_keypoints
    from mbw.metrics import pck, pck_auc
    from mbw.models.detector import KeypointDetector
    from mbw.sequence import all_samples

    torch.manual_seed(s.seed)
    codec = HeatmapCodec(s.input_size, s.heatmap_size, s.sigma)  # the detector's, and so its crops'
    dm = SyntheticDataModule(cache_dir=cache, codec=codec,
                             batch_size=s.batch_size, samples_per_epoch=s.samples_per_epoch, seed=s.seed)
    dm.setup("fit")
    gt = dm.ground_truth
    W_gt = np.asarray(gt.W, np.float32)
    diag = box_diagonal(W_gt.astype(np.float64))
    labels = training_labels(run, W_gt, s)
    dm.set_labels(labels)
    model = KeypointDetector.from_skeleton(dm.skeleton, backbone=s.backbone, codec=codec, lr=s.lr,
                                           flip_test=s.flip_test, seed=s.seed)
    out = tempfile.mkdtemp(prefix="mbw-detector-settings-")
    trainer = detector_trainer(s.epochs, out, accelerator="cpu", progress=False, reload_dataloaders_every_n_epochs=1)
    t0 = time.perf_counter()
    trainer.fit(model, datamodule=dm)
    seconds = time.perf_counter() - t0
    best = trainer.checkpoint_callback.best_model_path
    if best:
        model = KeypointDetector.load_from_checkpoint(best)
    seq = dm.sequence
    W, _ = predict_keypoints(model, seq, all_samples(seq.num_frames, seq.num_views), labels.box, progress=False)
    unl = ~labels.accepted
    return {
        "train samples": int(labels.accepted.sum()),
        "train s": seconds,
        "PCK AUC": pck_auc(W, W_gt, diag),
        "PCK@0.05": pck(W, W_gt, diag, 0.05),
        "PCK@0.1": pck(W, W_gt, diag, 0.1),
        "AUC unlabeled": pck_auc(W[unl], W_gt[unl], diag[unl]) if unl.any() else float("nan"),
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--run", required=True, help="a finished demo run directory (its iterations/iter_XX)")
    p.add_argument("--settings", nargs="+", default=[""], help="comma-separated key=value overrides per run")
    p.add_argument("--cache", default=None, help="scene cache (default $MBW_CACHE)")
    p.add_argument("--threads", type=int, default=2)
    add_json_argument(p)
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    warnings.filterwarnings("ignore")
    logging.getLogger("lightning.pytorch").setLevel(logging.ERROR)
    base = asdict(Setting())
    rows = []
    for text in args.settings:
        s = Setting.parse(text)
        changed = ", ".join(f"{k}={v}" for k, v in asdict(s).items() if v != base[k]) or "baseline"
        res = run_setting(s, args.run, args.cache)
        rows.append((changed, res))
        print(f"{changed}: " + ", ".join(f"{k} {v:.4g}" for k, v in res.items()), flush=True)
    report = Report("detector_settings", args)
    table = report.table(["setting", *rows[0][1]], formats={"train samples": ".0f", "train s": ".0f"})
    for name, res in rows:
        table.add(name, **res)
    print("\n" + table.markdown())
    report.write(args.json)


if __name__ == "__main__":
    main()
