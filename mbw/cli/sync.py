"""``mbw sync``: each view's frame offset (and drift) against the first view.

``mbw sync ROOT --out sync.json [--method auto|audio|tracks|motion] [--tracks PATH] [--max-offset FRAMES]``

ROOT is an MBW-Zoo folder (its ``images/CAM_<k>`` videos or frame folders) or a folder of
``CAM_<k>`` views. ``auto`` picks, in order: the audio tracks when every view is a video with
one (onset cross-correlation, exact to the audio sample); 2D keypoint tracks (``--tracks PATH``,
else ``ROOT/annot`` when its labels overlap enough: machine labels imported from DeepLabCut or
SLEAP, ``mbw track`` output), matched by the geometry of one 3D shape per frame
(:func:`mbw.sync.track_lag`); else image motion energy. PATH is an MBW-Zoo folder or its
``annot/`` (``mbw track --output``), or a run directory (``RUN/labels``); tracks are in each
view's own frame numbers (a run's are shifted back by the offsets it used).
Prints a table with a confidence per view and writes ``sync.json``, which
``mbw fit ... --data.sync sync.json`` applies (see :mod:`mbw.sync` for the convention). An offset
that cannot be trusted (:func:`mbw.sync.check_result`: a confidence below the floor, or tracks of
an animal that moves too little) is refused with exit code 2 and nothing written; with ``auto``,
audio that cannot tell gives way to the tracks or the image motion first. The work is
:mod:`mbw.sync_recording`'s.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from mbw.errors import InputError
from mbw.sync_recording import PCUTOFF


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("root", type=Path, metavar="ROOT", help="MBW-Zoo folder or folder of CAM_<k> views")
    parser.add_argument("--out", required=True, type=Path, metavar="FILE", help="sync file to write (JSON)")
    parser.add_argument("--method", choices=("auto", "audio", "tracks", "motion"), default="auto",
                        help="auto (default): audio when every view has it, else 2D tracks (--tracks, or "
                        "ROOT/annot when its labels overlap enough), else image motion")
    parser.add_argument("--tracks", type=Path, default=None, metavar="PATH",
                        help="2D tracks to sync from: an MBW-Zoo folder or its annot/ (e.g. mbw track --output, "
                        "mbw import of DeepLabCut machine labels) or a run directory (RUN/labels)")
    parser.add_argument("--pcutoff", type=float, default=PCUTOFF, metavar="P",
                        help=f"tracks: leave out machine labels with a likelihood below P (default {PCUTOFF})")
    parser.add_argument("--max-offset", type=int, default=None, metavar="FRAMES",
                        help="largest offset to consider (default: half the shortest view)")
    parser.add_argument("--max-frames", type=int, default=3000, metavar="N",
                        help="motion: frames of each view to read (default 3000)")


def run(args: argparse.Namespace) -> int:
    from mbw.sequence import MultiViewSequence
    from mbw.sync import LOW_CONFIDENCE, check_result, save_sync
    from mbw.sync_recording import estimate, tracks_for, zero_offsets

    root = Path(args.root)
    images = root / "images" if (root / "images").is_dir() else root
    if args.tracks is not None and args.method not in ("auto", "tracks"):
        raise InputError(args.tracks, f"--tracks is for --method tracks (or auto), not --method {args.method}")
    seq = MultiViewSequence.from_folder(images, offsets=zero_offsets(images))  # views may differ in length
    if seq.num_views < 2:
        raise InputError(images, "needs at least two views to synchronize")
    method = "tracks" if args.tracks is not None else args.method
    tracks = tracks_for(root, seq, method, args.tracks, args.pcutoff, args.max_offset)
    res = estimate(seq, method, args.max_offset, args.max_frames, tracks=tracks)
    check_result(res, root)  # an offset that cannot be trusted is refused, nothing written
    save_sync(res, args.out)
    print(res.table())
    low = [n for n, c in res.confidence.items() if not c >= LOW_CONFIDENCE.get(res.method.get(n, ''), 0.2)]
    if low:
        print(f"mbw: low confidence for {', '.join(low)}: check those offsets by eye")
    print(f"mbw: wrote {args.out}; train with --data.sync {args.out}")
    return 0
