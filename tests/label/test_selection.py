"""Frame picking: k-means on thumbnails of all views, spread in time and appearance."""

from __future__ import annotations

import numpy as np

from mbw.io.frames import ArraySource
from mbw.label.selection import candidate_frames, default_count, kmeans_pick, suggest_frames
from mbw.sequence import MultiViewSequence


def segments_sequence(n: int = 90) -> MultiViewSequence:
    """Two views; three 30-frame segments of distinct brightness patterns."""
    rng = np.random.default_rng(0)
    views = []
    for v in range(2):
        frames = []
        for i in range(n):
            level = (40, 130, 220)[i // 30]
            img = np.full((48, 64, 3), level, np.uint8)
            img[:, : 10 + v * 20] = 255 - level
            frames.append(np.clip(img + rng.integers(0, 6, img.shape), 0, 255).astype(np.uint8))
        views.append(frames)
    return MultiViewSequence([ArraySource(f) for f in views])


def test_default_count() -> None:
    assert default_count(1000) == 15
    assert default_count(100) == 3  # the shape prior needs three frames
    assert default_count(2) == 2
    assert default_count(1000, fraction=0.02) == 20


def test_candidates_spread_over_the_video() -> None:
    c = candidate_frames(5000, 1000)
    assert len(c) == 1000 and c[0] == 0 and c[-1] == 4999
    assert list(candidate_frames(7, 1000)) == list(range(7))


def test_one_pick_per_appearance_segment() -> None:
    seq = segments_sequence()
    picks = suggest_frames(seq, count=3)
    assert len(picks) == 3
    assert sorted(p // 30 for p in picks) == [0, 1, 2]
    assert suggest_frames(seq, count=3) == picks  # deterministic


def test_time_spreads_picks_of_a_static_scene() -> None:
    frames = np.arange(100)
    feats = np.zeros((100, 12), np.float32)  # identical appearance: time alone decides
    picks = kmeans_pick(feats, frames, 4)
    assert len(picks) == 4
    assert np.diff(picks).min() >= 15


def test_more_picks_than_frames() -> None:
    assert kmeans_pick(np.zeros((5, 3), np.float32), np.arange(5), 8) == [0, 1, 2, 3, 4]
