"""Random access into video: the PyAV reader (mbw.io.frames.VideoSource) against the OpenCV
reader mbw used before (``CAP_PROP_POS_FRAMES`` seek unless the read is the next frame).

Writes H.264 mp4s whose frames carry their index as a binary stripe code, at a constant and at
a variable frame rate, then reads every frame once in a random order (as a shuffled training
loader does) and once in order, and prints a table: milliseconds per frame and how many frames
came back wrong (another frame than the one asked for).

``python -m benchmarks.video_seek [--frames 300] [--size 640x480] [--gop 30] [--json PATH]``
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from benchmarks.table import Report, add_json_argument
from mbw.io.frames import VideoSource
from mbw.io.video import write_video

BITS = 10


def coded_frame(i: int, w: int, h: int, rng: np.random.Generator) -> np.ndarray:
    """Textured noise (so the encoder has work) with ``i`` as 10 black/white stripes on top."""
    img = rng.integers(0, 255, (h, w, 3), dtype=np.uint8)
    img = cv2.GaussianBlur(img, (0, 0), 3)
    s = w // BITS
    for b in range(BITS):
        img[: h // 4, b * s:(b + 1) * s] = 255 if (i >> (BITS - 1 - b)) & 1 else 0
    return img


def decode_index(img: np.ndarray) -> int:
    h, w = img.shape[:2]
    s = w // BITS
    bits = [img[h // 16: h // 4 - h // 16, b * s + s // 4:(b + 1) * s - s // 4].mean() > 127 for b in range(BITS)]
    return int(sum(int(v) << (BITS - 1 - b) for b, v in enumerate(bits)))


class OpenCVReader:
    """The previous VideoSource's decoding: seek by frame number unless reading the next frame."""

    def __init__(self, path: Path) -> None:
        self.cap = cv2.VideoCapture(str(path))
        self.next = 0

    def __getitem__(self, i: int) -> np.ndarray:
        if i != self.next:
            self.cap.set(cv2.CAP_PROP_POS_FRAMES, i)
        ok, img = self.cap.read()
        self.next = i + 1 if ok else -1
        return cv2.cvtColor(img, cv2.COLOR_BGR2RGB) if ok else np.zeros((4, 4 * BITS, 3), np.uint8)


def measure(reader, order: np.ndarray) -> tuple[float, int]:
    t0 = time.perf_counter()
    wrong = sum(decode_index(reader[int(i)]) != int(i) for i in order)
    return 1000 * (time.perf_counter() - t0) / len(order), wrong


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--size", default="640x480")
    ap.add_argument("--gop", type=int, default=30, help="keyframe interval of the test videos")
    ap.add_argument("--seed", type=int, default=0)
    add_json_argument(ap)
    args = ap.parse_args()
    cv2.setNumThreads(1)
    w, h = (int(x) for x in args.size.lower().split("x"))
    n = args.frames
    rng = np.random.default_rng(args.seed)
    frames = [coded_frame(i, w, h, rng) for i in range(n)]
    gaps = rng.choice([1 / 120, 1 / 60, 1 / 30, 1 / 30, 1 / 30, 1 / 20, 1 / 8], n - 1)
    vfr_times = np.concatenate([[0.0], np.cumsum(gaps)])
    order = np.random.default_rng(args.seed + 1).permutation(n)
    report = Report("video_seek", args)
    table = report.table(["video", "reader", "open (ms)", "random order", "in order"], stream=True,
                         title=f"{n} frames {w}x{h}, H.264 yuv420p, keyframe every {args.gop} frames; "
                               "ms per frame (wrong frames)",
                         formats={"open (ms)": ".0f", "random order": lambda v: f"{v[0]:.1f} ({v[1]})",
                                  "in order": lambda v: f"{v[0]:.2f} ({v[1]})"})
    with tempfile.TemporaryDirectory() as tmp:
        for label, times in (("constant 30 fps", None), ("variable rate", vfr_times)):
            path = Path(tmp) / f"{label.split()[0]}.mp4"
            write_video(path, frames, fps=30, times=times, gop=args.gop)
            for name, make in (("OpenCV CAP_PROP_POS_FRAMES (before)", lambda p: OpenCVReader(p)),
                               ("PyAV by pts (VideoSource)", lambda p: VideoSource(p, cache_size=0))):
                t0 = time.perf_counter()
                reader = make(path)
                t_open = 1000 * (time.perf_counter() - t0)
                rnd, rnd_wrong = measure(reader, order)
                seq, seq_wrong = measure(make(path), np.arange(n))
                table.add(label, name, t_open, [rnd, rnd_wrong], [seq, seq_wrong])
    report.write(args.json)


if __name__ == "__main__":
    main()
