"""Running a trained detector over a sequence: crops of every (frame, view) sample, batched
prediction on the model's device, keypoints back in full-image pixels with each joint's heatmap peak
(:func:`predict_keypoints`), or several hypotheses per joint: the top-k heatmap peaks of the
crop and of its mirror image, kept apart (:func:`predict_hypotheses`).

Here, above both the model (:mod:`mbw.models.detector`) and the data (:mod:`mbw.datamodules.crops`),
so neither imports the other. Used by the bootstrap loop, ``mbw predict`` and the benchmarks.
"""

from __future__ import annotations

import contextlib
from collections.abc import Generator
from dataclasses import dataclass
from typing import cast

import numpy as np
import torch
from torch import Tensor
from tqdm.auto import tqdm

from mbw.codecs.crops import CropBatch
from mbw.codecs.heatmaps import heatmap_peaks, heatmap_to_crop
from mbw.datamodules.crops import KeypointCropDataset
from mbw.models.detector import KeypointDetector

__all__ = ["Hypotheses", "predict_hypotheses", "predict_keypoints"]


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
    hp = model.hp
    ds = KeypointCropDataset(
        seq,
        samples,
        None,
        box,
        input_size=hp.input_size,
        heatmap_size=hp.heatmap_size,
        sigma=hp.sigma,
        augment=False,
        num_joints=hp.num_joints,
    )
    loader = torch.utils.data.DataLoader(ds, batch_size=batch_size, shuffle=False, num_workers=num_workers)
    was_training = model.training
    model.eval()
    device = model.device
    try:
        for batch in tqdm(loader, desc="detector", disable=not progress, unit="batch"):
            yield cast(CropBatch, {k: (t.to(device) if isinstance(t, Tensor) else t) for k, t in batch.items()})
    finally:
        model.train(was_training)


@dataclass
class Hypotheses:
    """Several candidate positions per joint from one detector, in full-image pixels.

    ``k`` peaks per joint, highest first; NaN positions (value 0) where a heatmap has fewer peaks
    or the sample was not predicted (value NaN there).
    """

    xy: np.ndarray  # (N, V, P, k, 2) the top-k peaks of the crop's heatmaps
    value: np.ndarray  # (N, V, P, k) their fitted peak values in [0, 1]
    #: (N, V, P, k, 2) the top-k peaks of the mirrored crop's heatmaps, mirrored back with the
    #: joints' left/right twins swapped; None when the skeleton has no left/right pairs
    xy_flip: np.ndarray | None
    value_flip: np.ndarray | None  # (N, V, P, k) or None


@torch.inference_mode()
def predict_hypotheses(
    model: KeypointDetector,
    seq,
    samples: np.ndarray,
    box: np.ndarray,
    k: int = 3,
    radius: int = 2,
    batch_size: int = 32,
    num_workers: int = 0,
    progress: bool = True,
) -> Hypotheses:
    """The top-``k`` heatmap peaks of every joint of (frame, view) ``samples``, for the crop and,
    when the model's skeleton has left/right pairs, separately for its mirror image.

    Peaks are non-maximum suppressed within ``radius`` heatmap pixels and sub-pixel decoded
    (:func:`mbw.codecs.heatmaps.heatmap_peaks`). The mirrored pass maps the mirrored crop's
    heatmaps back (flip, then the skeleton's flip permutation), so both passes name the same
    joints; they are not averaged, so a pass that swapped a left/right pair stays visible as
    such. Arguments as :func:`predict_keypoints`.
    """
    hp = model.hp
    P = hp.num_joints
    n, v = seq.num_frames, seq.num_views
    xy = np.full((n, v, P, k, 2), np.nan, np.float32)
    val = np.full((n, v, P, k), np.nan, np.float32)
    pairs = model.skeleton.pairs
    xy_f = xy.copy() if pairs else None
    val_f = val.copy() if pairs else None
    perm = model.skeleton.flip_permutation()
    samples = np.asarray(samples, np.int64).reshape(-1, 2)
    if len(samples) == 0:
        return Hypotheses(xy, val, xy_f, val_f)

    def to_image(hm: Tensor, A: Tensor) -> tuple[np.ndarray, np.ndarray]:
        c, pv = heatmap_peaks(hm.float(), k=k, radius=radius)  # (B, P, k, 2), (B, P, k)
        c = heatmap_to_crop(c, hp.input_size, hp.heatmap_size)
        img = torch.einsum("bpkj,bij->bpki", c, A[:, :, :2]) + A[:, None, None, :, 2]
        return img.cpu().numpy(), pv.cpu().numpy()

    with contextlib.closing(_batches(model, seq, samples, box, batch_size, num_workers, progress)) as batches:
        for batch in batches:
            images, A = batch["image"], batch["affine"].float()  # A: (B, 2, 3) crop -> image
            f, vw = batch["frame"].cpu().numpy(), batch["view"].cpu().numpy()
            with _autocast(model.device):
                hm = model(images)
                hm_f = model(images.flip(-1)).flip(-1)[:, perm] if pairs else None
            xy[f, vw], val[f, vw] = to_image(hm, A)
            if hm_f is not None and xy_f is not None and val_f is not None:
                xy_f[f, vw], val_f[f, vw] = to_image(hm_f, A)
    return Hypotheses(xy, val, xy_f, val_f)
