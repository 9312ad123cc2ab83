"""Lifting multi-view 2D made by any tool to 3D with outlier flags, no calibration and no images
(``mbw lift`` is its command): the input read (MBW-Zoo annotations, or DeepLabCut CSVs with the
trusted frames; with no trusted label, the samples the source tool is sure of), the shape prior
trained and retrained in rounds (:func:`fit_rounds`), and the frame dicts written out
(:func:`lifted_frames`).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mbw.boxes import tight_boxes
from mbw.errors import InputError
from mbw.filters import FilterResult
from mbw.io.zoo import (
    KEY_BBOX,
    KEY_CAMERA_R,
    KEY_CAMERA_S,
    KEY_CAMERA_T,
    KEY_CONFIDENCE,
    KEY_S_PRED,
    KEY_UNCERTAINTY,
    KEY_W_DENOISED,
    KEY_W_GT,
    KEY_W_PRED,
    KEY_W_REPROJ,
    load_zoo,
    stack_likelihood,
)
from mbw.prior import PriorConfig, ShapePriorFilter

#: without manual labels, samples whose every joint is at least this likely are trusted
TRUST_LIKELIHOOD = 0.95

#: ``mbw lift``'s ``training.restart_steps``: its restarts are decided at this step (measured on
#: the lift: the same restart kept, 40% less CPU; docs/benchmarks.md, "restarts decided early")
LIFT_RESTART_STEPS = 200

#: ``mbw lift``'s ``training.max_steps`` (the code's default is 4000): on the person over three
#: seeds the same 3D and outlier AP in a quarter to a third less time (docs/benchmarks.md, "`mbw
#: lift` speed: the allocator, and a shorter schedule")
LIFT_MAX_STEPS = 2500


def lift_prior_config(seed: int = 0) -> PriorConfig:
    """The prior ``mbw lift`` starts from (before ``--prior-set``): the code's network, trained
    for :data:`LIFT_MAX_STEPS` (the candidates' loss annealed over the same share of them,
    15%), its restarts decided at :data:`LIFT_RESTART_STEPS`."""
    cfg = PriorConfig(seed=seed)
    t = cfg.training
    t.anneal_steps = round(t.anneal_steps * LIFT_MAX_STEPS / t.max_steps)
    t.max_steps = LIFT_MAX_STEPS
    t.restart_steps = LIFT_RESTART_STEPS
    return cfg


@dataclass
class LiftInput:
    """The 2D to lift: ``W`` (N, V, P, 2) candidates with the ``trusted`` (N, V) samples' labels,
    each view's frame dicts (copied to the output) and file, the input folder (None for CSVs) and
    the line saying which samples are trusted when they come from likelihoods (else None)."""

    source: Path | None
    names: list[str]
    frames: list[list[dict]]
    W: np.ndarray
    trusted: np.ndarray
    files: list[Path]
    note: str | None


def read_trusted_frames(path: Path, n: int) -> np.ndarray:
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise InputError(path, "file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(path, f"cannot read ({exc})") from None
    try:
        idx = np.array([int(t) for t in text.replace(",", " ").split()], dtype=np.int64)
    except ValueError:
        raise InputError(
            path, "expected integer frame indices separated by spaces, commas or newlines"
        ) from None
    bad = idx[(idx < 0) | (idx >= n)]
    if bad.size:
        raise InputError(path, f"frame index {int(bad[0])} is out of range for {n} frames")
    return np.unique(idx)


def load_input(input: Path | None, dlc: list[Path] | None, trusted_frames: Path | None,
               trust_likelihood: float = TRUST_LIKELIHOOD) -> LiftInput:
    """The 2D to lift: MBW-Zoo annotations ``input`` (``W_GT`` trusted, ``W_Predictions`` the
    candidates), or one DeepLabCut CSV per view (``dlc``) with the ``trusted_frames`` file. Without
    any trusted label, the samples whose every joint is at least ``trust_likelihood`` likely."""
    if dlc:
        from mbw.io.dlc import read_dlc_views

        if input is not None:
            raise InputError(input, "give either --input or --dlc, not both")
        W, lik, _ = read_dlc_views(dlc)
        note = None
        if trusted_frames is None:
            trusted, note = trust_by_likelihood(W, lik, trust_likelihood, dlc[0])
        else:
            idx = read_trusted_frames(trusted_frames, W.shape[0])
            trusted = np.zeros(W.shape[:2], bool)
            trusted[idx] = True
            trusted &= np.isfinite(W).all(-1).any(-1)
        names = [f"CAM_{k + 1}" for k in range(W.shape[1])]
        W_gt = np.where(trusted[:, :, None, None], W, np.nan)
        frames = [
            [
                {KEY_W_GT: W_gt[i, v].astype(np.float64), KEY_W_PRED: W[i, v].astype(np.float64)}
                for i in range(W.shape[0])
            ]
            for v in range(W.shape[1])
        ]
        return LiftInput(None, names, frames, W.astype(np.float32), trusted, list(dlc), note)
    if input is None:
        raise InputError(None, "give --input DIR (MBW-Zoo annotations) or --dlc CSV... --trusted-frames FILE")
    z = load_zoo(input)
    files = [input / f"{n}.pkl" for n in z.view_names]
    if z.W_pred is None:
        raise InputError(input, f"no frame has '{KEY_W_PRED}' (the candidates to lift)")
    trusted = z.manual  # (N, V)
    W = np.where(trusted[:, :, None, None], z.W_gt, z.W_pred).astype(np.float32)
    note = None
    if not trusted.any():  # predictions alone (e.g. a network's output, imported)
        stored = stack_likelihood(z, files)
        lik = np.full(W.shape[:3], np.nan, np.float32) if stored is None else stored
        trusted, note = trust_by_likelihood(W, lik, trust_likelihood, input)
    return LiftInput(input, z.view_names, z.frames, W, trusted, files, note)


def trust_by_likelihood(W: np.ndarray, lik: np.ndarray, threshold: float, where: Path) -> tuple[np.ndarray, str]:
    """(N, V) bool: with no manual label, the samples whose every joint is present with a
    likelihood of at least ``threshold``; and the line that says so."""
    if not 0 < threshold <= 1:
        raise InputError(None, f"--trust-likelihood must be in (0, 1], got {threshold}")
    with np.errstate(invalid="ignore"):
        trusted = np.all(np.isfinite(W).all(-1) & (lik >= threshold), axis=-1)
    return trusted, (f"mbw lift: no manual labels in {os.fspath(where)}: trusting the {int(trusted.sum())} of "
                     f"{int(np.isfinite(W).all(-1).any(-1).sum())} samples whose every joint has likelihood >= "
                     f"{threshold:g} (--trust-likelihood)")


def check_input(inp: LiftInput, cfg: PriorConfig, hint: str = "") -> None:
    """Every view has some 2D, and enough frames are trusted for the prior (InputError naming the
    file otherwise, ``hint`` added)."""
    W, trusted, files, source = inp.W, inp.trusted, inp.files, inp.source
    present = np.isfinite(W).all(-1)  # (N, V, P)
    for v in range(W.shape[1]):
        if not present[:, v].any():
            raise InputError(files[v], "every keypoint of this view is NaN (no usable 2D)")
    n_trusted = int(trusted.any(1).sum())
    if n_trusted < cfg.training.min_trusted_frames:
        where = source if source is not None else files[0]
        raise InputError(
            where,
            f"only {n_trusted} trusted frame(s); the shape prior needs at least "
            f"{cfg.training.min_trusted_frames} frames with trusted 2D labels{hint}",
        )


def fit_rounds(W: np.ndarray, trusted: np.ndarray, cfg: PriorConfig, rounds: int = 1
               ) -> tuple[ShapePriorFilter, FilterResult]:
    """The shape prior trained on the ``trusted`` (N, V) samples of ``W`` (N, V, P, 2) and its
    scores of every sample, the 3D turned upright (+z up, the cameras with it); each further round
    trains again on the trusted and the accepted ones."""
    if rounds < 1:
        raise ValueError(f"rounds must be at least 1, got {rounds}")
    labeled = trusted.copy()
    flt: ShapePriorFilter | None = None
    result = None
    for _ in range(rounds):
        flt = ShapePriorFilter(cfg).fit(W, labeled)
        result = flt.score(W)
        labeled = trusted | result.accept
    assert flt is not None and result is not None
    result.upright()  # S_Pred with +z up, the cameras turned with it
    return flt, result


def lifted_frames(frames: list[list[dict]], result: FilterResult, trusted: np.ndarray) -> list[list[dict]]:
    """Per view, each input frame dict (its keys untouched) with the lift's keys added: ``S_Pred``,
    ``W_Reprojected``, ``W_Denoised``, the camera, ``uncertainty``, ``confidence`` (accepted or
    trusted) and ``BBox`` (the tight box of ``W_Denoised``)."""
    assert result.S is not None  # the shape prior always gives 3D
    confidence = result.accept | trusted
    W_hat = result.W_hat
    assert result.W_reproj is not None and result.cameras is not None
    cams = result.cameras
    box = tight_boxes(W_hat)  # (N, V, 4); NaN for samples with no joint
    out_frames: list[list[dict]] = []
    for v in range(len(frames)):
        view = []
        for i, frame in enumerate(frames[v]):
            d = dict(frame)
            d[KEY_S_PRED] = result.S[i].astype(np.float64)
            d[KEY_W_REPROJ] = result.W_reproj[i, v].astype(np.float64)
            d[KEY_W_DENOISED] = W_hat[i, v].astype(np.float64)
            d[KEY_CAMERA_R] = cams["R"][i, v].astype(np.float64)
            d[KEY_CAMERA_S] = float(cams["s"][i, v])
            d[KEY_CAMERA_T] = cams["t"][i, v].astype(np.float64)
            d[KEY_UNCERTAINTY] = (
                float(result.score[i, v]) if np.isfinite(result.score[i, v]) else float("nan")
            )
            d[KEY_CONFIDENCE] = bool(confidence[i, v])
            d[KEY_BBOX] = box[i, v].astype(np.float64)
            view.append(d)
        out_frames.append(view)
    return out_frames
