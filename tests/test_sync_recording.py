"""Which evidence syncing a recording gets: its views, and the tracks each method needs (the
estimates themselves: tests/cli/test_sync.py through ``mbw sync``, tests/test_sync.py)."""

from __future__ import annotations

import pytest

from mbw.errors import InputError
from mbw.sync_recording import tracks_for, zero_offsets


class _Seq:
    sources = [range(30), range(40)]


def test_zero_offsets_count_the_views(tmp_path):
    for name in ("CAM_1", "CAM_2", "notes"):
        (tmp_path / name).mkdir()
    (tmp_path / "CAM_3.mp4").write_bytes(b"")
    assert zero_offsets(tmp_path) == [0, 0, 0]
    with pytest.raises(InputError, match="not a folder of CAM_<k> views"):
        zero_offsets(tmp_path / "missing")


def test_tracks_per_method(tmp_path):
    assert tracks_for(tmp_path, _Seq(), "motion", None) is None
    assert tracks_for(tmp_path, _Seq(), "auto", None) is None  # no labels: audio or motion
    with pytest.raises(InputError, match="annot: no labels to sync from"):
        tracks_for(tmp_path, _Seq(), "tracks", None)
    (tmp_path / "annot").mkdir()
    own = tracks_for(tmp_path, _Seq(), "auto", None)
    assert callable(own)  # read only when the views have no audio
    assert own() is None  # labels that cannot be read: image motion instead, said on stdout
    with pytest.raises(InputError, match="nope: tracks not found"):
        tracks_for(tmp_path, _Seq(), "tracks", tmp_path / "nope")
