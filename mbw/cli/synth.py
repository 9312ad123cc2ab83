"""``mbw synth``: write a synthetic multi-view scene (demo and test data) in the MBW-Zoo layout."""

from __future__ import annotations

import argparse
import re


def _views(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if not 1 <= v <= 8:
        raise argparse.ArgumentTypeError(f"views must be in 1..8, got {v}")
    return v


def _frames(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if n < 2:
        raise argparse.ArgumentTypeError(f"frames must be at least 2, got {n}")
    return n


def _size(text: str) -> tuple[int, int]:
    m = re.fullmatch(r"\s*(\d+)\s*[xX]\s*(\d+)\s*", text)
    if m is None:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT such as 320x240, got {text!r}")
    w, h = int(m.group(1)), int(m.group(2))
    if not (16 <= w <= 4096 and 16 <= h <= 4096):
        raise argparse.ArgumentTypeError(f"width and height must be in 16..4096, got {text!r}")
    return w, h


def _seed(text: str) -> int:
    try:
        s = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if s < 0:
        raise argparse.ArgumentTypeError(f"seed must be >= 0, got {s}")
    return s


def _fraction(text: str) -> float:
    try:
        f = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not 0.0 < f <= 1.0:
        raise argparse.ArgumentTypeError(f"label fraction must be in (0, 1], got {text}")
    return f


def _noise(text: str) -> float:
    try:
        f = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not f >= 0.0:
        raise argparse.ArgumentTypeError(f"click noise must be >= 0 pixels, got {text}")
    return f


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", required=True, metavar="DIR",
                        help="output folder (new, empty, or a previous synthetic scene)")
    parser.add_argument("--category", choices=("quadruped", "human"), default="quadruped",
                        help="what is filmed: a walking quadruped (3D in metres) or a person walking, "
                        "turning, gesturing and crouching (17 Human3.6M joints, 3D in millimetres)")
    parser.add_argument("--cameras", choices=("handheld", "static"), default=None,
                        help="handheld phones or static tripods (default: handheld for the quadruped, "
                        "static with lens distortion for the human)")
    parser.add_argument("--views", type=_views, default=2, help="number of cameras, 1-8 (default 2)")
    parser.add_argument("--frames", type=_frames, default=300, help="number of frames (default 300)")
    parser.add_argument("--size", type=_size, default=(320, 240), metavar="WxH",
                        help="image size in pixels (default 320x240)")
    parser.add_argument("--seed", type=_seed, default=0, help="random seed (default 0)")
    parser.add_argument("--label-fraction", type=_fraction, default=0.015, metavar="F",
                        help="fraction of frames with manual labels (default 0.015)")
    parser.add_argument("--click-noise", type=_noise, default=1.0, metavar="PX",
                        help="std of the Gaussian click noise on manual labels, pixels (default 1)")


def run(args: argparse.Namespace) -> int:
    from mbw.synth.scene import check_out_dir, generate_scene, write_scene

    out = check_out_dir(args.out)
    scene = generate_scene(views=args.views, frames=args.frames, size=args.size, seed=args.seed,
                           label_fraction=args.label_fraction, click_noise_px=args.click_noise,
                           category=args.category, cameras=args.cameras)
    write_scene(scene, out, progress=True)
    m = len(scene.manual_frames)
    w, h = scene.size
    print(f"wrote {scene.category}, {scene.num_views} views x {scene.num_frames} frames ({w}x{h}) to {out}: "
          f"{m} manual frames ({100.0 * m / scene.num_frames:.1f}%)")
    return 0
