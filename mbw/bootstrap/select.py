"""Selection: which candidates enter the labeled set, and which frames to label next.

Pure numpy. Given the previous labeled set and one or more candidate sets (flow tracks,
detector predictions, the previous labels themselves) each scored by an outlier filter,
:func:`select_labels` picks, per (frame, view), the accepted candidate with the lowest score,
then decides per joint (:class:`SelectConfig`: by default a joint is accepted when its residual
under the prior is within the filter's threshold, or corrected when it passes after a left/right
swap was undone (:mod:`mbw.swaps`); a heatmap-peak floor and a likelihood floor are options), else
rejected (kept in ``W`` as the best guess, not trained on). Every joint gets a likelihood
(:mod:`mbw.likelihood`). Accepted joints are denoised (replaced by the prior's reprojection).
Manual labels are always kept, bit for bit, all joints accepted.
"""

from __future__ import annotations

import csv
import io
from dataclasses import dataclass, field

import numpy as np

from mbw.errors import ConfigError
from mbw.filters import sample_scores
from mbw.labels import JointState, LabelSet, Source
from mbw.likelihood import LikelihoodModel


@dataclass
class SelectConfig:
    """How candidates are turned into labels.

    Args:
        revoke: a pseudo-label accepted in an earlier iteration may be rejected by a later prior.
        denoise: replace accepted candidates by their reprojection under the prior.
        min_joint_fraction: a candidate needs at least this fraction of joints present, and an
            accepted sample at least this fraction of its joints accepted.
        joint_factor: a joint is rejected when its residual is above this times the filter's
            threshold (with the default ``max`` score of a sample, an accepted sample's joints all
            pass at 1.0).
        min_peak: a detected joint is rejected when its heatmap peak is below this (0: the
            heatmap is not used).
        min_likelihood: a joint is rejected when its likelihood (:mod:`mbw.likelihood`) is below
            this (0: not used). With ``partial`` this is a per-joint selection: each joint in or
            out on its own evidence, the sample's only through its count of good joints.
        partial: a sample the filter rejects still enters the labeled set with its accepted joints
            when at least ``min_joint_fraction`` of them pass the joint rules.
        likelihood: the per-joint likelihood written with the labels (:mod:`mbw.likelihood`).
        trust_likelihood: the last iteration's labels, the ones users get, trust a joint of an
            accepted sample when its likelihood is at least this, and only then
            (:func:`final_trust`; manual labels always); the iterations before keep the decisions
            above, which the detector trains on (with ``bootstrap.iterations`` 0 the flow
            iteration is the last, and the one detector round trains on its final trust). 0:
            those decisions at the end too. At 0.7 the trusted joints of three human-demo runs
            were 87-92% of the visible ones at precision 0.88-0.92, against 93-98% at 0.86-0.88
            (docs/benchmarks.md, "The final labels' trust flag").
    """

    revoke: bool = True
    denoise: bool = True
    min_joint_fraction: float = 0.5
    joint_factor: float = 1.0
    min_peak: float = 0.0
    min_likelihood: float = 0.0
    partial: bool = False
    likelihood: LikelihoodModel = field(default_factory=LikelihoodModel)
    trust_likelihood: float = 0.7

    def __post_init__(self) -> None:
        if not 0.0 <= self.trust_likelihood <= 1.0:
            raise ConfigError(f"trust_likelihood must be in [0, 1], got {self.trust_likelihood!r}")


@dataclass
class Candidate:
    """One candidate set of 2D keypoints and its scores under the filter."""

    W: np.ndarray  # (N, V, P, 2) raw candidate, pixels
    source: Source | np.ndarray  # one source, or (N, V) per sample
    W_hat: np.ndarray  # (N, V, P, 2) reprojection under the prior
    score: np.ndarray  # (N, V) per-sample score: the filter's reduction of the residuals (lower is better)
    residual: np.ndarray  # (N, V, P) per-joint residual
    accept: np.ndarray  # (N, V) bool
    threshold: float = float("inf")  # the filter's threshold on residuals
    peak: np.ndarray | None = None  # (N, V, P) heatmap peak of a detection in [0, 1]; None: no heatmap
    corrected: np.ndarray | None = None  # (N, V, P) bool the joint was corrected (a left/right swap undone)


def joint_decisions(cand: Candidate, config: SelectConfig, likelihood: np.ndarray | None = None
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Per-joint accept of one candidate set: (N, V, P) bool, and (N, V) bool whether the sample
    has enough accepted joints to enter the labeled set (see :class:`SelectConfig`).
    ``likelihood``: the candidate's :func:`joint_likelihood`, when the caller has it already."""
    present = np.isfinite(cand.W).all(-1)
    ok = present.copy()
    if np.isfinite(cand.threshold):
        with np.errstate(invalid="ignore"):
            ok &= ~(cand.residual > config.joint_factor * cand.threshold)  # a joint with no residual passes
    if cand.peak is not None and config.min_peak > 0:
        with np.errstate(invalid="ignore"):
            ok &= ~(cand.peak < config.min_peak)
    if config.min_likelihood > 0:
        if likelihood is None:
            likelihood = joint_likelihood(cand, config.likelihood)
        ok &= likelihood >= config.min_likelihood
    p = max(1, present.shape[-1])
    enough = ok.sum(-1) >= np.ceil(config.min_joint_fraction * p - 1e-9)
    return ok, enough


def joint_likelihood(cand: Candidate, model: LikelihoodModel) -> np.ndarray:
    """(N, V, P) likelihood of each joint of ``cand`` (NaN where missing); a joint without a
    residual (a filter without one) counts as at the threshold."""
    thr = cand.threshold if np.isfinite(cand.threshold) and cand.threshold > 0 else np.nan
    ratio = np.nan_to_num(np.asarray(cand.residual, np.float64) / thr, nan=1.0)
    lik = model(ratio, cand.peak)
    return np.where(np.isfinite(cand.W).all(-1), lik, np.nan).astype(np.float32)


def select_labels(prev: LabelSet, candidates: list[Candidate], config: SelectConfig) -> LabelSet:
    """Build the next labeled set from scored candidates (see module docstring)."""
    n, v, p, _ = prev.W.shape
    W = np.full((n, v, p, 2), np.nan, np.float32)
    residual = np.full((n, v, p), np.nan, np.float32)
    accepted = np.zeros((n, v), bool)
    source = np.zeros((n, v), np.int8)
    joint_state = np.zeros((n, v, p), np.int8)
    likelihood = np.full((n, v, p), np.nan, np.float32)
    best = np.full((n, v), np.inf)

    for cand in candidates:
        present = np.isfinite(cand.W).all(-1)
        enough = present.mean(-1) >= config.min_joint_fraction
        s = np.where(np.isfinite(cand.score), cand.score, np.inf)
        lik = joint_likelihood(cand, config.likelihood)
        joint_ok, enough_ok = joint_decisions(cand, config, lik)
        ok = (cand.accept | config.partial) & enough & enough_ok
        # an accepted candidate beats any rejected one; among equals the lower score wins
        lower = s < best
        better = (ok & (~accepted | lower)) | (~ok & ~accepted & lower)
        if not better.any():
            continue
        trusted = joint_ok & ok[..., None]
        denoised = np.where(trusted[..., None], cand.W_hat, cand.W) if config.denoise else cand.W
        W[better] = denoised[better]
        residual[better] = cand.residual[better]
        accepted[better] = ok[better]
        good = JointState.ACCEPTED if cand.corrected is None else np.where(
            cand.corrected, JointState.CORRECTED, JointState.ACCEPTED)
        state = np.where(present, np.where(trusted, good, JointState.REJECTED), JointState.NONE)
        joint_state[better] = state[better]
        likelihood[better] = lik[better]
        src = np.broadcast_to(np.asarray(cand.source, np.int8), (n, v))
        source[better] = src[better]
        best[better] = s[better]

    if not config.revoke:
        keep = prev.accepted & ~accepted & ~prev.manual
        W[keep] = prev.W[keep]
        residual[keep] = prev.residual[keep]
        accepted[keep] = True
        source[keep] = prev.source[keep]
        joint_state[keep] = prev.joint_state[keep]
        likelihood[keep] = prev.likelihood[keep]

    man = prev.manual
    W[man] = prev.W[man]
    accepted[man] = True
    source[man] = int(Source.MANUAL)
    present = np.isfinite(prev.W[man]).all(-1)
    joint_state[man] = np.where(present, JointState.ACCEPTED, JointState.NONE)
    likelihood[man] = np.where(present, 1.0, np.nan)
    return LabelSet(W=W, manual=man.copy(), residual=residual, accepted=accepted, source=source,
                    S=prev.S.copy(), box=prev.box.copy(), joint_state=joint_state, likelihood=likelihood,
                    meta=dict(prev.meta))


def final_trust(labels: LabelSet, min_likelihood: float) -> LabelSet:
    """``labels`` with each joint of an accepted, non-manual sample trusted exactly when its
    likelihood is at least ``min_likelihood``: a rejected one becomes accepted (its position
    unchanged), an accepted or corrected one below it rejected (kept in ``W`` as the best guess).
    A joint without a likelihood (NaN) keeps its decision; ``min_likelihood`` 0 changes nothing."""
    out = labels.copy()
    if min_likelihood <= 0:
        return out
    judged = (labels.accepted & ~labels.manual)[..., None] & labels.mask & np.isfinite(labels.likelihood)
    likely = labels.likelihood >= min_likelihood
    state = out.joint_state
    state[judged & likely & (state == JointState.REJECTED)] = JointState.ACCEPTED
    state[judged & ~likely & np.isin(state, (JointState.ACCEPTED, JointState.CORRECTED))] = JointState.REJECTED
    return out


def frames_to_label(labels: LabelSet, max_rows: int | None = None) -> list[dict]:
    """Rank frames to label next: rejected stretches, longest and worst first.

    A stretch is a run of consecutive frames in which at least one view is rejected. Each stretch
    suggests one frame: the one with the most rejected views and the highest residual in it (a
    sample's residual: the largest of its joints').
    """
    rejected = ~labels.accepted  # (N, V)
    s = np.nan_to_num(sample_scores(labels.residual), nan=1.0)
    frame_bad = np.any(rejected, axis=1)  # (N,)
    rows: list[dict] = []
    i, n = 0, len(frame_bad)
    while i < n:
        if not frame_bad[i]:
            i += 1
            continue
        j = i
        while j + 1 < n and frame_bad[j + 1]:
            j += 1
        idx = np.arange(i, j + 1)
        views_bad = rejected[idx].sum(1)
        worst = np.where(rejected[idx], s[idx], -np.inf).max(1)
        k = int(np.lexsort((-worst, -views_bad))[0])
        rows.append({
            "frame": int(idx[k]),
            "stretch_start": int(i),
            "stretch_end": int(j),
            "stretch_length": int(j - i + 1),
            "views_rejected": int(views_bad[k]),
            "views": ";".join(str(int(x)) for x in np.nonzero(rejected[idx[k]])[0]),
            "residual": float(worst[k]) if np.isfinite(worst[k]) else float("nan"),
        })
        i = j + 1
    rows.sort(key=lambda r: (-r["stretch_length"] * r["views_rejected"], -np.nan_to_num(r["residual"])))
    for rank, r in enumerate(rows, 1):
        r["rank"] = rank
    return rows[:max_rows] if max_rows else rows


def frames_to_label_csv(rows: list[dict], view_names: list[str]) -> str:
    """The CSV text of :func:`frames_to_label` rows, with view names."""
    buf = io.StringIO()
    fields = ["rank", "frame", "views", "views_rejected", "residual", "stretch_start", "stretch_end",
              "stretch_length"]
    w = csv.DictWriter(buf, fieldnames=fields)
    w.writeheader()
    for r in rows:
        r = dict(r)
        r["views"] = ";".join(view_names[int(x)] for x in r["views"].split(";") if x != "")
        r["residual"] = f"{r['residual']:.4f}"
        w.writerow({k: r[k] for k in fields})
    return buf.getvalue()
