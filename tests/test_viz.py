"""Tests for mbw.viz: drawing, figures, PNG files and labeled videos."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from mbw.skeleton import Skeleton
from mbw.viz import (
    draw_keypoints,
    plot_code_scatter,
    plot_residual_histograms,
    plot_skeleton_3d,
    save_figure,
    write_labeled_video,
)


def figure_to_array(fig: Figure) -> np.ndarray:
    """Render a figure to an RGB image (H, W, 3) uint8 (e.g. for TensorBoard ``add_image``)."""
    canvas = fig.canvas if isinstance(fig.canvas, FigureCanvasAgg) else FigureCanvasAgg(fig)
    canvas.draw()
    return np.array(canvas.buffer_rgba(), dtype=np.uint8)[..., :3]


SKEL = Skeleton(names=("a", "b", "c"), bones=((0, 1), (1, 2)))
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _image(h: int = 120, w: int = 160) -> np.ndarray:
    return np.full((h, w, 3), 30, dtype=np.uint8)


def test_draw_keypoints_changes_pixels_near_joints_only() -> None:
    img = _image()
    W = np.array([[40.0, 30.0], [80.0, 30.0], [np.nan, np.nan]])
    out = draw_keypoints(img, W, SKEL, color=(255, 0, 0))
    assert out.shape == img.shape and out.dtype == np.uint8
    assert (img == 30).all()  # the input is untouched
    assert tuple(out[30, 40]) == (255, 0, 0) and tuple(out[30, 80]) == (255, 0, 0)
    assert (out[30, 60] != 30).any()  # the bone between joints 0 and 1
    changed = (out != img).any(-1)
    ys, xs = np.nonzero(changed)
    assert ys.max() < 40 and ys.min() > 20 and xs.min() > 30 and xs.max() < 90  # nothing far away
    # a missing joint draws nothing, also no bone towards it
    only_nan = draw_keypoints(img, np.full((3, 2), np.nan), SKEL)
    assert (only_nan == img).all()


def test_draw_keypoints_accepted_outline() -> None:
    img = _image()
    W = np.array([[80.0, 60.0]])
    good = draw_keypoints(img, W, None, accepted=True)
    bad = draw_keypoints(img, W, None, accepted=False)
    assert good[0, 0, 1] > 150 and good[0, 0, 0] < 100  # green border
    assert bad[0, 0, 0] > 150 and bad[0, 0, 1] < 100  # red border
    assert (draw_keypoints(img, W, None)[0, 0] == 30).all()  # no outline when None
    with pytest.raises(ValueError):
        draw_keypoints(np.zeros((10, 10), np.uint8), W)


def _is_png(path: Path) -> np.ndarray:
    assert path.read_bytes()[:8] == PNG_MAGIC
    img = cv2.imread(str(path))
    assert img is not None and img.ndim == 3
    return img


def test_figures_render_and_save_as_png(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    residual = rng.gamma(2.0, 0.02, size=(50, 2))
    residual[3, 1] = np.nan
    figs = [
        plot_residual_histograms(residual, 0.05, ["CAM_1", "CAM_2"]),
        plot_skeleton_3d(rng.normal(size=(3, 3)), SKEL),
        plot_code_scatter(rng.normal(size=(50, 2)), residual[:, 1]),
    ]
    for i, fig in enumerate(figs):
        arr = figure_to_array(fig)
        assert arr.ndim == 3 and arr.shape[2] == 3 and arr.dtype == np.uint8
        assert arr.std() > 0  # something was drawn
        path = save_figure(fig, tmp_path / "sub" / f"fig{i}.png")
        img = _is_png(path)
        assert img.shape[:2] == arr.shape[:2]
    assert sorted(p.name for p in (tmp_path / "sub").iterdir()) == ["fig0.png", "fig1.png", "fig2.png"]
    with pytest.raises(ValueError):
        plot_residual_histograms(residual, 0.05, ["only one name"])


def test_write_labeled_video_reads_back(tmp_path: Path) -> None:
    n = 7
    frames = (_image(64, 96) for _ in range(n))
    kp = np.tile(np.array([[20.0, 20.0], [50.0, 30.0], [70.0, 40.0]]), (n, 1, 1))
    kp[2, 1] = np.nan
    path = write_labeled_video(frames, kp, SKEL, tmp_path / "out.mp4", fps=10,
                               accepted=np.arange(n) % 2 == 0)
    cap = cv2.VideoCapture(str(path))
    try:
        count = 0
        while True:
            ok, frame = cap.read()
            if not ok:
                break
            assert frame.shape == (64, 96, 3)
            count += 1
    finally:
        cap.release()
    assert count == n
    assert [p.name for p in tmp_path.iterdir()] == ["out.mp4"]  # no temporary files left
    import av

    with av.open(str(path)) as c:  # browsers play H.264 in yuv420p (not mp4v)
        ctx = c.streams.video[0].codec_context
        assert (ctx.name, ctx.pix_fmt) == ("h264", "yuv420p")


def test_write_labeled_video_count_mismatch_leaves_nothing(tmp_path: Path) -> None:
    kp = np.zeros((3, 1, 2))
    with pytest.raises(ValueError):
        write_labeled_video([_image(32, 32)] * 2, kp, None, tmp_path / "v.mp4")
    with pytest.raises(ValueError):
        write_labeled_video([_image(32, 32), _image(16, 16), _image(32, 32)], kp, None, tmp_path / "v.mp4")
    assert list(tmp_path.iterdir()) == []
