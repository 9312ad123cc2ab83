"""Sync from 2D tracks (``mbw sync --tracks``): offset error per view on synthetic scenes.

For each seed a quadruped scene (3 handheld views, perspective cameras) is generated; each view's
recording starts a random number of frames into the scene (0..``--max-start``), so views differ
in length and offset. Its 2D tracks are the ground truth with Gaussian noise, joints the view
does not see (occluded, off-image) and a random fraction of the rest missing, and optionally a
fraction replaced by gross outliers (anywhere in the image). :func:`mbw.sync.track_lag` then
estimates each view's offset against CAM_1 over +-half the shortest view, and :func:`mbw.sync.track_offsets`
refines them together, as ``mbw sync`` does.
Prints one row per view (with the contrast of the best lag, :func:`mbw.sync.lag_contrast`, and
whether ``mbw sync`` writes the offset or refuses it, :func:`mbw.sync.check_result`) and a summary
(exact, within one frame, median confidence of the exact and of the wrong estimates, wrong offsets
written). ``--static``: the animal and the cameras do not move (every frame shows the first one).

With ``--shared DIR`` (the real sequences of ``/work/shared/data/multiview-keypoints``), the same
on Cheetah (6 synchronized GoPros) and Monkey (3 views, frames missing): the first ``--frames``
frames of every view, each view cut to start at a random frame, its ground-truth 2D plus noise.

``python -m benchmarks.sync_tracks [--seeds 8] [--frames 300] [--noise 2] [--missing 0.2] [--outliers 0]
[--shared DIR] [--static] [--json PATH]``
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from benchmarks.table import Report, add_json_argument
from mbw.sync import SyncResult, is_trusted, lag_contrast, track_offsets
from mbw.sync_recording import MIN_TRACK_FRAMES
from mbw.synth import generate_scene


def view_tracks(W: np.ndarray, visible: np.ndarray, size: tuple[int, int], rng: np.random.Generator,
                noise: float, missing: float, outliers: float) -> np.ndarray:
    """(N, P, 2) tracks of one view from its ground truth ``W`` (N, P, 2) and ``visible`` (N, P)."""
    out = W.astype(np.float64) + rng.normal(0.0, noise, W.shape)
    out[~visible | (rng.random(visible.shape) < missing)] = np.nan
    bad = np.isfinite(out).all(-1) & (rng.random(visible.shape) < outliers)
    out[bad] = rng.uniform((0, 0), size, (int(bad.sum()), 2))
    return out


def cases(args: argparse.Namespace, size: tuple[int, int]):
    """(label, W (N, V, P, 2), visible (N, V, P)) per trial: synthetic seeds, or real sets."""
    if args.shared is None:
        for seed in range(args.seeds):
            scene = generate_scene(views=3, frames=args.frames, size=size, seed=seed)
            yield seed, scene.W, scene.visible
        return
    from pathlib import Path

    from mbw.io.zoo import load_zoo

    for name in ("Cheetah", "Monkey"):
        W = load_zoo(Path(args.shared) / name).W_gt[: args.frames]
        for trial in range(args.seeds):
            yield f"{name} {trial}", W, np.isfinite(W).all(-1)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, default=8)
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--size", default="320x240")
    ap.add_argument("--noise", type=float, default=2.0, help="track noise, pixels (sd)")
    ap.add_argument("--missing", type=float, default=0.2, help="fraction of visible joints dropped")
    ap.add_argument("--outliers", type=float, default=0.0, help="fraction of joints moved anywhere")
    ap.add_argument("--max-start", type=int, default=30, help="latest start of a view, frames")
    ap.add_argument("--max-offset", type=int, default=None, help="search +-this (default: half the shortest view)")
    ap.add_argument("--shared", default=None, help="folder with Cheetah/ and Monkey/: real sequences instead")
    ap.add_argument("--static", action="store_true", help="every frame shows the first one (nothing moves)")
    add_json_argument(ap)
    args = ap.parse_args()
    torch.set_num_threads(1)
    size = tuple(int(x) for x in args.size.split("x"))
    where = args.shared or f"synthetic {size[0]}x{size[1]}"
    report = Report("sync_tracks", args)
    table = report.table(
        ["seed", "view", "true offset", "estimated", "error", "confidence", "contrast", "mbw sync"], stream=True,
        title=f"{where}: {args.frames} frames, noise {args.noise:g} px, {args.missing:.0%} missing, "
              f"{args.outliers:.0%} outliers" + (", static" if args.static else ""),
        formats={"true offset": "+d", "estimated": "+d", "error": "+d", "confidence": ".2f", "contrast": ".2f"})
    errors, confs, written, t0 = [], [], [], time.perf_counter()
    for trial, (seed, W, visible) in enumerate(cases(args, size)):
        if args.static:
            W, visible = np.repeat(W[:1], len(W), 0), np.repeat(visible[:1], len(W), 0)
        views = W.shape[1]
        rng = np.random.default_rng(1000 + trial)
        starts = rng.integers(0, args.max_start + 1, views)
        tracks = [view_tracks(W[s:, v], visible[s:, v], size, rng, args.noise, args.missing,
                              args.outliers) for v, s in enumerate(starts)]
        max_lag = args.max_offset or min(len(t) for t in tracks) // 2
        offsets, curves = track_offsets(tracks, max_lag, min_frames=MIN_TRACK_FRAMES)
        for v in range(1, views):
            true = int(starts[v] - starts[0])  # frame i of view v is frame i + d of CAM_1
            d, conf = offsets[v - 1], curves[v - 1].confidence
            if not len(curves[v - 1].lags):  # mbw sync refuses these tracks (too few overlapping frames)
                table.add(seed, f"CAM_{v + 1}", true, "too few paired frames")
                continue
            contrast = lag_contrast(curves[v - 1].cost)
            ok = is_trusted(SyncResult("CAM_1", {"v": d}, confidence={"v": conf}, method={"v": "tracks"},
                                       contrast={"v": contrast}))
            errors.append(d - true)
            confs.append(conf)
            written.append(ok)
            table.add(seed, f"CAM_{v + 1}", true, int(d), int(d - true), conf, contrast, "writes" if ok else "refuses")
    e, c, w = np.abs(np.asarray(errors)), np.asarray(confs), np.asarray(written, bool)
    wrong = c[e > 1]
    report.note(f"\nexact {int((e == 0).sum())}/{len(e)}, within one frame {int((e <= 1).sum())}/{len(e)}; "
          f"median confidence {np.median(c[e <= 1]) if (e <= 1).any() else float('nan'):.2f} within one frame, "
          f"{np.median(wrong) if len(wrong) else float('nan'):.2f} when off by more; mbw sync writes "
          f"{int((w & (e <= 1)).sum())} of the {int((e <= 1).sum())} within one frame and {int((w & (e > 1)).sum())} "
          f"of the {int((e > 1).sum())} off by more; "
          f"{(time.perf_counter() - t0) / len(e):.1f} s per view")
    report.write(args.json)


if __name__ == "__main__":
    main()
