"""The correction stage, measured and not in the loop (docs/benchmarks.md, "Can the wrong joints be
corrected?"): per joint and view, one of a few hypotheses, or none. Used by
``python -m benchmarks.error_analysis --hypotheses``; kept here, outside ``mbw/``, so the measurement can be
rerun.

Pure numpy (the shape prior enters only as a ``reproject`` function, (M, V, P, 2) -> (M, V, P, 2)
pixels, e.g. ``lambda W: prior.score(W).W_reproj``). For every (frame, view, joint) the
hypotheses are the candidate itself, the detector's top-k heatmap peaks of the crop and of its
mirror image (:func:`predict_hypotheses`, peaks by :func:`heatmap_peaks`), the flow track where
there is one, the left/right twin's candidate, and the prior's prediction of the joint from the
other views and the rest of the skeleton (:func:`leave_one_out`: the reprojection with that joint of
that view removed). All distances are fractions of the sample's box diagonal.

1. :func:`swap_test`: per limb chain (the left/right pairs joined by bones, e.g. a whole front
   leg), swap the chain's twins in one view and keep the swap when the prior's residual of the
   chain's joints over all views drops clearly.
2. :func:`choose`: the unary cost of a hypothesis is its distance to the prior's leave-one-out
   prediction (truncated), plus a detector term (1 - peak value) and a small cost per kind; a
   Viterbi pass over time per (view, joint) adds a transition cost on the motion between
   consecutive frames. A reject state (a fixed cost, free to enter and leave) wins where no
   hypothesis is consistent.
3. :func:`correct` runs both, with ``rounds`` of recomputing the leave-one-out predictions from
   the corrected joints, and returns the corrected ``W``, a decision per joint
   (:class:`mbw.labels.JointState`: accepted, corrected, rejected) and the chosen hypothesis'
   distance to the prior's prediction (its cost). :func:`correct_candidates` is how the loop would
   call it on a fitted outlier filter.
"""

from __future__ import annotations

import contextlib
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np
import torch
from torch import Tensor

from mbw.boxes import box_diagonal
from mbw.codecs.heatmaps import _EPS, _refine_at  # the decoder's own peak refinement
from mbw.filters import OutlierFilter
from mbw.inference import _autocast, _batches  # the detector's own crops and batches
from mbw.labels import JointState
from mbw.models.detector import KeypointDetector
from mbw.skeleton import Skeleton
from mbw.swaps import limb_chains

Reproject = Callable[[np.ndarray], np.ndarray]


class Kind(IntEnum):
    """Where a hypothesis comes from."""

    CANDIDATE = 0  # the candidate label itself (e.g. the flip-averaged detection; after a chain swap, swapped)
    PEAK = 1  # the crop's highest heatmap peak
    PEAK_LOW = 2  # the crop's 2nd..k-th peaks
    FLIP = 3  # the mirrored crop's highest peak
    FLIP_LOW = 4  # the mirrored crop's 2nd..k-th peaks
    FLOW = 5  # the flow track
    TWIN = 6  # the left/right twin's candidate (a single-joint swap)
    PRIOR = 7  # the prior's prediction from the other views and the rest of the skeleton


@dataclass
class CorrectConfig:
    """Costs of :func:`correct`, all in box-diagonal fractions.

    Attributes:
        cap: distance to the prior's prediction beyond which a hypothesis costs no more.
        detector_weight: weight of ``1 - peak value`` for hypotheses with a value.
        kind_cost: extra cost per :class:`Kind` (by name); missing kinds cost 0.
        motion_weight: weight of the motion between consecutive frames (per frame) in the Viterbi pass.
        motion_cap: motion beyond which a step costs no more.
        reject_cost: unary cost of rejecting a joint.
        prior_fit_weight: the prior's prediction costs ``kind_cost['PRIOR']`` plus this times the
            median distance of the sample's candidates to their predictions (a sample the prior
            does not explain does not get the prior's guesses).
        same: a chosen hypothesis this close to the candidate counts as accepting the candidate.
        swap_ratio: a chain swap is kept when the swapped residual is below this share of the original...
        swap_gain: ...and lower by at least this much.
        rounds: passes of choosing, each with leave-one-out predictions from the last pass's joints.
    """

    cap: float = 0.2
    detector_weight: float = 0.05
    kind_cost: dict[str, float] = field(default_factory=lambda: {
        "CANDIDATE": 0.0, "PEAK": 0.0, "PEAK_LOW": 0.01, "FLIP": 0.0, "FLIP_LOW": 0.01, "FLOW": 0.005,
        "TWIN": 0.02, "PRIOR": 0.04,
    })
    motion_weight: float = 0.5
    motion_cap: float = 0.3
    reject_cost: float = 0.15
    prior_fit_weight: float = 1.0
    same: float = 0.01
    swap_ratio: float = 0.6
    swap_gain: float = 0.01
    rounds: int = 2


@dataclass
class HypothesisSet:
    """H hypotheses per (frame, view, joint); hypothesis 0 is the candidate."""

    xy: np.ndarray  # (N, V, P, H, 2) pixels, NaN where absent
    value: np.ndarray  # (N, V, P, H) detector peak value in [0, 1], NaN where the kind has none
    kind: np.ndarray  # (H,) int, :class:`Kind`


@dataclass
class CorrectionResult:
    """What :func:`correct` returns."""

    #: (N, V, P, 2) corrected joints; a rejected joint keeps its candidate (the best guess, not to
    #: be trusted), a joint without any hypothesis is NaN
    W: np.ndarray
    #: (N, V, P) int8 :class:`mbw.labels.JointState`: ACCEPTED (the chosen hypothesis is within
    #: ``same`` of the candidate), CORRECTED (another hypothesis replaces it or fills a missing
    #: joint), REJECTED (no hypothesis is consistent), NONE (no hypothesis at all)
    decision: np.ndarray
    cost: np.ndarray  # (N, V, P) float32 distance of the final joint to the prior's prediction (NaN: none)
    choice: np.ndarray  # (N, V, P) int16 index of the chosen hypothesis, -1 where rejected
    kind: np.ndarray  # (N, V, P) int8 :class:`Kind` of the chosen hypothesis, -1 where rejected
    swapped: np.ndarray  # (N, V, C) bool: the chain's twins were swapped in that view
    chains: list[list[tuple[int, int]]]


def hypothesis_set(candidate: np.ndarray, peaks: np.ndarray | None = None, peak_value: np.ndarray | None = None,
                   peaks_flip: np.ndarray | None = None, peak_value_flip: np.ndarray | None = None,
                   flow: np.ndarray | None = None, prior: np.ndarray | None = None,
                   flip_permutation: list[int] | None = None) -> HypothesisSet:
    """Stack the hypotheses of every joint.

    Args:
        candidate: (N, V, P, 2) the candidate labels.
        peaks, peak_value: (N, V, P, k, 2), (N, V, P, k) the crop's top-k peaks and values.
        peaks_flip, peak_value_flip: the same for the mirrored crop.
        flow: (N, V, P, 2) the flow tracks (NaN where none).
        prior: (N, V, P, 2) the prior's leave-one-out predictions (:func:`leave_one_out`).
        flip_permutation: the skeleton's; adds the twin's candidate as a hypothesis.
    """
    N, V, P, _ = candidate.shape
    xs: list[np.ndarray] = [candidate[..., None, :]]
    vals: list[np.ndarray] = [np.full((N, V, P, 1), np.nan, np.float32)]
    kinds: list[int] = [Kind.CANDIDATE]
    for xy, val, top, low in ((peaks, peak_value, Kind.PEAK, Kind.PEAK_LOW),
                              (peaks_flip, peak_value_flip, Kind.FLIP, Kind.FLIP_LOW)):
        if xy is None:
            continue
        xs.append(xy)
        vals.append(np.full(xy.shape[:-1], np.nan, np.float32) if val is None else val)
        kinds += [top] + [low] * (xy.shape[-2] - 1)
    for xy, kind in ((flow, Kind.FLOW), (None if flip_permutation is None else candidate[:, :, flip_permutation],
                                          Kind.TWIN), (prior, Kind.PRIOR)):
        if xy is not None:
            xs.append(xy[..., None, :])
            vals.append(np.full((N, V, P, 1), np.nan, np.float32))
            kinds.append(kind)
    return HypothesisSet(xy=np.concatenate(xs, -2).astype(np.float32), value=np.concatenate(vals, -1),
                         kind=np.asarray(kinds, np.int8))


def leave_one_out(reproject: Reproject, W: np.ndarray) -> np.ndarray:
    """(N, V, P, 2) the prior's prediction of each joint of each view from everything else: the
    reprojection of ``W`` with only that joint of that view removed (one call per (view, joint))."""
    N, V, P, _ = W.shape
    out = np.full(W.shape, np.nan, np.float32)
    for v in range(V):
        for p in range(P):
            Wm = W.copy()
            Wm[:, v, p] = np.nan
            out[:, v, p] = reproject(Wm)[:, v, p]
    return out


def _diag(W: np.ndarray, ref: np.ndarray | None) -> np.ndarray:
    """(N, V) box diagonal of ``ref`` (the prior's reprojection: a wrong joint does not inflate it),
    else of ``W``; NaN where neither has joints."""
    d = box_diagonal(W) if ref is None else box_diagonal(ref)
    if ref is not None:
        d = np.where(np.isfinite(d) & (d > 0), d, box_diagonal(W))
    return np.where(np.isfinite(d) & (d > 0), d, np.nan)


def _chain_residual(W: np.ndarray, R: np.ndarray, diag: np.ndarray, joints: list[int]) -> np.ndarray:
    """(N,) mean over views and ``joints`` of ``|W - R|`` / box diagonal."""
    e = np.linalg.norm(W[:, :, joints] - R[:, :, joints], axis=-1) / diag[..., None]
    with np.errstate(invalid="ignore"):
        return np.nanmean(e.reshape(len(W), -1), -1) if np.isfinite(e).any() else np.full(len(W), np.nan)


def swap_test(W: np.ndarray, chains: list[list[tuple[int, int]]], reproject: Reproject,
              config: CorrectConfig | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Swap the twins of a limb chain in one view where that lowers the prior's residual clearly.

    For each chain and view (greedily, chains in order, one view at a time), the chain's pairs are
    swapped in that view and the swap kept for the frames where the mean residual of the chain's
    joints over all views falls below ``swap_ratio`` times, and by ``swap_gain`` under, the
    residual before. Returns the swapped ``W`` (N, V, P, 2) and ``swapped`` (N, V, C) bool.
    """
    cfg = config or CorrectConfig()
    W = np.array(W, np.float32, copy=True)
    N, V = W.shape[:2]
    swapped = np.zeros((N, V, len(chains)), bool)
    R = reproject(W)
    diag = _diag(W, R)
    for c, chain in enumerate(chains):
        joints = sorted({j for pr in chain for j in pr})
        perm = np.arange(W.shape[2])
        for a, b in chain:
            perm[a], perm[b] = b, a
        for v in range(V):
            before = _chain_residual(W, R, diag, joints)
            Ws = W.copy()
            Ws[:, v] = W[:, v][:, perm]
            Rs = reproject(Ws)
            after = _chain_residual(Ws, Rs, diag, joints)
            keep = np.isfinite(before) & np.isfinite(after) & (after < cfg.swap_ratio * before) & (
                after < before - cfg.swap_gain)
            if keep.any():
                W[keep] = Ws[keep]
                R[keep] = Rs[keep]
                swapped[keep, v, c] = True
    return W, swapped


def viterbi(unary: np.ndarray, pairwise: Callable[[int], np.ndarray]) -> np.ndarray:
    """Minimum-cost path through time for S independent chains.

    Args:
        unary: (T, S, K) cost of each state (inf: impossible).
        pairwise: ``pairwise(t)`` (S, K, K) cost of going from state i at t to state j at t+1.

    Returns:
        (T, S) int the chosen state per step.
    """
    T, S, K = unary.shape
    acc = unary[0].copy()
    back = np.zeros((T, S, K), np.int64)
    for t in range(1, T):
        tot = acc[:, :, None] + pairwise(t - 1)  # (S, K_from, K_to)
        back[t] = tot.argmin(1)
        acc = np.take_along_axis(tot, back[t][:, None, :], 1)[:, 0] + unary[t]
    path = np.zeros((T, S), np.int64)
    path[-1] = acc.argmin(-1)
    for t in range(T - 1, 0, -1):
        path[t - 1] = np.take_along_axis(back[t], path[t][:, None], 1)[:, 0]
    return path


def choose(hyp: HypothesisSet, W_prior: np.ndarray, diag: np.ndarray,
           config: CorrectConfig | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Per (view, joint), a Viterbi pass over time through the hypotheses and a reject state.

    Args:
        hyp: the hypotheses (hypothesis 0 the candidate).
        W_prior: (N, V, P, 2) the prior's leave-one-out predictions.
        diag: (N, V) box diagonals (pixels).

    Returns:
        choice: (N, V, P) int, the hypothesis index, -1 where rejected.
        distance: (N, V, P, H) each hypothesis' distance to the prior's prediction.
    """
    cfg = config or CorrectConfig()
    xy = hyp.xy.astype(np.float64)
    N, V, P, H, _ = xy.shape
    d = np.linalg.norm(xy - W_prior[..., None, :], axis=-1) / diag[..., None, None]  # (N, V, P, H)
    kind_cost = np.array([cfg.kind_cost.get(Kind(k).name, 0.0) for k in hyp.kind])
    det = cfg.detector_weight * (1.0 - np.nan_to_num(hyp.value, nan=1.0))
    unary = np.minimum(np.nan_to_num(d, nan=cfg.cap), cfg.cap) + det + kind_cost
    # the prior's own prediction is as good as the prior explains the rest of the sample
    with np.errstate(invalid="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        fit = np.nanmedian(d[..., 0], -1)  # (N, V) the candidates' typical distance
    unary = np.where(hyp.kind == Kind.PRIOR, unary + cfg.prior_fit_weight * np.nan_to_num(fit, nan=cfg.cap)[
        ..., None, None], unary)
    unary = np.where(np.isfinite(xy).all(-1), unary, np.inf)
    # with no prior prediction (a view without any other joint) the candidate stands or falls alone
    no_prior = ~np.isfinite(W_prior).all(-1)
    unary = np.where(no_prior[..., None], np.where(np.arange(H) == 0, 0.0, np.inf), unary)
    unary = np.concatenate([unary, np.full((N, V, P, 1), cfg.reject_cost)], -1)  # (N, V, P, H+1)
    S = V * P
    flat = xy.reshape(N, S, H, 2)
    scale = np.repeat(diag, P, axis=1)  # (N, S)

    def pairwise(t: int) -> np.ndarray:  # (S, H+1, H+1): motion from frame t to t+1, reject free
        step = np.linalg.norm(flat[t + 1, :, None, :] - flat[t, :, :, None], axis=-1) / scale[t + 1, :, None, None]
        cost = cfg.motion_weight * np.minimum(np.nan_to_num(step, nan=cfg.motion_cap), cfg.motion_cap)
        return np.pad(cost, [(0, 0), (0, 1), (0, 1)])

    path = viterbi(unary.reshape(N, S, H + 1), pairwise).reshape(N, V, P)
    choice = np.where(path == H, -1, path)
    return choice, d


def correct(hyp: HypothesisSet, reproject: Reproject, chains: list[list[tuple[int, int]]] | None = None,
            config: CorrectConfig | None = None, prior_kind: bool = False) -> CorrectionResult:
    """Swap test, then ``rounds`` of choosing per joint (see the module docstring).

    Args:
        hyp: hypotheses from :func:`hypothesis_set` (without the PRIOR kind: it is added here from
            :func:`leave_one_out` each round when ``prior_kind``; off by default, since on the demo
            the prior's predictions are too imprecise to place a joint: docs/benchmarks.md).
        reproject: the prior, (M, V, P, 2) -> (M, V, P, 2) reprojection.
        chains: from :func:`limb_chains`; None or empty: no swap test.
    """
    cfg = config or CorrectConfig()
    cand = hyp.xy[..., 0, :]
    N, V, P, _ = cand.shape
    chains = chains or []
    W, swapped = swap_test(cand, chains, reproject, cfg) if chains else (cand.copy(), np.zeros((N, V, 0), bool))
    if chains:  # the swapped candidate is hypothesis 0; the original stays one of the others (kind TWIN)
        perm_joint = np.broadcast_to(np.arange(P), (N, V, P)).copy()
        for c, chain in enumerate(chains):
            for a, b in chain:
                s = swapped[:, :, c]
                perm_joint[s, a], perm_joint[s, b] = b, a
        xy0 = np.take_along_axis(cand, perm_joint[..., None], 2)
        hyp = HypothesisSet(xy=np.concatenate([xy0[..., None, :], hyp.xy], -2),
                            value=np.concatenate([np.full((N, V, P, 1), np.nan, np.float32), hyp.value], -1),
                            kind=np.concatenate([[Kind.CANDIDATE], np.where(hyp.kind == Kind.CANDIDATE, Kind.TWIN,
                                                                            hyp.kind)]).astype(np.int8))
    base = hyp
    current = W
    for _ in range(max(1, cfg.rounds)):
        # the last round's choices; a rejected joint keeps its candidate here, so that removing it
        # does not leave its other views without a prediction
        W_prior = leave_one_out(reproject, current)
        diag = _diag(current, reproject(current))
        h = base
        if prior_kind:
            h = HypothesisSet(xy=np.concatenate([base.xy, W_prior[..., None, :]], -2),
                              value=np.concatenate([base.value, np.full((N, V, P, 1), np.nan, np.float32)], -1),
                              kind=np.concatenate([base.kind, [Kind.PRIOR]]).astype(np.int8))
        choice, dist = choose(h, W_prior, diag, cfg)
        picked = np.take_along_axis(h.xy, np.maximum(choice, 0)[..., None, None], 3)[..., 0, :]
        current = np.where((choice >= 0)[..., None], picked, W).astype(np.float32)
        kinds = np.where(choice >= 0, h.kind[np.maximum(choice, 0)], -1)
    none = ~np.isfinite(base.xy).all(-1).any(-1)  # (N, V, P) not a single hypothesis
    cost = np.take_along_axis(dist, np.maximum(choice, 0)[..., None], 3)[..., 0]
    cost = np.where(choice >= 0, cost, np.take_along_axis(dist, np.zeros_like(choice)[..., None], 3)[..., 0])
    same = np.linalg.norm(current - cand, axis=-1) <= cfg.same * diag[..., None]
    decision = np.where(none, JointState.NONE, np.where(choice < 0, JointState.REJECTED,
                                                        np.where(same, JointState.ACCEPTED, JointState.CORRECTED)))
    return CorrectionResult(W=current, decision=decision.astype(np.int8), cost=cost.astype(np.float32),
                            choice=choice.astype(np.int16), kind=kinds.astype(np.int8), swapped=swapped,
                            chains=chains)


def heatmap_peaks(heatmaps: Tensor, k: int = 3, radius: int = 2) -> tuple[Tensor, Tensor]:
    """The ``k`` highest local maxima of each map, non-maximum suppressed, sub-pixel decoded.

    A pixel is a peak when it is the maximum of the ``(2 radius + 1)``-square window around it
    (ties on a plateau keep one pixel), so two peaks are more than ``radius`` pixels apart on
    some axis. Each peak is refined as :func:`decode_heatmaps` refines the global maximum, so
    the first peak is :func:`decode_heatmaps`' answer.

    Args:
        heatmaps: (..., P, h, w).
        k: peaks per map.
        radius: suppression radius in heatmap pixels (0: every pixel is a peak).

    Returns:
        coords: (..., P, k, 2) x, y in heatmap pixels, NaN where a map has fewer than ``k``
            positive peaks; highest first.
        values: (..., P, k) the fitted peak values in [0, 1], 0 where there is no peak.
    """
    hm = heatmaps.float()
    lead, (h, w) = hm.shape[:-2], hm.shape[-2:]
    flat = hm.flatten(-2)  # (..., P, h*w)
    if radius > 0:
        pooled = torch.nn.functional.max_pool2d(
            hm.reshape(-1, 1, h, w), 2 * radius + 1, stride=1, padding=radius
        ).reshape(hm.shape)
        is_peak = hm >= pooled
        # on a plateau keep the first pixel (row-major) of each window's equal maxima
        idx = torch.arange(h * w, device=hm.device, dtype=torch.float32).reshape(1, 1, h, w)
        first = -torch.nn.functional.max_pool2d(
            torch.where(is_peak.reshape(-1, 1, h, w), -idx, -float(h * w)), 2 * radius + 1, stride=1,
            padding=radius,
        ).reshape(hm.shape)
        is_peak = is_peak & (idx.reshape(h, w) <= first)
        masked = torch.where(is_peak, hm, torch.full_like(hm, -float("inf"))).flatten(-2)
    else:
        masked = flat
    kk = min(k, h * w)
    top, pos = masked.topk(kk, dim=-1)  # (..., P, kk)
    y = torch.div(pos, w, rounding_mode="floor")
    coords, values = _refine_at(flat, y, pos - y * w, h, w)
    found = torch.isfinite(top) & (top > _EPS)
    coords = torch.where(found[..., None], coords, torch.full_like(coords, float("nan")))
    values = torch.where(found, values, torch.zeros_like(values))
    if kk < k:  # maps smaller than k pixels
        coords = torch.cat([coords, coords.new_full((*lead, k - kk, 2), float("nan"))], -2)
        values = torch.cat([values, values.new_zeros((*lead, k - kk))], -1)
    return coords, values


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
    (:func:`heatmap_peaks`). The mirrored pass maps the mirrored crop's
    heatmaps back (flip, then the skeleton's flip permutation), so both passes name the same
    joints; they are not averaged, so a pass that swapped a left/right pair stays visible as
    such. Arguments as :func:`mbw.inference.predict_keypoints`.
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
        c = model.codec.to_crop(c)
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


def correct_candidates(prior: OutlierFilter, W: np.ndarray, manual: np.ndarray, skeleton: Skeleton,
                       hypotheses: Hypotheses | None = None, W_flow: np.ndarray | None = None,
                       config: CorrectConfig | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Correct single joints of candidates ``W`` (N, V, P, 2) (:func:`correct`).

    Hypotheses per joint: the candidate, ``hypotheses``' peaks (a :class:`Hypotheses`
    of the same samples, or None), the flow track ``W_flow`` where finite, the left/right twin's
    candidate; the multi-view consistency is under the fitted ``prior`` (its full reprojection
    ``W_reproj`` where it has one, else ``W_hat``). Limb chains come from ``skeleton``'s pairs and
    bones. ``manual`` (N, V) samples are returned bit for bit, every joint ACCEPTED.

    Returns:
        W: (N, V, P, 2) float32 corrected candidates (a rejected joint keeps its candidate).
        joint: (N, V, P) int8 :class:`mbw.labels.JointState` per joint.
        cost: (N, V, P) float32 the joint's distance to the prior's prediction, box diagonals.
    """
    def reproject(X: np.ndarray) -> np.ndarray:
        res = prior.score(X)
        return res.W_reproj if res.W_reproj is not None else res.W_hat

    W = np.asarray(W, np.float32)
    h = hypotheses
    hyp = hypothesis_set(W, None if h is None else h.xy, None if h is None else h.value,
                         None if h is None else h.xy_flip, None if h is None else h.value_flip, W_flow, None,
                         skeleton.flip_permutation() if skeleton.pairs else None)
    res = correct(hyp, reproject, limb_chains(skeleton.pairs, skeleton.bones), config)
    man = np.asarray(manual, bool)
    out = np.where(man[..., None, None], W, res.W).astype(np.float32)
    present = np.isfinite(W).all(-1)
    joint = np.where(man[..., None], np.where(present, JointState.ACCEPTED, JointState.NONE), res.decision)
    cost = np.where(man[..., None], 0.0, res.cost).astype(np.float32)
    return out, joint.astype(np.int8), cost
