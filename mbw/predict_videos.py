"""A trained detector on new videos or frame folders of its category (``mbw predict``'s work).

Each input (a video file or a folder of images) is one view, named ``CAM_1, CAM_2, ...`` in the
order given (``OUTPUT/views.json`` maps names to inputs); views need not have the same length.
Without a box the whole frame is the crop (or :attr:`PredictConfig.box` for every frame).
:func:`predict_videos` writes per view ``OUTPUT/CAM_<k>.csv`` (DeepLabCut CSV, the heatmap peak as
``likelihood``), ``OUTPUT/annot/CAM_<k>.pkl`` (MBW-Zoo: ``W_Predictions``, ``BBox``,
``confidence`` = mean joint peak >= :attr:`PredictConfig.min_confidence`, ``joint_peak``: each
joint's heatmap peak, ``W_GT`` all NaN) and with :attr:`PredictConfig.labeled_video`
``OUTPUT/CAM_<k>_labeled.mp4``. Inputs are never written to.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from mbw.errors import InputError
from mbw.io.atomic import check_outside, write_text_atomic


@dataclass
class PredictConfig:
    """How the detector runs: ``box`` (x0, y0, x1, y1 pixels, the crop of every frame; None: the
    whole frame), ``min_confidence`` (the mean joint peak of a confident sample), ``batch_size``
    (crops per forward pass), ``device`` (``auto``: CUDA when there is one), ``labeled_video``
    (also an mp4 per view with the keypoints drawn) and its ``fps`` (None: the input's, or 30)."""

    box: tuple[float, float, float, float] | None = None
    min_confidence: float = 0.5
    batch_size: int = 32
    device: Literal["auto", "cpu", "cuda"] = "auto"
    labeled_video: bool = False
    fps: float | None = None

    def __post_init__(self) -> None:
        if self.batch_size < 1:
            raise InputError(None, f"--batch-size must be >= 1, got {self.batch_size}")

    def resolved_device(self) -> str:
        """``cpu`` or ``cuda``: ``auto`` is CUDA when torch sees a GPU."""
        import torch

        device = "cuda" if self.device == "auto" and torch.cuda.is_available() else self.device
        return "cpu" if device == "auto" else device


@dataclass
class ViewPrediction:
    """One view's result: its name, input, frame count and every joint's heatmap peak (N, P)."""

    name: str
    path: Path
    num_frames: int
    peak: np.ndarray


def check_inputs(inputs: Sequence[Path], kind: Literal["video", "frames"], output: Path) -> None:
    """InputError for a folder given as a video, a file given as a frame folder, or an output
    inside an input folder."""
    for p in inputs:
        if kind == "video" and p.is_dir():
            raise InputError(p, "--video expects video files; use --frames for folders of images")
        if kind == "frames" and p.exists() and not p.is_dir():
            raise InputError(p, "--frames expects folders of images; use --video for video files")
        if p.is_dir():
            check_outside(output, p)


def predict_videos(
    ckpt: Path,
    inputs: Sequence[Path],
    kind: Literal["video", "frames"],
    output: Path,
    config: PredictConfig,
    skeleton: Path | None = None,
    progress: bool = True,
    on_view: Callable[[ViewPrediction], None] | None = None,
) -> list[ViewPrediction]:
    """Run the detector ``ckpt`` (matched against ``skeleton.json`` when given) on each input and
    write ``output`` (see the module docstring); ``on_view`` is called after each view is written.
    Bad input is an InputError before any prediction."""
    from mbw.inference import predict_keypoints
    from mbw.io.dlc import write_dlc_csv
    from mbw.io.frames import ImageFolderSource, VideoSource, open_source
    from mbw.io.zoo import make_frames, write_view
    from mbw.models.detector import load_detector
    from mbw.sequence import MultiViewSequence, all_samples
    from mbw.skeleton import Skeleton

    inputs, out = [Path(p) for p in inputs], Path(output)
    check_inputs(inputs, kind, out)
    box = None if config.box is None else np.asarray(config.box, np.float32)
    sources = [open_source(p) for p in inputs]  # InputError for missing/unreadable inputs
    skel = Skeleton.load(skeleton) if skeleton is not None else None
    model = load_detector(ckpt, skeleton=skel, map_location="cpu").to(config.resolved_device())
    skel = skel or model.skeleton
    names = [f"CAM_{k + 1}" for k in range(len(sources))]

    out.mkdir(parents=True, exist_ok=True)
    done = []
    for name, src, path in zip(names, sources, inputs, strict=True):
        seq = MultiViewSequence([src], [name])
        n = seq.num_frames
        w, h = seq.image_size(0)
        boxes = np.full((n, 1, 4), np.nan, np.float32)
        if box is not None:
            boxes[:] = box
        W, peak = predict_keypoints(model, seq, all_samples(n, 1), boxes, batch_size=config.batch_size,
                                    progress=progress)
        W, peak = W[:, 0], peak[:, 0]  # (N, P, 2), (N, P)
        used_box = np.broadcast_to(box if box is not None else np.array([0, 0, w - 1, h - 1], np.float32), (n, 4))
        if isinstance(src, ImageFolderSource):
            index: list[str | int] = [f.name for f in src.files[:n]]
        else:
            index = list(range(n))
        write_dlc_csv(out / f"{name}.csv", W, peak, list(skel.names), scorer="mbw", index=index)
        frames = make_frames(
            np.full_like(W[:, None], np.nan),
            W_pred=W[:, None],
            bbox=used_box[:, None],
            confidence=(peak.mean(-1) >= config.min_confidence)[:, None],
        )[0]
        for f, c in zip(frames, peak, strict=True):
            f["joint_peak"] = c.astype(np.float64)
        write_view(out / "annot" / f"{name}.pkl", frames)
        if config.labeled_video:
            from mbw.viz import write_labeled_video

            fps = config.fps or (src.fps if isinstance(src, VideoSource) and src.fps > 0 else 30.0)
            write_labeled_video((seq.frame(0, i) for i in range(n)), W, skel, out / f"{name}_labeled.mp4", fps=fps,
                                progress=progress)
        done.append(ViewPrediction(name=name, path=path, num_frames=n, peak=peak))
        if on_view is not None:
            on_view(done[-1])
    views = {name: str(p) for name, p in zip(names, inputs, strict=True)}
    write_text_atomic(out / "views.json", json.dumps({"views": views, "ckpt": str(ckpt)}, indent=1) + "\n")
    return done
