"""Which detector settings make the best first bootstrap iteration on a run's synthetic scene.

Trains the detector the way iteration 1 of ``mbw fit`` sees it: on the labeled set of a finished
run's iteration 0 (the manual labels plus the flow tracks the prior accepted, with their
boxes), then predicts every sample of the run's scene and scores the predictions against the ground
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

What ``--run`` takes from the run: its labeled sets (``iterations/iter_XX/labels.npz``, boxes
included) and its scene, rebuilt from the config ``mbw fit`` saved (:meth:`mbw.run_dir.RunDir.config`):
the ``data:`` section's :class:`~mbw.datamodules.SyntheticDataModule` arguments (category,
cameras, views, frames, width, height, scene_seed, label_fraction, cache_dir; ``--cache`` wins
over the run's cache_dir) and its crop margin, val_fraction and augment. A run without a saved
config gets the default scene (the 2-view demo). Everything else is the setting's, not the run's:
the detector (backbone, lr, flip_test; the rest KeypointDetector's defaults), the codec
(input_size, heatmap_size, sigma), batch_size, samples_per_epoch, epochs and seed. So pass the
run's own detector settings to reproduce its training (the human demo's:
``backbone=hrnet_tiny_w16,lr=5e-3,flip_test=true``). ``--per-joint`` adds a table of the share of
joints more than 5% of the box diagonal off, per joint and in all, and the share of those that sit
on their left/right twin's true position (a swap).

    python -m mbw fit --config conf/demo.yaml --trainer.default_root_dir /tmp/demo   # once
    python -m benchmarks.detector_settings --run /tmp/demo \\
        --settings "" "labels=gt_same" "backbone=hrnet_tiny_w16" "backbone=hrnet_tiny_w16,lr=5e-3"

    python -m mbw fit --config conf/demo_human.yaml --trainer.default_root_dir /tmp/human   # once
    OMP_NUM_THREADS=1 python -m benchmarks.detector_settings --run /tmp/human --threads 1 --per-joint \\
        --settings "backbone=hrnet_tiny_w16,lr=5e-3,flip_test=true,iteration=1,labels=gt_same"

Prints a markdown table (``--json PATH``: its rows); each setting takes 1.5-5 minutes on 2 CPU
cores on the demo, 4-8 on the human demo.
"""

from __future__ import annotations

import argparse
import logging
import tempfile
import time
import warnings
from dataclasses import asdict, dataclass
from typing import Any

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
    manual_share: float = 0.0  # the manual labels' share of the crops (every table here was measured at 0;
    # the package's default is now 0.2)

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


#: the DataModule arguments ``--run`` takes from the run besides its scene (the rest are the setting's)
RUN_DATA_ARGS = ("margin", "val_fraction", "augment")


def run_scene(run: str) -> tuple[dict[str, Any], str]:
    """The :class:`~mbw.datamodules.SyntheticDataModule` arguments of the run's scene (its own
    arguments and :data:`RUN_DATA_ARGS`) from the config ``mbw fit`` saved in the run, and where
    they came from; none (the default scene, the 2-view demo) for a run without a saved config."""
    import inspect

    import yaml

    from mbw.datamodules import SyntheticDataModule
    from mbw.run_dir import RunDir

    path = RunDir(run).config()
    if path is None:
        return {}, f"{run} has no saved config: the default scene (the 2-view demo)"
    data = (yaml.safe_load(path.read_text()) or {}).get("data") or {}
    name = str(data.get("class_path", ""))
    if name.rpartition(".")[2] != SyntheticDataModule.__name__:
        raise SystemExit(f"{path}: data is {name or 'not named'}, not a SyntheticDataModule (the benchmark "
                         "needs the scene's ground truth)")
    own = set(inspect.signature(SyntheticDataModule.__init__).parameters) - {"self", "kwargs"}
    values = {k: v for k, v in (data.get("init_args") or {}).items() if k in own | set(RUN_DATA_ARGS)}
    return values, f"scene from {path}: " + ", ".join(f"{k}={v}" for k, v in values.items())


def run_setting(s: Setting, run: str, scene: dict[str, Any], cache: str | None
                ) -> tuple[dict[str, float], dict[str, Any]]:
    """One setting's row, and its wrong joints: ``wrong`` (P,) the share of each joint more than
    5% of the box diagonal off, ``all`` that share over every joint, ``swaps`` the share of those
    wrong joints that sit within 5% of their left/right twin's true position, ``names``."""
    from mbw.boxes import box_diagonal
    from mbw.codecs.heatmaps import HeatmapCodec
    from mbw.datamodules import SyntheticDataModule
    from mbw.inference import predict_keypoints
    from mbw.metrics import pck, pck_auc
    from mbw.models.detector import KeypointDetector
    from mbw.sequence import all_samples

    torch.manual_seed(s.seed)
    codec = HeatmapCodec(s.input_size, s.heatmap_size, s.sigma)  # the detector's, and so its crops'
    scene = dict(scene)
    scene["cache_dir"] = cache if cache is not None else scene.get("cache_dir")
    dm = SyntheticDataModule(**scene, codec=codec,
                             batch_size=s.batch_size, samples_per_epoch=s.samples_per_epoch, seed=s.seed,
                             manual_share=s.manual_share)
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
    perm = dm.skeleton.flip_permutation()
    wrong = ~(np.linalg.norm(W - W_gt, axis=-1) / diag[..., None] <= 0.05)  # (N, V, P); a missing joint is wrong
    twin = np.linalg.norm(W - W_gt[:, :, perm], axis=-1) / diag[..., None] <= 0.05
    joints = {"names": list(dm.skeleton.names), "wrong": 1 - np.asarray(pck(W, W_gt, diag, 0.05, per_joint=True)),
              "all": 1 - pck(W, W_gt, diag, 0.05), "swaps": float((wrong & twin).sum() / max(1, wrong.sum()))}
    return {
        "train samples": int(labels.accepted.sum()),
        "train s": seconds,
        "PCK AUC": pck_auc(W, W_gt, diag),
        "PCK@0.05": pck(W, W_gt, diag, 0.05),
        "PCK@0.1": pck(W, W_gt, diag, 0.1),
        "AUC unlabeled": pck_auc(W[unl], W_gt[unl], diag[unl]) if unl.any() else float("nan"),
    }, joints


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--run", required=True,
                   help="a finished run on a synthetic scene (its iterations/iter_XX and saved config)")
    p.add_argument("--settings", nargs="+", default=[""], help="comma-separated key=value overrides per run")
    p.add_argument("--cache", default=None, help="scene cache (default the run's cache_dir, else $MBW_CACHE)")
    p.add_argument("--per-joint", action="store_true",
                   help="also print the share of wrong joints (more than 5%% off) per joint and of swaps")
    p.add_argument("--threads", type=int, default=2)
    add_json_argument(p)
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    warnings.filterwarnings("ignore")
    logging.getLogger("lightning.pytorch").setLevel(logging.ERROR)
    report = Report("detector_settings", args)
    scene, source = run_scene(args.run)
    report.note(source)
    base = asdict(Setting())
    rows = []
    for text in args.settings:
        s = Setting.parse(text)
        changed = ", ".join(f"{k}={v}" for k, v in asdict(s).items() if v != base[k]) or "baseline"
        res, joints = run_setting(s, args.run, scene, args.cache)
        rows.append((changed, res, joints))
        print(f"{changed}: " + ", ".join(f"{k} {v:.4g}" for k, v in res.items()), flush=True)
    table = report.table(["setting", *rows[0][1]], formats={"train samples": ".0f", "train s": ".0f"})
    for name, res, _ in rows:
        table.add(name, **res)
    print("\n" + table.markdown())
    if args.per_joint:  # one column per setting: the share of each joint more than 5% off
        names = [str(k + 1) for k in range(len(rows))]
        per = report.table(["joint", *names], title="wrong joints (more than 5% of the box diagonal off), settings: "
                           + "; ".join(f"{k} = {name}" for k, (name, _, _) in zip(names, rows, strict=True)),
                           formats=dict.fromkeys(names, ".1%"))
        for p_, joint in enumerate(rows[0][2]["names"]):
            per.add(joint, *(j["wrong"][p_] for _, _, j in rows))
        per.add("all joints", *(j["all"] for _, _, j in rows))
        per.add("of them on the twin's position", *(j["swaps"] for _, _, j in rows))
        print("\n" + per.markdown())
    report.write(args.json)


if __name__ == "__main__":
    main()
