"""What the loop writes into its run directory (:class:`mbw.run_dir.RunDir`, the layout's owner):
per-iteration results, final labels, checkpoint, report and monitoring.

* :func:`save_iteration`: ``iter_XX/labels.npz`` (+ .json), ``metrics.json``, ``candidates.npz``;
* :func:`write_final`: ``labels/CAM_<k>.pkl`` (MBW-Zoo: W_GT unchanged, W_Predictions, S_Pred,
  BBox, confidence, per-joint confidence and likelihood, uncertainty), ``labels/CAM_<k>.csv``
  (the same 2D in DeepLabCut's CSV format), ``labels/skeleton.json``, ``labels/sources.json``
  and ``frames_to_label.csv``;
* :func:`save_checkpoint` (``detector.ckpt``), :func:`write_report` (``report/``).

Every file is written atomically.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, cast

import numpy as np
from tqdm import tqdm

from mbw.bootstrap.select import frames_to_label, frames_to_label_csv
from mbw.evaluation import evaluate_labels
from mbw.filters import OutlierFilter, sample_scores
from mbw.io.atomic import atomic_path, write_text_atomic
from mbw.io.zoo import (
    KEY_BBOX,
    KEY_CONFIDENCE,
    KEY_JOINT_TRUSTED,
    KEY_LIKELIHOOD,
    KEY_S_PRED,
    KEY_UNCERTAINTY,
    KEY_W_GT,
    KEY_W_PRED,
    save_zoo,
)
from mbw.labels import LabelSet
from mbw.nanstats import nanmax
from mbw.run_dir import RunDir, Sources


def iteration_metrics(labels: LabelSet, ground_truth, prior: OutlierFilter,
                      bone: tuple[int, int] | None = None) -> dict[str, Any]:
    """Scalars describing one iteration's labeled set (and its accuracy, with ground truth; PCK
    also normalised by ``bone``)."""
    m: dict[str, Any] = {}
    frac = labels.labeled_fraction()
    m["labeled_fraction"] = float(labels.accepted.mean())
    for v, f in enumerate(frac):
        m[f"labeled_fraction/view{v}"] = float(f)
    s = sample_scores(labels.residual)
    finite = s[np.isfinite(s)]
    for q in (50, 90, 99):
        m[f"residual/q{q}"] = float(np.percentile(finite, q)) if finite.size else float("nan")
    m["threshold"] = float(prior.threshold)
    history = prior.history
    if history:  # the prior's training curve: report its last entry
        for key, val in history[-1].items():
            if key not in ("epoch", "step") and isinstance(val, int | float):
                m[f"prior/{key}"] = float(val)
        m["prior/steps"] = float(history[-1].get("step", len(history)))
    for key, val in prior.fit_summary.items():
        m[f"prior/{key}"] = float(val)
    if ground_truth is not None:
        m.update(evaluate_labels(labels, ground_truth, bone=bone))
    return m


def save_iteration(run: RunDir, k: int, labels: LabelSet, metrics: dict[str, Any],
                   candidates: dict[str, np.ndarray] | None = None) -> Path:
    """``iter_XX/labels.npz`` and ``metrics.json``; with ``candidates`` also ``candidates.npz``:
    what the iteration chose from (the detections, their heatmap peak and residual), for
    analysis (``benchmarks/likelihood.py``, ``benchmarks/error_analysis.py``)."""
    d = run.iteration(k)
    d.mkdir(parents=True, exist_ok=True)
    labels.save(run.iteration_labels(k))
    if candidates:
        with atomic_path(run.iteration_candidates(k)) as tmp, open(tmp, "wb") as f:
            np.savez_compressed(f, **cast(dict[str, Any], candidates))
    write_text_atomic(run.iteration_metrics(k), json.dumps(metrics, indent=1, default=float) + "\n")
    return d


#: the end-of-run table: metric key -> (column a user can read without the docs, format)
SUMMARY_COLUMNS: dict[str, tuple[str, str]] = {
    "iteration": ("iteration", "{:.0f}"),
    "labeled_fraction": ("labeled samples", "{:.1%}"),
    "pck_auc": ("PCK AUC (0-20% of box diag.)", "{:.3f}"),
    "pck@0.05": ("joints within 5% of box diag.", "{:.1%}"),
    "accepted_precision": ("accepted samples with every joint within 5%", "{:.1%}"),
    "joint_coverage": ("joints trusted", "{:.1%}"),
    "joint_precision": ("trusted joints within 5%", "{:.1%}"),
    "swaps/corrected_joints": ("joints corrected (left/right swap undone)", "{:.0f}"),
    "pa_mpjpe": ("3D error after alignment (PA-MPJPE, GT units)", "{:.4f}"),
    "time/flow": ("flow (s)", "{:.0f}"),
    "time/detector_train": ("detector training (s)", "{:.0f}"),
    "time/detector_predict": ("detector predictions (s)", "{:.0f}"),
    "time/prior": ("prior (s)", "{:.0f}"),
    "time/iteration": ("loop stages (s)", "{:.0f}"),
}


def summary_line(k: int, metrics: dict[str, Any]) -> str:
    parts = [f"mbw: iteration {k}: labeled {100 * metrics['labeled_fraction']:.1f}%"]
    if "pck_auc" in metrics:
        parts.append(f"PCK AUC {metrics['pck_auc']:.3f}")
    if "accepted_precision" in metrics:
        parts.append(f"{100 * metrics['accepted_precision']:.1f}% of accepted samples have every joint within 5%")
    if "pa_mpjpe" in metrics:
        parts.append(f"PA-MPJPE {metrics['pa_mpjpe']:.4f}")
    if "time/iteration" in metrics:
        parts.append(f"{metrics['time/iteration']:.0f} s")
    return ", ".join(parts)


def summary_table(history: list[dict[str, Any]]) -> str:
    """The per-iteration table printed at the end of ``mbw fit`` (ground-truth columns only when
    the data has ground truth; 5% and 20% are fractions of each sample's box diagonal)."""
    cols = [(key, *SUMMARY_COLUMNS[key]) for key in SUMMARY_COLUMNS if any(key in h for h in history)]
    lines = ["| " + " | ".join(name for _, name, _ in cols) + " |", "|" + "---|" * len(cols)]
    for h in history:
        lines.append("| " + " | ".join(f.format(h[key]) if key in h else "" for key, _, f in cols) + " |")
    return "mbw summary:\n" + "\n".join(lines)


def _final_frames(dm, labels: LabelSet) -> list[list[dict]]:
    """One list of frame dicts per view: the input's keys untouched, the results added."""
    zoo = getattr(dm, "zoo", None)
    n, v = labels.num_frames, labels.num_views
    s = sample_scores(labels.residual)
    complete, trusted, lik = labels.complete, labels.trusted, final_likelihood(labels)
    views = []
    for k in range(v):
        frames = []
        for i in range(n):
            base = dict(zoo.frames[k][i]) if zoo is not None and i < len(zoo.frames[k]) else {
                KEY_W_GT: dm.W_manual[i, k].astype(np.float64)}
            base[KEY_W_PRED] = labels.W[i, k].astype(np.float64)
            base[KEY_S_PRED] = labels.S[i].astype(np.float64)
            base[KEY_BBOX] = labels.box[i, k].astype(np.float64)
            base[KEY_CONFIDENCE] = bool(complete[i, k])  # per sample: every joint trusted (MBW-Zoo)
            base[KEY_JOINT_TRUSTED] = trusted[i, k].copy()
            base[KEY_LIKELIHOOD] = lik[i, k].astype(np.float64)
            base[KEY_UNCERTAINTY] = float(s[i, k])
            frames.append(base)
        views.append(frames)
    return views


def final_likelihood(labels: LabelSet) -> np.ndarray:
    """(N, V, P) the likelihood written with the final labels: the label set's per-joint one, 1 for
    manual labels, NaN where the joint is missing."""
    lik = np.where(labels.manual[..., None], 1.0, labels.likelihood)
    return np.where(labels.mask, lik, np.nan).astype(np.float32)


def write_final(run: RunDir, dm, labels: LabelSet) -> None:
    """Final labels (MBW-Zoo pkl and DeepLabCut CSV per view) and the frames to label next."""
    from mbw.io.dlc import write_dlc_csv

    out = run.labels
    names = list(dm.sequence.view_names)
    save_zoo(out, names, _final_frames(dm, labels))
    dm.skeleton.save(run.skeleton)  # for ``mbw export``
    seq = dm.sequence
    sources = Sources(videos={nm: str(Path(src.path).resolve()) for nm, src in zip(names, seq.sources, strict=True)
                              if not str(src.path).startswith("<")},
                      offsets=dict(zip(names, (int(o) for o in seq.offsets), strict=True)))
    imported = Path(getattr(dm, "root", None) or "/nonexistent") / "views.json"  # written by ``mbw import``
    if imported.is_file():
        try:
            sources.names = {str(k): str(v) for k, v in json.loads(imported.read_text())["views"].items()}
        except (OSError, ValueError, KeyError, TypeError, AttributeError):
            pass  # only cosmetic: exports then use the CAM_<k> names
    run.write_sources(sources)
    lik = final_likelihood(labels)
    for k, name in enumerate(names):
        # DeepLabCut's likelihood column: each joint's likelihood (mbw.likelihood; 1 for manual labels)
        write_dlc_csv(out / f"{name}.csv", labels.W[:, k], lik[:, k], list(dm.skeleton.names))
    rows = frames_to_label(labels)
    write_text_atomic(run.frames_to_label, frames_to_label_csv(rows, names))


def save_checkpoint(trainer, path: Path) -> None:
    """``trainer.save_checkpoint`` to a temporary name, then rename. Call it on every rank: it is
    a collective under DDP (only rank 0 writes, the others join its barrier)."""
    if not trainer.is_global_zero:
        trainer.save_checkpoint(str(path))
        return
    with atomic_path(path) as tmp:
        trainer.save_checkpoint(str(tmp))


def _plot_history(history: list[dict]):
    """Labeled fraction and (with ground truth) accuracy per iteration."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    fig = Figure(figsize=(5, 3.2), dpi=100)
    ax = fig.add_subplot(1, 1, 1)
    it = [h["iteration"] for h in history]
    for key in ("labeled_fraction", "pck_auc", "accepted_precision"):
        if all(key in h for h in history):
            ax.plot(it, [h[key] for h in history], marker="o", label=key)
    ax.set_xlabel("iteration")
    ax.set_ylim(0, 1.02)
    ax.set_xticks(it)
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    return fig


def write_report(run: RunDir, dm, labels: LabelSet, history: list[dict], video_frames: int) -> None:
    """PNG plots and a short labeled video per view under ``RUN/report``."""
    from mbw import viz

    rep = run.report
    rep.mkdir(parents=True, exist_ok=True)
    s = sample_scores(labels.residual)
    names = list(dm.sequence.view_names)
    thr = labels.meta.get("threshold")
    viz.save_figure(viz.plot_residual_histograms(s, thr, names), rep / "residual_histograms.png")
    finite = np.isfinite(labels.S).all((-1, -2))
    if finite.any():
        i = int(np.nonzero(finite)[0][len(np.nonzero(finite)[0]) // 2])
        viz.save_figure(viz.plot_skeleton_3d(labels.S[i], dm.skeleton), rep / f"skeleton_3d_frame{i:04d}.png")
    if history:
        viz.save_figure(_plot_history(history), rep / "iterations.png")
    for k, name in enumerate(tqdm(names, desc="mbw: report videos", leave=False)):
        idx = np.arange(min(labels.num_frames, video_frames))
        frames = (dm.sequence.frame(k, int(i)) for i in idx)
        viz.write_labeled_video(frames, labels.W[idx, k], dm.skeleton, rep / f"{name}.mp4", fps=30)


def log_iteration(trainer, dm, labels: LabelSet, code: np.ndarray | None, metrics: dict[str, Any],
                  k: int) -> None:
    """TensorBoard images and figures for one iteration (skipped for other loggers)."""
    from mbw import viz

    s = sample_scores(labels.residual)
    names = list(dm.sequence.view_names)
    for logger in trainer.loggers:
        exp = getattr(logger, "experiment", None)
        if exp is None or not hasattr(exp, "add_figure"):
            continue
        exp.add_figure("bootstrap/residual_histograms",
                       viz.plot_residual_histograms(s, metrics.get("threshold"), names), k)
        if code is not None and len(code) == labels.num_frames and code.shape[1] >= 2:
            exp.add_figure("bootstrap/code", viz.plot_code_scatter(code[:, :2], nanmax(s, 1)), k)
        finite = np.nonzero(np.isfinite(labels.S).all((-1, -2)))[0]
        if len(finite):
            exp.add_figure("bootstrap/skeleton_3d", viz.plot_skeleton_3d(labels.S[finite[0]], dm.skeleton), k)
        rng = np.random.default_rng(k)
        for v in range(labels.num_views):
            for tag, pool in (("accepted", labels.accepted[:, v]), ("rejected", ~labels.accepted[:, v])):
                idx = np.nonzero(pool)[0]
                if len(idx) == 0:
                    continue
                i = int(rng.choice(idx))
                img = viz.draw_keypoints(dm.sequence.frame(v, i), labels.W[i, v], dm.skeleton,
                                         accepted=tag == "accepted")
                exp.add_image(f"bootstrap/{names[v]}/{tag}", img, k, dataformats="HWC")
