"""A finished run's results, for review: the final labels (``RUN/labels/CAM_<k>.pkl``), the
frames it asks to label next (``RUN/frames_to_label.csv``), a status per joint and the command
that goes on with the corrected labels.

Joint status (:class:`~mbw.labels.JointState`), from the last iteration's ``labels.npz`` (its
``joint_state``): ``accepted`` (the joint is trusted: its sample is in the labeled set and the
joint passed selection), ``corrected`` (trusted after a correction, e.g. a left/right swap undone)
or ``rejected`` (not trusted).
"""

from __future__ import annotations

import csv
import os
import shlex
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mbw.errors import InputError
from mbw.labels import JointState

#: the status names the review page draws (``static/labeler.js``), by :class:`JointState`
STATUS_NAMES = {JointState.ACCEPTED: "accepted", JointState.CORRECTED: "corrected", JointState.REJECTED: "rejected"}


@dataclass
class RunResults:
    """Arrays of a run (N frames, V views, P joints)."""

    run_dir: Path
    W: np.ndarray  # (N, V, P, 2) the run's labels
    accepted: np.ndarray  # (N, V) bool
    uncertainty: np.ndarray  # (N, V) residual under the prior (NaN where unscored)
    status: np.ndarray  # (N, V, P) int8 JointState: ACCEPTED, CORRECTED or REJECTED
    rows: list[dict]  # frames_to_label.csv rows, in rank order
    box: np.ndarray | None = None  # (N, V, 4) the run's box of each sample (x0, y0, x1, y1), if saved

    def frame(self, i: int) -> dict:
        """What the app shows of frame ``i``: points, status names and per-view flags."""
        return {
            "W": points_json(self.W[i]),
            "status": [[STATUS_NAMES[s] for s in view] for view in self.status[i]],
            "accepted": self.accepted[i].tolist(),
            "uncertainty": [None if not np.isfinite(u) else float(u) for u in self.uncertainty[i]],
        }


def points_json(W: np.ndarray) -> list | None:
    """(..., 2) floats -> nested lists with None for NaN points."""
    if W.ndim == 1:
        return [float(W[0]), float(W[1])] if np.isfinite(W).all() else None
    return [points_json(w) for w in W]


def read_frames_to_label(path: Path, view_names: list[str], num_frames: int) -> list[dict]:
    """Rows of ``frames_to_label.csv``: ``rank``, ``frame``, ``views`` (indices), ``residual``..."""
    if not path.exists():
        return []
    rows = []
    try:
        with open(path, newline="") as fh:
            for line, r in enumerate(csv.DictReader(fh), 2):
                frame = int(r["frame"])
                if not 0 <= frame < num_frames:
                    raise InputError(path, f"line {line}: frame {frame} is outside the {num_frames} frames")
                views = [view_names.index(v) for v in (r.get("views") or "").split(";") if v in view_names]
                residual = float(r["residual"]) if r.get("residual") not in (None, "", "nan") else None
                rows.append({"rank": int(r["rank"]), "frame": frame, "views": views, "residual": residual,
                             "stretch": [int(r["stretch_start"]), int(r["stretch_end"])]})
    except (KeyError, ValueError, TypeError) as exc:
        raise InputError(path, f"not a frames_to_label.csv written by mbw fit ({exc})") from None
    return rows


def load_run(run_dir: str | os.PathLike, view_names: list[str], num_frames: int, num_joints: int) -> RunResults:
    """Read a run directory written by ``mbw fit`` on the same recording; InputError naming the
    file when it does not match the views, frames or joints."""
    from mbw.io.zoo import load_zoo
    from mbw.labels import LabelSet
    from mbw.run_dir import RunDir

    run = RunDir(run_dir)
    if not run.root.is_dir():
        raise InputError(run.root, "run folder not found")
    labels_dir = run.labels
    if not run.is_finished():
        raise InputError(labels_dir, "no final labels here (the run has not finished: rerun fit with --resume)")
    zoo = load_zoo(labels_dir)
    if zoo.view_names != list(view_names):
        raise InputError(labels_dir, f"the run has views {zoo.view_names}, the recording {list(view_names)}")
    if zoo.num_frames != num_frames:
        raise InputError(labels_dir, f"the run has {zoo.num_frames} frames, the recording {num_frames}")
    if zoo.num_joints != num_joints or zoo.W_pred is None:
        raise InputError(labels_dir, f"the run's labels have {zoo.num_joints} joints, the skeleton {num_joints}")
    if zoo.confidence is None:
        raise InputError(labels_dir, "the labels have no 'confidence' (not written by mbw fit)")
    W = zoo.W_pred.astype(np.float64)
    accepted = zoo.confidence
    unc = np.full(accepted.shape, np.nan)
    for v, view in enumerate(zoo.frames):
        for i, f in enumerate(view):
            u = f.get("uncertainty")
            if isinstance(u, int | float):
                unc[i, v] = float(u)
    last = run.last_iteration()
    if last is None:
        raise InputError(run.iterations, "no iteration's labels.npz (the run's per-joint decisions)")
    ls = LabelSet.load(run.iteration_labels(last))
    if ls.W.shape != W.shape:
        raise InputError(run.iteration_labels(last), f"has labels {ls.W.shape}, the final labels {W.shape}")
    status = np.select([ls.joint_state == JointState.CORRECTED, ls.trusted],  # the loop's own per-joint decisions
                       [JointState.CORRECTED, JointState.ACCEPTED], JointState.REJECTED).astype(np.int8)
    rows = read_frames_to_label(run.frames_to_label, list(view_names), num_frames)
    return RunResults(run_dir=run.root, W=W, accepted=np.asarray(accepted, bool), uncertainty=unc,
                      status=status, rows=rows, box=zoo.bbox)


def continue_command(root: Path, run_dir: Path, sync: Path | None = None) -> str:
    """The ``mbw fit`` command that trains again with the corrected manual labels, into a new run
    folder beside the old one (the old run is kept as it is); with the views' ``sync.json``."""
    from mbw.run_dir import RunDir

    cfg = RunDir(run_dir).config()
    new = run_dir.with_name(run_dir.name + "-2")
    k = 2
    while new.exists():
        k += 1
        new = run_dir.with_name(f"{run_dir.name}-{k}")
    parts = ["python", "-m", "mbw", "fit", "--config", str(cfg or "conf/zoo_cpu.yaml"),
             "--data.root", str(root), "--trainer.default_root_dir", str(new)]
    if sync is not None:
        parts += ["--data.sync", str(sync)]
    return shlex.join(parts)
