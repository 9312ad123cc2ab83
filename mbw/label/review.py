"""A finished run's results, for review: the final labels (``RUN/labels/CAM_<k>.pkl``), the
frames it asks to label next (``RUN/frames_to_label.csv``), a status per joint and the command
that goes on with the corrected labels.

Joint status (:class:`~mbw.labels.JointState`), from the last iteration's ``labels.npz`` (its
``joint_state``): ``accepted`` (the joint is trusted: its sample is in the labeled set and the
joint passed selection), ``corrected`` (trusted after a correction, e.g. a left/right swap undone)
or ``rejected`` (not trusted). Without ``labels.npz`` a joint has its sample's status.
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


def _last_iteration(run_dir: Path) -> Path | None:
    its = sorted((run_dir / "iterations").glob("iter_*/labels.npz"))
    return its[-1] if its else None


def load_run(run_dir: str | os.PathLike, view_names: list[str], num_frames: int, num_joints: int) -> RunResults:
    """Read a run directory written by ``mbw fit`` on the same recording; InputError naming the
    file when it does not match the views, frames or joints."""
    from mbw.io.zoo import load_zoo
    from mbw.labels import LabelSet

    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise InputError(run_dir, "run folder not found")
    labels_dir = run_dir / "labels"
    if not labels_dir.is_dir():
        raise InputError(labels_dir, "no final labels here (the run has not finished: rerun fit with --resume)")
    zoo = load_zoo(labels_dir)
    if zoo.view_names != list(view_names):
        raise InputError(labels_dir, f"the run has views {zoo.view_names}, the recording {list(view_names)}")
    if zoo.num_frames != num_frames:
        raise InputError(labels_dir, f"the run has {zoo.num_frames} frames, the recording {num_frames}")
    if zoo.num_joints != num_joints or zoo.W_pred is None:
        raise InputError(labels_dir, f"the run's labels have {zoo.num_joints} joints, the skeleton {num_joints}")
    W = zoo.W_pred.astype(np.float64)
    accepted: np.ndarray = (zoo.confidence if zoo.confidence is not None
                            else np.asarray(np.isfinite(W).all(-1).all(-1)))
    unc = np.full(accepted.shape, np.nan)
    for v, view in enumerate(zoo.frames):
        for i, f in enumerate(view):
            u = f.get("uncertainty")
            if isinstance(u, int | float):
                unc[i, v] = float(u)
    status = np.where(accepted[..., None], JointState.ACCEPTED, JointState.REJECTED).astype(np.int8)
    status = np.broadcast_to(status, W.shape[:3]).copy()
    npz = _last_iteration(run_dir)
    if npz is not None:
        ls = LabelSet.load(npz)
        if ls.W.shape == W.shape:  # the loop's own per-joint decisions
            status = np.select([ls.joint_state == JointState.CORRECTED, ls.trusted],
                               [JointState.CORRECTED, JointState.ACCEPTED], JointState.REJECTED).astype(np.int8)
    rows = read_frames_to_label(run_dir / "frames_to_label.csv", list(view_names), num_frames)
    return RunResults(run_dir=run_dir, W=W, accepted=np.asarray(accepted, bool), uncertainty=unc,
                      status=status, rows=rows, box=zoo.bbox)


def find_config(run_dir: Path) -> Path | None:
    """The config LightningCLI saved for the run (``config.yaml`` in it or its logs), if any."""
    for pattern in ("config.yaml", "lightning_logs/version_*/config.yaml"):
        found = sorted(run_dir.glob(pattern), key=lambda p: p.stat().st_mtime)
        if found:
            return found[-1]
    return None


def continue_command(root: Path, run_dir: Path, sync: Path | None = None) -> str:
    """The ``mbw fit`` command that trains again with the corrected manual labels, into a new run
    folder beside the old one (the old run is kept as it is); with the views' ``sync.json``."""
    cfg = find_config(run_dir)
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
