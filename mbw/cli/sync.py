"""``mbw sync``: each view's frame offset (and drift) against the first view.

``mbw sync ROOT --out sync.json [--method auto|audio|motion] [--max-offset FRAMES]``

ROOT is an MBW-Zoo folder (its ``images/CAM_<k>`` videos or frame folders) or a folder of
``CAM_<k>`` views. From the audio tracks when every view is a video with one (onset
cross-correlation, exact to the audio sample), else from image motion energy (to the frame).
Prints a table with a confidence per view and writes ``sync.json``, which
``mbw fit ... --data.sync sync.json`` applies (see :mod:`mbw.sync` for the convention).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from mbw.errors import InputError

AUDIO_RATE = 8000


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("root", type=Path, metavar="ROOT", help="MBW-Zoo folder or folder of CAM_<k> views")
    parser.add_argument("--out", required=True, type=Path, metavar="FILE", help="sync file to write (JSON)")
    parser.add_argument("--method", choices=("auto", "audio", "motion"), default="auto",
                        help="auto: audio when every view has it, else motion (default)")
    parser.add_argument("--max-offset", type=int, default=None, metavar="FRAMES",
                        help="largest offset to consider (default: half the shortest view)")
    parser.add_argument("--max-frames", type=int, default=3000, metavar="N",
                        help="motion: frames of each view to read (default 3000)")


def estimate(seq, method: str = "auto", max_offset: int | None = None, max_frames: int = 3000):
    """A :class:`~mbw.sync.SyncResult` for the views of ``seq`` (a MultiViewSequence without offsets)."""
    from mbw.io.frames import VideoSource
    from mbw.io.video import read_audio
    from mbw.sync import SyncResult, audio_drift, audio_lag, motion_energy, signal_lag

    names = seq.view_names
    sources = seq.sources
    lengths = [len(s) for s in sources]
    max_lag = max_offset if max_offset is not None else max(1, min(lengths) // 2)
    fps = [s.fps if isinstance(s, VideoSource) and s.fps > 0 else 0.0 for s in sources]
    audio: list[tuple[np.ndarray, float]] | None = None
    if method in ("auto", "audio"):
        tracks = [read_audio(s.path, AUDIO_RATE) if isinstance(s, VideoSource) else None for s in sources]
        if all(t is not None for t in tracks) and all(f > 0 for f in fps):
            audio = [t for t in tracks if t is not None]
        elif method == "audio":
            k = next(i for i, t in enumerate(tracks) if t is None or not fps[i])
            raise InputError(sources[k].path, "no audio track (or not a video): use --method motion")
    res = SyncResult(reference=names[0], offsets={})
    if audio is not None:
        ref, ref_start = audio[0]
        t0 = [float(s.times[0]) if isinstance(s, VideoSource) else 0.0 for s in sources]
        for k in range(1, len(names)):
            x, start = audio[k]
            raw, conf = audio_lag(ref, x, AUDIO_RATE, max_lag_s=max_lag / fps[0])  # between the sample arrays
            # event time in each view, measured from its first video frame
            lag = raw + (start - t0[k]) - (ref_start - t0[0])
            res.offsets[names[k]] = int(round(-lag * fps[0]))
            res.rate[names[k]] = fps[0] / fps[k] * audio_drift(ref, x, AUDIO_RATE, raw)
            res.confidence[names[k]] = conf
            res.method[names[k]] = "audio"
        return res
    energy = []
    for s in sources:
        n = min(len(s), max_frames)
        energy.append(motion_energy(s[i] for i in range(n)))
    for k in range(1, len(names)):
        d, conf = signal_lag(energy[0], energy[k], max_lag)
        res.offsets[names[k]] = d
        res.rate[names[k]] = fps[0] / fps[k] if fps[0] and fps[k] else 1.0
        res.confidence[names[k]] = conf
        res.method[names[k]] = "motion"
    return res


def run(args: argparse.Namespace) -> int:
    from mbw.sequence import MultiViewSequence
    from mbw.sync import save_sync

    images = args.root / "images" if (args.root / "images").is_dir() else args.root
    seq = MultiViewSequence.from_folder(images, offsets=_zeros(images))  # views may differ in length
    if seq.num_views < 2:
        raise InputError(images, "needs at least two views to synchronize")
    res = estimate(seq, args.method, args.max_offset, args.max_frames)
    save_sync(res, args.out)
    print(res.table())
    low = [n for n, c in res.confidence.items() if not c >= 0.2]
    if low:
        print(f"mbw: low confidence for {', '.join(low)}: check those offsets by eye")
    print(f"mbw: wrote {args.out}; train with --data.sync {args.out}")
    return 0


def _zeros(images: Path) -> list[int]:
    from mbw.io.zoo import is_view_name

    if not images.is_dir():
        raise InputError(images, "not a folder of CAM_<k> views")
    names = {p.name if p.is_dir() else p.stem for p in images.iterdir() if is_view_name(p.name if p.is_dir()
                                                                                         else p.stem)}
    return [0] * max(1, len(names))
