"""Accuracy of a labeled set against ground truth (synthetic scenes, benchmarks, ``mbw evaluate``).

All 2D errors are normalised by the ground-truth box diagonal of each sample; 3D errors are
Procrustes-aligned per frame, with one mirror choice for the whole sequence.
"""

from __future__ import annotations

import zipfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from mbw.boxes import box_diagonal
from mbw.errors import InputError
from mbw.filters import sample_scores
from mbw.labels import LabelSet
from mbw.likelihood import LikelihoodModel, calibration, fit_likelihood, fitted_parts
from mbw.metrics import average_precision, bone_length, pa_mpjpe, pck, pck_auc
from mbw.nanstats import nanmedian
from mbw.skeleton import Skeleton


def reference_bone(skeleton: Skeleton) -> tuple[int, int] | None:
    """The bone PCK is also normalised by, as the paper's head bone: a bone between a joint
    named ``head`` and one named ``neck``/``nose``, else between ``nose`` and ``neck``, else
    between a ``head``/``nose`` joint and any neighbour; None when the skeleton has no such bone."""
    names = [n.lower() for n in skeleton.names]

    def find(a: tuple[str, ...], b: tuple[str, ...]) -> tuple[int, int] | None:
        for i, j in skeleton.bones:
            for x, y in ((i, j), (j, i)):
                if any(t in names[x] for t in a) and (not b or any(t in names[y] for t in b)):
                    return x, y
        return None

    return find(("head",), ("neck", "nose")) or find(("nose",), ("neck",)) or find(("head", "nose"), ())


def sample_errors(W: np.ndarray, W_gt: np.ndarray) -> np.ndarray:
    """(N, V) worst joint error of each sample over its present joints, in box diagonals."""
    diag = box_diagonal(W_gt)  # (N, V)
    err = np.sqrt(((W - W_gt) ** 2).sum(-1)) / diag[..., None]  # (N, V, P)
    with np.errstate(all="ignore"):
        worst = np.nanmax(np.where(np.isfinite(err), err, -np.inf), -1)
    return np.where(np.isfinite(worst), worst, np.nan)


def evaluate_labels(labels: LabelSet, gt, tolerance: float = 0.05, bone: tuple[int, int] | None = None
                    ) -> dict[str, Any]:
    """Scalars for ``labels`` against ``gt`` (with ``W`` (N,V,P,2), optional ``S`` (N,P,3) and
    ``visible`` (N,V,P)).

    * ``pck_auc``: PCK AUC over thresholds 0-0.2 of the box diagonal, all samples (a missing
      or rejected prediction still counts: every sample has an output);
    * ``pck@0.05``, ``pck@0.1``;
    * ``accepted_precision``: fraction of accepted samples whose every present joint is within
      ``tolerance`` of the box diagonal; ``accepted_precision_pseudo``: the same, manual labels left
      out; ``accepted_pck_auc``;
    * per joint, what a user relies on: ``joint_precision``, the share of trusted joints (accepted
      or corrected, :attr:`LabelSet.trusted`) within ``tolerance``, and ``joint_coverage``, the
      share of all joints that are trusted, also ``/visible`` and ``/occluded`` separately (with
      ``gt.visible``) and ``joint_precision_pseudo`` without the manual labels;
    * ``flag_precision``: of the samples flagged as confident (every joint trusted: the MBW-Zoo
      ``confidence``), the share whose every joint is within ``tolerance``; ``flag_coverage``: the
      share of samples flagged;
    * ``outlier_ap``: average precision of the per-sample score (worst residual) at ranking the
      pseudo-label samples that have a joint off by more than ``tolerance`` first (the paper's
      outlier measure, on iteration 0's flow candidates);
    * ``pck_auc_bone``: PCK AUC normalised by the true 2D length of ``bone`` (the median over the
      sequence per view: a bone seen end-on is short), when a bone is given;
    * ``pa_mpjpe``: PA-MPJPE of ``labels.S`` in the ground truth's units (when ``gt.S`` is known).
    """
    W_gt = np.asarray(gt.W, np.float64)[: labels.num_frames]
    W = labels.W.astype(np.float64)
    diag = box_diagonal(W_gt)
    out: dict[str, Any] = {
        "pck_auc": pck_auc(W, W_gt, diag),
        "pck@0.05": pck(W, W_gt, diag, 0.05),
        "pck@0.1": pck(W, W_gt, diag, 0.1),
    }
    acc = labels.accepted
    if acc.any():
        worst = sample_errors(W, W_gt)
        ok = np.nan_to_num(worst, nan=np.inf) <= tolerance
        out["accepted_precision"] = float(ok[acc].mean())
        pseudo = acc & ~labels.manual
        if pseudo.any():
            out["accepted_precision_pseudo"] = float(ok[pseudo].mean())
        out["accepted_pck_auc"] = pck_auc(W[acc], W_gt[acc], diag[acc])
    out.update(joint_metrics(labels, W_gt, diag, getattr(gt, "visible", None), tolerance))
    if bone is not None:
        length = bone_length(W_gt, bone)  # (N, V)
        with np.errstate(all="ignore"):
            ref = nanmedian(np.where(length > 0, length, np.nan), 0)  # (V,), NaN: a view without the bone
        out["pck_auc_bone"] = pck_auc(W, W_gt, np.broadcast_to(ref, diag.shape))
    S_gt = getattr(gt, "S", None)
    if S_gt is not None and np.isfinite(labels.S).any():
        S_gt = np.asarray(S_gt, np.float64)[: labels.num_frames]
        frames = np.isfinite(labels.S).all((-1, -2))
        out["pa_mpjpe"] = pa_mpjpe(labels.S[frames].astype(np.float64), S_gt[frames])
    return out


def joint_metrics(labels: LabelSet, W_gt: np.ndarray, diag: np.ndarray, visible: np.ndarray | None,
                  tolerance: float = 0.05) -> dict[str, float]:
    """The per-joint and per-flag measures of :func:`evaluate_labels`."""
    err = np.sqrt(((labels.W.astype(np.float64) - W_gt) ** 2).sum(-1)) / diag[..., None]  # (N, V, P)
    right = np.nan_to_num(err, nan=np.inf) <= tolerance
    trusted = labels.trusted
    present_gt = np.isfinite(W_gt).all(-1)
    out: dict[str, float] = {}

    def share(num: np.ndarray, den: np.ndarray) -> float:
        return float(num.sum() / den.sum()) if den.sum() else float("nan")

    out["joint_precision"] = share(trusted & right, trusted)
    pseudo_joint = trusted & ~labels.manual[..., None]
    out["joint_precision_pseudo"] = share(pseudo_joint & right, pseudo_joint)
    out["joint_coverage"] = share(trusted & present_gt, present_gt)
    if visible is not None:
        vis = np.asarray(visible, bool)[: labels.num_frames] & present_gt
        for name, m in (("visible", vis), ("occluded", present_gt & ~vis)):
            out[f"joint_precision/{name}"] = share(trusted & right & m, trusted & m)
            out[f"joint_coverage/{name}"] = share(trusted & m, m)
    flag = labels.complete
    every = (right | ~labels.mask).all(-1) & labels.mask.any(-1)
    out["flag_precision"] = share(flag & every, flag)
    out["flag_coverage"] = float(flag.mean())
    score = sample_scores(labels.residual)
    pseudo = ~labels.manual & np.isfinite(score)
    if pseudo.any():
        out["outlier_ap"] = average_precision(score[pseudo], ~every[pseudo])
    return out


def pseudo_label_joints(labels: LabelSet, W_gt: np.ndarray) -> np.ndarray:
    """(N, V, P) bool: the joints of ``labels`` that are present, not manual and have a finite
    truth in ``W_gt`` (the joints :func:`likelihood_evidence` returns, in that order)."""
    W_gt = np.asarray(W_gt)[: labels.num_frames]
    return labels.mask & ~labels.manual[..., None] & np.isfinite(W_gt).all(-1)


def likelihood_evidence(labels: LabelSet, W_gt: np.ndarray, peak: np.ndarray | None = None,
                        tolerance: float = 0.05) -> dict[str, np.ndarray]:
    """The pseudo-label joints of ``labels`` (present, not manual), flat: ``ratio`` (residual over
    the iteration's threshold, ``labels.meta["threshold"]``), ``peak`` (the heatmap peak of a
    detection, from ``peak`` (N, V, P), the iteration's ``candidates.npz``; NaN for the other
    joints), ``right`` (within ``tolerance`` of the true box diagonal) and the run's own
    ``likelihood``: what :func:`mbw.likelihood.fit_likelihood` and :func:`mbw.likelihood.calibration`
    take."""
    from mbw.labels import Source

    W_gt = np.asarray(W_gt, np.float64)[: labels.num_frames]
    err = np.sqrt(((labels.W.astype(np.float64) - W_gt) ** 2).sum(-1)) / box_diagonal(W_gt)[..., None]
    right = np.nan_to_num(err, nan=np.inf) <= tolerance
    threshold = float(labels.meta.get("threshold", np.nan))
    with np.errstate(invalid="ignore", divide="ignore"):
        ratio = labels.residual.astype(np.float64) / threshold
    detected = (labels.source == Source.DETECTOR)[..., None]
    peaks = np.full(labels.residual.shape, np.nan)
    if peak is not None:
        peaks = np.where(detected, np.asarray(peak, np.float64), np.nan)
    keep = pseudo_label_joints(labels, W_gt)
    return {"ratio": ratio[keep], "peak": peaks[keep], "right": right[keep],
            "likelihood": labels.likelihood.astype(np.float64)[keep]}


def iteration_labels(run) -> Iterator[tuple[int, Path, LabelSet]]:
    """Each completed iteration of ``run`` (a :class:`~mbw.run_dir.RunDir`): its number, the path
    of its labels and the labels; InputError when it has none."""
    done = run.completed_iterations()
    if not done:
        raise InputError(run.root, "no iterations found (expected RUN/iterations/iter_XX/labels.npz)")
    for k in done:
        p = run.iteration_labels(k)
        yield k, p, LabelSet.load(p)


def evaluate_run(run, gt, tolerance: float = 0.05, bone: tuple[int, int] | None = None) -> list[dict]:
    """One dict of metrics per completed iteration of ``run`` (a :class:`~mbw.run_dir.RunDir`):
    :func:`evaluate_labels`, the labeled fraction, PCK@0.1 per joint and, where the labels have a
    likelihood, its calibration on the pseudo-label joints (``likelihood_ece``, the expected
    calibration error, and ``likelihood_reliability``: mean likelihood, share right and joints per
    tenth of the likelihood; :func:`mbw.likelihood.calibration`)."""
    rows = []
    for k, p, labels in iteration_labels(run):
        if labels.W.shape[1:] != gt.W.shape[1:] or len(gt.W) < labels.num_frames:
            raise InputError(p, f"labels {labels.W.shape} do not match the ground truth {gt.W.shape}")
        m = evaluate_labels(labels, gt, tolerance, bone)
        W_gt = gt.W[: labels.num_frames]
        per_joint = np.asarray(pck(labels.W, W_gt, box_diagonal(W_gt), 0.1, per_joint=True))  # (P,)
        row = {"iteration": k, "labeled_fraction": float(labels.accepted.mean()), **m,
               "pck@0.1_per_joint": [float(x) for x in per_joint]}
        ev = likelihood_evidence(labels, W_gt, tolerance=tolerance)
        if np.isfinite(ev["likelihood"]).any():
            ece, table = calibration(ev["likelihood"], ev["right"])
            row["likelihood_ece"] = ece
            row["likelihood_reliability"] = [[None if not np.isfinite(x) else float(x) for x in r[:2]] + [int(r[2])]
                                             for r in table]
        rows.append(row)
    return rows


def run_likelihood_evidence(run, gt, tolerance: float = 0.05) -> dict[str, np.ndarray]:
    """:func:`likelihood_evidence` of every completed iteration of ``run``, joined (the heatmap
    peaks from each iteration's ``candidates.npz``, where there is one)."""
    parts = []
    for k, _, labels in iteration_labels(run):
        peak = None
        cand = run.iteration_candidates(k)
        if cand.is_file():
            try:
                with np.load(cand, allow_pickle=False) as c:
                    peak = c["peak"] if "peak" in c.files else None
            except (OSError, ValueError, zipfile.BadZipFile) as exc:
                raise InputError(cand, f"not a readable .npz ({exc})") from None
            if peak is not None and peak.shape != labels.residual.shape:
                raise InputError(cand, f"peak {peak.shape} does not match the labels {labels.residual.shape}")
        parts.append(likelihood_evidence(labels, gt.W, peak, tolerance))
    return {key: np.concatenate([d[key] for d in parts]) if parts else np.zeros(0) for key in
            ("ratio", "peak", "right", "likelihood")}


def fit_run_likelihood(run, gt, tolerance: float = 0.05) -> tuple[LikelihoodModel, dict[str, Any]]:
    """The likelihood model (:func:`mbw.likelihood.fit_likelihood`) refitted on the pseudo-label
    joints of every iteration of ``run`` against ``gt``, and what it was fitted on: ``joints``,
    ``parts`` (``detection`` and/or ``flow``: a part without enough joints keeps the defaults) and
    the expected calibration error of the run's own likelihood and of the refitted one on these
    joints (``ece_run``, ``ece_fitted``: in sample). InputError when neither part can be fitted."""
    ev = run_likelihood_evidence(run, gt, tolerance)
    det, flow = fitted_parts(ev["ratio"], ev["peak"], ev["right"])
    if not (det or flow):
        raise InputError(run.root, "too few pseudo-label joints with a residual to fit the likelihood (at least "
                         "10 detections or 10 flow joints, some right and some wrong against the ground truth)")
    model = fit_likelihood(ev["ratio"], ev["peak"], ev["right"])
    ok = np.isfinite(ev["ratio"])
    fitted = model(ev["ratio"][ok], ev["peak"][ok])
    have = np.isfinite(ev["likelihood"][ok])
    info = {"joints": int(ok.sum()), "parts": [n for n, f in (("detection", det), ("flow", flow)) if f],
            "ece_run": calibration(ev["likelihood"][ok], ev["right"][ok])[0] if have.any() else float("nan"),
            "ece_fitted": calibration(fitted, ev["right"][ok])[0]}
    return model, info


def likelihood_config(model: LikelihoodModel, comment: str) -> str:
    """A config part holding ``model`` as ``bootstrap.select.likelihood``, to give ``mbw fit``
    after the run's config (``--config RUN.yaml --config THIS.yaml``), with ``comment`` on top."""
    import dataclasses

    import yaml

    body = yaml.safe_dump({"bootstrap": {"select": {"likelihood": {k: round(float(v), 4) for k, v in
                                                                   dataclasses.asdict(model).items()}}}},
                          sort_keys=False)
    return "".join(f"# {line}\n" for line in comment.splitlines()) + body


def evaluate_run_3d(run, S_gt: np.ndarray) -> list[dict]:
    """Per completed iteration of ``run``: the labeled fraction and the PA-MPJPE of its 3D against
    3D ground truth ``S_gt`` (N, P, 3) (frames where either has no 3D are left out)."""
    rows = []
    for k, p, labels in iteration_labels(run):
        if S_gt.shape[1] != labels.num_joints or len(S_gt) < labels.num_frames:
            raise InputError(p, f"labels of {labels.num_frames} frames x {labels.num_joints} joints do not match "
                             f"the 3D ground truth {S_gt.shape}")
        S = labels.S.astype(np.float64)
        gt = np.asarray(S_gt, np.float64)[: labels.num_frames]
        frames = np.isfinite(S).all((-1, -2)) & np.isfinite(gt).all(-1).any(-1)
        row: dict[str, Any] = {"iteration": k, "labeled_fraction": float(labels.accepted.mean()),
                               "frames_3d": int(frames.sum())}
        if frames.any():
            row["pa_mpjpe"] = pa_mpjpe(S[frames], gt[frames])
        rows.append(row)
    return rows
