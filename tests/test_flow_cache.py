"""Track cache keys: frame files' identity, labels and settings; atomic entries."""

from __future__ import annotations

import os

import cv2
import numpy as np

from mbw.flow_cache import TrackCache, cache_key, sequence_identity
from mbw.sequence import MultiViewSequence
from mbw.tracking import TrackResult


def _folder_sequence(tmp_path, n: int = 3) -> MultiViewSequence:
    for v in (1, 2):
        d = tmp_path / "images" / f"CAM_{v}"
        d.mkdir(parents=True)
        for i in range(n):
            cv2.imwrite(str(d / f"{i:03d}.png"), np.full((16, 20, 3), 10 * i + v, np.uint8))
    return MultiViewSequence.from_folder(tmp_path / "images")


def test_key_follows_files_labels_and_settings(tmp_path):
    seq = _folder_sequence(tmp_path)
    W = np.zeros((3, 2, 2, 2), np.float32)
    manual = np.zeros((3, 2), bool)
    manual[0] = True
    ident = sequence_identity(seq)
    assert len(ident["views"]) == 2 and len(ident["views"][0]["files"]) == 3
    k = cache_key(seq, W, manual, {"backend": "lk"})
    assert cache_key(seq, W, manual, {"backend": "lk"}) == k
    assert cache_key(seq, W, manual, {"backend": "dis"}) != k
    assert cache_key(seq, W + 1, manual, {"backend": "lk"}) != k
    f = tmp_path / "images" / "CAM_2" / "001.png"
    st = f.stat()
    os.utime(f, ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))  # touched: a new key
    assert cache_key(MultiViewSequence.from_folder(tmp_path / "images"), W, manual, {"backend": "lk"}) != k


def test_entry_round_trip(tmp_path):
    seq = _folder_sequence(tmp_path)
    W = np.zeros((3, 2, 1, 2), np.float32)
    manual = np.ones((3, 2), bool)
    cache = TrackCache(tmp_path / "cache", seq, W, manual, {"x": 1})
    assert cache.load() is None
    r = TrackResult(W=W + 2, fb_error=np.zeros((3, 2, 1), np.float32), distance=np.zeros((3, 2), np.float32))
    path = cache.save(r)
    assert path.exists() and not list(path.parent.glob("*.tmp"))
    got = cache.load()
    np.testing.assert_array_equal(got.W, r.W)
    path.write_bytes(b"corrupt")
    assert cache.load() is None  # unreadable entries are recomputed, not fatal
