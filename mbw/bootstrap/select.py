"""Selection: which candidates enter the labeled set, and which frames to label next.

Pure numpy. Given the previous labeled set and one or more candidate sets (flow tracks,
detector predictions, the previous labels themselves) each scored by an outlier filter,
:func:`select_labels` picks, per (frame, view), the accepted candidate with the lowest score,
denoises it (replaces it by the prior's reprojection) and builds the next :class:`LabelSet`.
Manual labels are always kept, bit for bit.
"""

from __future__ import annotations

import csv
import io
from dataclasses import dataclass

import numpy as np

from mbw.filters import sample_scores
from mbw.labels import LabelSet, Source


@dataclass
class SelectConfig:
    """How candidates are turned into labels.

    Args:
        revoke: a pseudo-label accepted in an earlier iteration may be rejected by a later prior.
        denoise: replace accepted candidates by their reprojection under the prior.
        min_joint_fraction: a candidate needs at least this fraction of joints present.
    """

    revoke: bool = True
    denoise: bool = True
    min_joint_fraction: float = 0.5


@dataclass
class Candidate:
    """One candidate set of 2D keypoints and its scores under the filter."""

    W: np.ndarray  # (N, V, P, 2) raw candidate, pixels
    source: Source | np.ndarray  # one source, or (N, V) per sample
    W_hat: np.ndarray  # (N, V, P, 2) reprojection under the prior
    score: np.ndarray  # (N, V) per-sample uncertainty (lower is better)
    residual: np.ndarray  # (N, V, P) per-joint residual
    accept: np.ndarray  # (N, V) bool


def select_labels(prev: LabelSet, candidates: list[Candidate], config: SelectConfig) -> LabelSet:
    """Build the next labeled set from scored candidates (see module docstring)."""
    n, v, p, _ = prev.W.shape
    W = np.full((n, v, p, 2), np.nan, np.float32)
    score = np.full((n, v, p), np.nan, np.float32)
    accepted = np.zeros((n, v), bool)
    source = np.zeros((n, v), np.int8)
    best = np.full((n, v), np.inf)

    for cand in candidates:
        present = np.isfinite(cand.W).all(-1)
        enough = present.mean(-1) >= config.min_joint_fraction
        s = np.where(np.isfinite(cand.score), cand.score, np.inf)
        ok = cand.accept & enough
        # an accepted candidate beats any rejected one; among equals the lower score wins
        lower = s < best
        better = (ok & (~accepted | lower)) | (~ok & ~accepted & lower)
        if not better.any():
            continue
        denoised = np.where(present[..., None], cand.W_hat, np.nan) if config.denoise else cand.W
        W[better] = np.where(ok[better][:, None, None], denoised[better], cand.W[better])
        score[better] = cand.residual[better]
        accepted[better] = ok[better]
        src = np.broadcast_to(np.asarray(cand.source, np.int8), (n, v))
        source[better] = src[better]
        best[better] = s[better]

    if not config.revoke:
        keep = prev.accepted & ~accepted & ~prev.manual
        W[keep] = prev.W[keep]
        score[keep] = prev.score[keep]
        accepted[keep] = True
        source[keep] = prev.source[keep]

    man = prev.manual
    W[man] = prev.W[man]
    accepted[man] = True
    source[man] = int(Source.MANUAL)
    return LabelSet(W=W, manual=man.copy(), score=score, accepted=accepted, source=source,
                    S=prev.S.copy(), box=prev.box.copy(), meta=dict(prev.meta))


def frames_to_label(labels: LabelSet, max_rows: int | None = None) -> list[dict]:
    """Rank frames to label next: rejected stretches, longest and worst first.

    A stretch is a run of consecutive frames in which at least one view is rejected. Each stretch
    suggests one frame: the one with the most rejected views and the highest score in it.
    """
    rejected = ~labels.accepted  # (N, V)
    s = np.nan_to_num(sample_scores(labels.score), nan=1.0)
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
            "score": float(worst[k]) if np.isfinite(worst[k]) else float("nan"),
        })
        i = j + 1
    rows.sort(key=lambda r: (-r["stretch_length"] * r["views_rejected"], -np.nan_to_num(r["score"])))
    for rank, r in enumerate(rows, 1):
        r["rank"] = rank
    return rows[:max_rows] if max_rows else rows


def frames_to_label_csv(rows: list[dict], view_names: list[str]) -> str:
    """The CSV text of :func:`frames_to_label` rows, with view names."""
    buf = io.StringIO()
    fields = ["rank", "frame", "views", "views_rejected", "score", "stretch_start", "stretch_end",
              "stretch_length"]
    w = csv.DictWriter(buf, fieldnames=fields)
    w.writeheader()
    for r in rows:
        r = dict(r)
        r["views"] = ";".join(view_names[int(x)] for x in r["views"].split(";") if x != "")
        r["score"] = f"{r['score']:.4f}"
        w.writerow({k: r[k] for k in fields})
    return buf.getvalue()
