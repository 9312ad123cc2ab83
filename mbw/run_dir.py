"""The run directory of ``mbw fit``: the one owner of its layout, and the reader of its ``sources.json``.

::

    RUN/checkpoints/last.ckpt, epochNNN.ckpt       Lightning's checkpoints (``--resume`` reads last.ckpt)
    RUN/cache/                                     the flow tracks, cached
    RUN/iterations/iter_XX/labels.npz (+ .json)    the labeled set after iteration XX
    RUN/iterations/iter_XX/metrics.json            labeled fraction, residuals, threshold, timings
    RUN/iterations/iter_XX/candidates.npz          what iteration XX >= 1 chose from (the detections)
    RUN/labels/CAM_<k>.pkl, CAM_<k>.csv            the final labels (MBW-Zoo; DeepLabCut's CSV)
    RUN/labels/skeleton.json, sources.json         the skeleton; each view's video, offset, imported name
    RUN/detector.ckpt                              the final detector (``mbw predict``, ``mbw label``)
    RUN/frames_to_label.csv                        rejected stretches ranked: what to label next
    RUN/report/                                    plots and short labeled videos
    RUN/lightning_logs/version_K/config.yaml       the config LightningCLI saved (TensorBoard beside it)
    RUN/evaluation.json                            ``mbw evaluate``'s default output

Paths only (and ``sources.json``, the one small file more than one command reads); what goes into
the files is written by :mod:`mbw.bootstrap.outputs` and read by the commands.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path

from mbw.errors import InputError
from mbw.io.atomic import write_text_atomic
from mbw.io.jsonfile import read_json

__all__ = ["RunDir", "Sources"]


@dataclass
class Sources:
    """``RUN/labels/sources.json``: per view (the run's ``CAM_<k>`` names) its video (absolute
    path; absent for views that are not files), its frame offset, and the name it had before
    ``mbw import`` (absent when it had none)."""

    videos: dict[str, str] = field(default_factory=dict)
    offsets: dict[str, int] = field(default_factory=dict)
    names: dict[str, str] = field(default_factory=dict)

    def to_json(self) -> str:
        doc: dict[str, dict] = {"videos": self.videos, "offsets": self.offsets}
        if self.names:
            doc["names"] = self.names
        return json.dumps(doc, indent=1) + "\n"


@dataclass(frozen=True, init=False)
class RunDir:
    """The paths of one run directory (nothing is created or checked until asked)."""

    root: Path

    def __init__(self, root: str | os.PathLike[str]) -> None:
        object.__setattr__(self, "root", Path(root))  # frozen: set once, here

    # -- written during the run
    @property
    def checkpoints(self) -> Path:
        return self.root / "checkpoints"

    @property
    def last_checkpoint(self) -> Path:
        return self.checkpoints / "last.ckpt"

    @property
    def cache(self) -> Path:
        return self.root / "cache"

    @property
    def iterations(self) -> Path:
        return self.root / "iterations"

    def iteration(self, k: int) -> Path:
        """``RUN/iterations/iter_XX`` of iteration ``k``."""
        return self.iterations / f"iter_{k:02d}"

    def iteration_labels(self, k: int) -> Path:
        return self.iteration(k) / "labels.npz"

    def iteration_metrics(self, k: int) -> Path:
        return self.iteration(k) / "metrics.json"

    def iteration_candidates(self, k: int) -> Path:
        return self.iteration(k) / "candidates.npz"

    def completed_iterations(self) -> list[int]:
        """The iterations whose labels are saved, in order."""
        found = []
        for d in self.iterations.glob("iter_*"):
            suffix = d.name[len("iter_"):]
            if suffix.isdigit() and (d / "labels.npz").is_file():
                found.append(int(suffix))
        return sorted(found)

    def last_iteration(self) -> int | None:
        """The last completed iteration, or None before iteration 0 is saved."""
        done = self.completed_iterations()
        return done[-1] if done else None

    # -- written at the end
    @property
    def labels(self) -> Path:
        return self.root / "labels"

    @property
    def skeleton(self) -> Path:
        return self.labels / "skeleton.json"

    @property
    def sources_file(self) -> Path:
        return self.labels / "sources.json"

    @property
    def detector(self) -> Path:
        return self.root / "detector.ckpt"

    @property
    def frames_to_label(self) -> Path:
        return self.root / "frames_to_label.csv"

    @property
    def report(self) -> Path:
        return self.root / "report"

    @property
    def evaluation(self) -> Path:
        return self.root / "evaluation.json"

    def is_finished(self) -> bool:
        """The final labels are written (``RUN/labels``)."""
        return self.labels.is_dir()

    def config(self) -> Path | None:
        """The config LightningCLI saved for the run: in the run folder itself (a run without a
        logger), else the newest in its log folders; None when there is none."""
        for pattern in ("config.yaml", "lightning_logs/version_*/config.yaml"):
            found = sorted(self.root.glob(pattern), key=lambda p: p.stat().st_mtime)
            if found:
                return found[-1]
        return None

    # -- sources.json
    def read_sources(self) -> Sources:
        """``RUN/labels/sources.json``; InputError naming it when it is missing or malformed."""
        path = self.sources_file
        doc = read_json(path, "sources JSON", missing="not found (the run has not finished: mbw fit writes it "
                        "at the end)")
        try:
            videos = {str(k): str(v) for k, v in dict(doc.get("videos", {})).items()}
            offsets = {str(k): int(o) for k, o in dict(doc.get("offsets", {})).items()}
            names = {str(k): str(v) for k, v in dict(doc.get("names", {})).items()}
        except (AttributeError, TypeError, ValueError):
            raise InputError(path, "not a sources JSON written by mbw fit (videos, whole-frame offsets and "
                             "names per view)") from None
        return Sources(videos=videos, offsets=offsets, names=names)

    def write_sources(self, sources: Sources) -> Path:
        write_text_atomic(self.sources_file, sources.to_json())
        return self.sources_file
