"""Tests of the shape prior on disk (:mod:`mbw.prior.persistence`): a round trip scores the same,
and a file that is not a prior is an InputError naming it."""

from __future__ import annotations

import numpy as np
import pytest

from mbw.errors import InputError
from mbw.prior import ShapePriorFilter


def test_save_load_roundtrip(fitted, tmp_path) -> None:
    flt, W, _, _ = fitted
    path = tmp_path / "prior.pt"
    flt.save(path)
    again = ShapePriorFilter.load(path)
    a, b = flt.score(W[:20]), again.score(W[:20])
    np.testing.assert_allclose(a.score, b.score, atol=1e-5)
    assert again.threshold == flt.threshold and again.config == flt.config


def test_load_rejects_garbage(tmp_path) -> None:
    p = tmp_path / "bad.pt"
    p.write_bytes(b"not a torch file")
    with pytest.raises(InputError, match="bad.pt"):
        ShapePriorFilter.load(p)
