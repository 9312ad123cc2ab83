"""Detector benchmark: accuracy vs. labeled fraction, training time, CPU inference throughput.

Trains the CPU-preset detector (Lightning, the same path ``mbw fit`` uses: augmentation,
held-out validation split, best ``val/pck`` checkpoint) on synthetic scene A (seed 0) with 2%,
10% and 100% of its frames labeled (all views of a labeled frame; ground-truth keypoints inside
the image as labels, ground-truth boxes), then reports PCK@0.1 and PCK AUC (thresholds 0..0.2,
box-diagonal normalised) on A's unlabeled frames, PCK@0.1 on scene B (seed 1, a different
animation, texture and camera rig) for the 100% model, training time per epoch, and
inference throughput in crops/s (frame decode + crop + network + decode, batch 32) at the demo
size and at 256x256. Prints markdown tables (``--json PATH``: their rows).

    python -m benchmarks.detector --threads 1 --skip-w32   # about 13 minutes on a busy 2-core CPU
    python -m benchmarks.detector --steps 200      # shorter training (lower accuracy)
"""

from __future__ import annotations

import argparse
import logging
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from benchmarks.detector_training import CPU_PRESET, GPU_PRESET, detector_trainer
from benchmarks.table import Report, add_json_argument
from mbw.boxes import box_diagonal
from mbw.codecs.heatmaps import HeatmapCodec
from mbw.datamodules.crops import KeypointCropDataset
from mbw.inference import predict_keypoints
from mbw.io.ground_truth import load_ground_truth
from mbw.metrics import pck, pck_auc
from mbw.models.detector import KeypointDetector, load_detector
from mbw.sequence import MultiViewSequence, all_samples
from mbw.skeleton import Skeleton
from mbw.synth import ensure_scene


def load_scene(seed: int, views: int, frames: int, size: tuple[int, int], cache: str | None):
    root = ensure_scene(cache, views=views, frames=frames, size=size, seed=seed, progress=False)
    gt = load_ground_truth(root).arrays
    seq = MultiViewSequence.from_folder(root / "images")
    W = gt["W"].astype(np.float32).copy()
    w, h = (int(x) for x in gt["size"])
    inside = ((W >= 0) & (W <= np.array([w - 1, h - 1]))).all(-1)
    W[~inside] = np.nan  # labels exist only for joints inside the image (occluded ones included)
    return seq, W, gt["box"].astype(np.float32), Skeleton.load(root / "skeleton.json")


def evaluate(W_pred: np.ndarray, W_gt: np.ndarray, samples: np.ndarray) -> tuple[float, float]:
    p, g = W_pred[samples[:, 0], samples[:, 1]], W_gt[samples[:, 0], samples[:, 1]]
    d = box_diagonal(g)
    return pck(p, g, d, 0.1), pck_auc(p, g, d)


class _Loaders:
    """A minimal datamodule: train/val crop loaders and the skeleton (filled into the detector)."""

    def __init__(self, seq, W, box, skeleton, train, val, cfg, batch_size):
        self.skeleton = skeleton
        self.train = KeypointCropDataset(seq, train, W, box, codec=cfg["codec"], augment=True, skeleton=skeleton)
        self.val = KeypointCropDataset(seq, val, W, box, codec=cfg["codec"], augment=False)
        self.batch_size = batch_size

    def loaders(self):
        bs = min(self.batch_size, len(self.train))
        tr = torch.utils.data.DataLoader(self.train, batch_size=bs, shuffle=True, drop_last=True)
        va = torch.utils.data.DataLoader(self.val, batch_size=32)
        return tr, va


def train_fraction(fraction, seqA, WA, boxA, skeleton, cfg, steps, batch_size, seed, out_dir):
    n, v = WA.shape[:2]
    rng = np.random.default_rng(seed)
    k = max(2, round(fraction * n))
    frames = np.sort(rng.choice(n, size=k, replace=False))
    n_val = max(1, round(0.15 * k))
    val_frames = rng.choice(frames, size=n_val, replace=False)
    train_frames = np.setdiff1d(frames, val_frames)
    train = all_samples(n, v)[np.isin(all_samples(n, v)[:, 0], train_frames)]
    val = all_samples(n, v)[np.isin(all_samples(n, v)[:, 0], val_frames)]
    data = _Loaders(seqA, WA, boxA, skeleton, train, val, cfg, batch_size)
    tr, va = data.loaders()
    per_epoch = len(tr)
    epochs = max(1, int(np.ceil(steps / per_epoch)))
    every = max(1, int(round(max(1, steps // 12) / per_epoch)))
    torch.manual_seed(seed)
    model = KeypointDetector.from_skeleton(skeleton, **cfg)
    trainer = detector_trainer(
        max_epochs=epochs, max_steps=steps, out_dir=out_dir, progress=False, check_val_every_n_epoch=every
    )
    t = time.perf_counter()
    trainer.fit(model, tr, va)
    train_s = time.perf_counter() - t
    best = load_detector(trainer.checkpoint_callback.best_model_path or trainer.checkpoint_callback.last_model_path)
    unlabeled = all_samples(n, v)[~np.isin(all_samples(n, v)[:, 0], frames)]
    return dict(
        model=best,
        frames=k,
        train_samples=len(train),
        steps=int(trainer.global_step),
        train_s=train_s,
        s_per_epoch=train_s / max(1, trainer.current_epoch) if per_epoch else np.nan,
        crops_per_s=trainer.global_step * tr.batch_size / train_s,
        unlabeled=unlabeled,
    )


def throughput(seq, box, cfg, skeleton, samples, repeats=1) -> tuple[float, float]:
    """(end-to-end crops/s via predict_keypoints, network-only crops/s) with batch 32."""
    model = KeypointDetector.from_skeleton(skeleton, **cfg).eval()
    predict_keypoints(model, seq, samples[:32], box, progress=False)  # warm-up
    t = time.perf_counter()
    for _ in range(repeats):
        predict_keypoints(model, seq, samples, box, progress=False)
    e2e = repeats * len(samples) / (time.perf_counter() - t)
    x = torch.rand(32, 3, cfg["codec"].input_size, cfg["codec"].input_size)
    with torch.inference_mode():
        model(x)
        t = time.perf_counter()
        for _ in range(3):
            model.predict_crops(x)
        net = 3 * 32 / (time.perf_counter() - t)
    return e2e, net


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=600, help="optimizer steps per training run")
    ap.add_argument("--batch-size", type=int, default=16)
    ap.add_argument("--lr", type=float, default=CPU_PRESET["lr"], help="peak learning rate (AdamW, warm-up + cosine)")
    ap.add_argument("--fractions", type=float, nargs="+", default=[0.02, 0.1, 1.0])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--cache", default=None, help="scene cache folder (default: mbw's)")
    ap.add_argument("--skip-w32", action="store_true", help="skip the HRNet-W32 256x256 throughput row")
    add_json_argument(ap)
    args = ap.parse_args()
    report = Report("detector", args)
    torch.set_num_threads(args.threads)
    logging.getLogger("lightning.pytorch").setLevel(logging.WARNING)
    size = (320, 240)
    seqA, WA, boxA, skeleton = load_scene(0, 2, 300, size, args.cache)
    seqB, WB, boxB, _ = load_scene(1, 2, 300, size, args.cache)
    cfg = dict(CPU_PRESET)
    train_cfg = dict(cfg, lr=args.lr)
    report.note(f"detector: {train_cfg}; {args.steps} steps of batch {args.batch_size}; torch threads {args.threads}\n")

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for i, frac in enumerate(args.fractions):
            r = train_fraction(
                frac,
                seqA,
                WA,
                boxA,
                skeleton,
                cfg,
                args.steps,
                args.batch_size,
                seed=i,
                out_dir=Path(tmp) / f"f{i}",
            )
            pckA = aucA = float("nan")  # 100% labeled leaves no unlabeled frame in A
            if len(r["unlabeled"]):
                WpA, _ = predict_keypoints(r["model"], seqA, r["unlabeled"], boxA, progress=False)
                pckA, aucA = evaluate(WpA, WA, r["unlabeled"])
            pckB = aucB = float("nan")
            if frac >= 1.0 or i == len(args.fractions) - 1:
                sB = all_samples(300, 2)
                WpB, _ = predict_keypoints(r["model"], seqB, sB, boxB, progress=False)
                pckB, aucB = evaluate(WpB, WB, sB)
            rows.append((frac, r, pckA, aucA, pckB, aucB))
            print(
                f"  {frac:.0%}: {r['frames']} frames, {r['steps']} steps in {r['train_s']:.0f}s, "
                f"A PCK@0.1 {pckA:.3f} AUC {aucA:.3f}, B PCK@0.1 {pckB:.3f}",
                flush=True,
            )

    accuracy = report.table(
        ["labeled frames", "train samples", "steps", "train time", "s / epoch", "train crops/s",
         "unlabeled A: PCK@0.1", "unlabeled A: PCK AUC", "scene B: PCK@0.1", "scene B: PCK AUC"],
        formats={"train time": lambda v: f"{v:.0f} s", "s / epoch": ".1f", "train crops/s": ".0f"}, empty="-")
    for frac, r, *scores in rows:
        accuracy.add(f"{frac:.0%} ({r['frames']})", r["train_samples"], r["steps"], r["train_s"], r["s_per_epoch"],
                     r["crops_per_s"], *(None if np.isnan(x) else x for x in scores))
    print("\n" + accuracy.markdown())

    samples = all_samples(300, 2)[:256]
    configs = [
        ("demo (CPU preset)", cfg),
        ("256x256, hrnet_tiny_w16", dict(cfg, codec=HeatmapCodec(256, 64, cfg["codec"].sigma))),
    ]
    if not args.skip_w32:
        configs.append(("256x256, hrnet_w32 (GPU preset)", GPU_PRESET))
    print()
    speed = report.table(["inference config", "end-to-end crops/s", "network-only crops/s"], digits=0, stream=True)
    for name, c in configs:
        e2e, net = throughput(seqA, boxA, c, skeleton, samples if "w32" not in name else samples[:64])
        codec = c["codec"]
        speed.add(f"{name}: {c['backbone']} {codec.input_size}px -> {codec.heatmap_size}px", e2e, net)
    report.write(args.json)


if __name__ == "__main__":
    main()
