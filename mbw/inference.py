"""Running a trained detector over a sequence: crops of every (frame, view) sample, batched
prediction on the model's device, keypoints back in full-image pixels with each joint's heatmap peak
(:func:`predict_keypoints`).

Here, above both the model (:mod:`mbw.models.detector`) and the data (:mod:`mbw.datamodules.crops`),
so neither imports the other. Used by the bootstrap loop, ``mbw predict`` and the benchmarks.
"""

from __future__ import annotations

import contextlib
from collections.abc import Generator
from typing import cast

import numpy as np
import torch
from torch import Tensor
from tqdm.auto import tqdm

from mbw.codecs.crops import CropBatch
from mbw.datamodules.crops import KeypointCropDataset
from mbw.models.detector import KeypointDetector

__all__ = ["predict_keypoints"]


@torch.inference_mode()
def predict_keypoints(
    model: KeypointDetector,
    seq,
    samples: np.ndarray,
    box: np.ndarray,
    batch_size: int = 32,
    num_workers: int = 0,
    progress: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """Run the detector on (frame, view) samples of ``seq``.

    Args:
        model: a trained detector (its device is used).
        seq: a MultiViewSequence (or anything with ``num_frames``, ``num_views``, ``frame``,
            ``image_size``).
        samples: (M, 2) int (frame, view).
        box: (N, V, 4) boxes; a NaN box means the whole image.

    Returns:
        W: (N, V, P, 2) float32 full-image pixels, NaN where not predicted.
        peak: (N, V, P) float32 heatmap peak in [0, 1], NaN where not predicted.
    """
    P = model.hp.num_joints
    n, v = seq.num_frames, seq.num_views
    W = np.full((n, v, P, 2), np.nan, np.float32)
    peak = np.full((n, v, P), np.nan, np.float32)
    samples = np.asarray(samples, np.int64).reshape(-1, 2)
    if len(samples) == 0:
        return W, peak
    with contextlib.closing(_batches(model, seq, samples, box, batch_size, num_workers, progress)) as batches:
        for batch in batches:
            with _autocast(model.device):
                out = model.predict_step(batch, 0)
            f, vw = out["frame"].cpu().numpy(), out["view"].cpu().numpy()
            W[f, vw] = out["keypoints"].float().cpu().numpy()
            peak[f, vw] = out["peak"].float().cpu().numpy()
    return W, peak


def _autocast(device: torch.device) -> contextlib.AbstractContextManager:
    return torch.autocast("cuda", dtype=torch.bfloat16) if device.type == "cuda" else contextlib.nullcontext()


def _batches(model: KeypointDetector, seq, samples: np.ndarray, box: np.ndarray, batch_size: int, num_workers: int,
             progress: bool) -> Generator[CropBatch, None, None]:
    """Crops of ``samples`` on the model's device, batched, with the model in eval mode (its mode is
    restored after the last batch, or when the generator is closed)."""
    ds = KeypointCropDataset(seq, samples, None, box, codec=model.codec, augment=False, num_joints=model.hp.num_joints)
    loader = torch.utils.data.DataLoader(ds, batch_size=batch_size, shuffle=False, num_workers=num_workers)
    was_training = model.training
    model.eval()
    device = model.device
    try:
        for batch in tqdm(loader, desc="detector", disable=not progress, unit="batch"):
            yield cast(CropBatch, {k: (t.to(device) if isinstance(t, Tensor) else t) for k, t in batch.items()})
    finally:
        model.train(was_training)
