"""The shape prior's training data: which trusted frames train and which are held out
(:func:`split_frames`), and the batches of trusted samples and candidates (:func:`training_loaders`).

Training data (settings in :class:`~mbw.prior.config.PriorTrainingConfig`): the trusted samples
of the training frames, plus, when ``candidate_weight > 0``, every candidate sample of the frames
that are not held out, weighted by ``candidate_weight``; ``trusted_share`` of each batch comes from
the trusted frames. The held-out trusted frames are one validation batch.
"""

from __future__ import annotations

import numpy as np
import torch
from torch.utils.data import BatchSampler, DataLoader, Dataset, WeightedRandomSampler

from mbw.errors import InputError
from mbw.prior.config import PriorTrainingConfig

__all__ = ["FrameSet", "split_frames", "training_loaders"]


class FrameSet(Dataset):
    """Frames of 2D candidates with a per-sample loss weight and trusted flag; indexed by a
    list of frame indices it returns a whole batch (no per-item collation)."""

    def __init__(self, W: np.ndarray, weight: np.ndarray, trusted: np.ndarray) -> None:
        self.W = torch.as_tensor(W, dtype=torch.float32)  # (M, V, P, 2)
        self.weight = torch.as_tensor(weight, dtype=torch.float32)  # (M, V)
        self.trusted = torch.as_tensor(trusted, dtype=torch.bool)  # (M, V)

    def __len__(self) -> int:
        return self.W.shape[0]

    def __getitem__(self, idx: list[int]) -> dict[str, torch.Tensor]:
        i = torch.as_tensor(idx, dtype=torch.long)
        return {"W": self.W[i], "weight": self.weight[i], "trusted": self.trusted[i]}


def split_frames(trusted: np.ndarray, cfg: PriorTrainingConfig, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """(training frames, held-out frames) of the frames with a trusted sample in ``trusted`` (N, V):
    ``val_fraction`` of them (at least one each) held out at random. Fewer than
    ``min_trusted_frames`` is an :class:`~mbw.errors.InputError`."""
    frames = np.flatnonzero(trusted.any(1))
    if frames.size < cfg.min_trusted_frames:
        raise InputError(
            None,
            f"the shape prior needs at least {cfg.min_trusted_frames} trusted frames, got {frames.size}",
        )
    rng = np.random.default_rng(seed)
    frames = rng.permutation(frames)
    n_val = int(np.clip(round(cfg.val_fraction * frames.size), 1, frames.size - 1))
    return np.sort(frames[n_val:]), np.sort(frames[:n_val])


def training_loaders(W: np.ndarray, trusted: np.ndarray, train_f: np.ndarray, val_f: np.ndarray,
                     cfg: PriorTrainingConfig, seed: int) -> tuple[DataLoader, DataLoader]:
    """The training and validation batches for candidates ``W`` (N, V, P, 2) whose ``trusted``
    (N, V) samples are labels, with the frames of :func:`split_frames`. An epoch of the training
    loader is ``steps_per_epoch`` batches of ``batch_size`` frames, drawn with replacement (seeded
    by ``seed``); the validation loader is the held-out trusted samples, one batch."""
    N, V = W.shape[:2]
    Wt = np.where(trusted[:, :, None, None], W, np.nan)
    sets_W = [Wt[train_f]]
    sets_w = [np.ones((train_f.size, V), np.float32)]
    probs = [np.full(train_f.size, 1.0 / train_f.size)]
    if cfg.candidate_weight > 0:
        cand = np.setdiff1d(np.arange(N), val_f)
        cand = cand[np.isfinite(W[cand]).all(-1).any((1, 2))]
        if cand.size:
            sets_W.append(W[cand])
            sets_w.append(np.full((cand.size, V), cfg.candidate_weight, np.float32))
            probs = [
                probs[0] * cfg.trusted_share,
                np.full(cand.size, (1 - cfg.trusted_share) / cand.size),
            ]
    flags = [np.ones((train_f.size, V), bool)] + [np.zeros_like(x, bool) for x in sets_w[1:]]
    train_set = FrameSet(np.concatenate(sets_W), np.concatenate(sets_w), np.concatenate(flags))
    val_set = FrameSet(Wt[val_f], np.ones((val_f.size, V), np.float32), np.ones((val_f.size, V), bool))
    gen = torch.Generator().manual_seed(seed)
    sampler = WeightedRandomSampler(
        np.concatenate(probs).tolist(),
        num_samples=cfg.steps_per_epoch * cfg.batch_size,
        replacement=True,
        generator=gen,
    )
    train_dl = DataLoader(
        train_set, batch_size=None, sampler=BatchSampler(sampler, cfg.batch_size, drop_last=False)
    )
    val_dl = DataLoader(
        val_set, batch_size=None, sampler=BatchSampler(range(len(val_set)), max(1, len(val_set)), False)
    )
    return train_dl, val_dl
