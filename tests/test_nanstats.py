"""mbw.nanstats: numpy's NaN-skipping statistics, bit for bit, without a warning for an all-NaN slice."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from mbw.nanstats import nanmax, nanmean, nanmedian


def _with_gaps(dtype, shape=(7, 5, 4)) -> np.ndarray:
    rng = np.random.default_rng(0)
    x = rng.normal(size=shape).astype(dtype) * 100
    x[rng.random(shape) < 0.3] = np.nan
    x[2] = np.nan  # whole slices missing along every axis but the first
    x[:, 3] = np.nan
    x[4, :, 1] = np.nan
    x[0, 0, 0] = np.inf  # an infinite value is a value
    return x


def _numpy(fn, *args, **kwargs):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return fn(*args, **kwargs)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("axis", [0, 1, -1, (0, 2)])
@pytest.mark.parametrize("keepdims", [False, True])
def test_nanmean_is_numpys_bit_for_bit_and_quiet(dtype, axis, keepdims):
    x = _with_gaps(dtype)
    want = _numpy(np.nanmean, x, axis=axis, keepdims=keepdims)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        got = nanmean(x, axis, keepdims=keepdims)
    assert got.dtype == want.dtype and got.shape == want.shape
    np.testing.assert_array_equal(got, want)  # NaN where numpy's is NaN
    assert np.isnan(got).any()
    x_t = x.transpose(2, 0, 1)  # a non-contiguous view sums in numpy's order too
    np.testing.assert_array_equal(nanmean(x_t, 1), _numpy(np.nanmean, x_t, axis=1))


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("axis", [0, 1, 2, -1])
def test_nanmedian_and_nanmax_are_numpys_and_quiet(dtype, axis):
    x = _with_gaps(dtype)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        med, top = nanmedian(x, axis), nanmax(x, axis)
    for got, want in ((med, _numpy(np.nanmedian, x, axis=axis)), (top, _numpy(np.nanmax, x, axis=axis))):
        assert got.dtype == want.dtype and got.shape == want.shape
        np.testing.assert_array_equal(got, want)
        assert np.isnan(got).any()


def test_all_missing_and_nothing_missing():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert np.isnan(nanmean(np.full((3, 2), np.nan), 0)).all()
        assert np.isnan(nanmedian(np.full((3, 2), np.nan), 0)).all()
        assert np.isnan(nanmax(np.full((3, 2), np.nan), 1)).all()
        x = np.arange(6.0).reshape(3, 2)
        np.testing.assert_array_equal(nanmean(x, 0), x.mean(0))
        np.testing.assert_array_equal(nanmedian(x, 1), np.median(x, 1))
        np.testing.assert_array_equal(nanmax(x, 0), x.max(0))
