"""NaN-skipping mean, median and max that give NaN for an all-NaN slice without a warning (pure numpy).

``np.nanmean``, ``np.nanmedian`` and ``np.nanmax`` return NaN where every value of a slice is NaN
(a frame no view saw, a joint no track reached), but they also emit a ``RuntimeWarning`` ("Mean of
empty slice", "All-NaN slice encountered") that ``np.errstate`` does not silence and that a user
of ``mbw fit`` sees in the middle of the run. These give the same values, bit for bit, and the same
dtype, NaN where numpy's give NaN, and warn about nothing.
"""

from __future__ import annotations

import numpy as np


def nanmean(x: np.ndarray, axis: int | tuple[int, ...] | None = None, keepdims: bool = False) -> np.ndarray:
    """``np.nanmean(x, axis, keepdims=keepdims)`` of a float array, without the empty-slice warning."""
    filled = np.array(x, copy=True)  # numpy's own steps: NaN -> 0, a sum and a count
    missing = np.isnan(filled)
    filled[missing] = 0
    count = np.sum(~missing, axis=axis, dtype=np.intp, keepdims=keepdims)
    total = np.sum(filled, axis=axis, keepdims=keepdims)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.asarray(np.true_divide(total, count), dtype=filled.dtype)


def nanmedian(x: np.ndarray, axis: int) -> np.ndarray:
    """``np.nanmedian(x, axis)``, without the all-NaN-slice warning (median of the other slices only)."""
    x = np.asarray(x)
    moved = np.moveaxis(x, axis, -1)
    rows = moved.reshape(-1, moved.shape[-1])
    some = ~np.isnan(rows).all(-1)
    median = np.nanmedian(rows[some], axis=-1)
    out = np.full(len(rows), np.nan, median.dtype)
    out[some] = median
    return out.reshape(moved.shape[:-1])


def nanmax(x: np.ndarray, axis: int) -> np.ndarray:
    """``np.nanmax(x, axis)`` of a float array, without the all-NaN-slice warning."""
    x = np.asarray(x)
    missing = np.isnan(x)
    top = np.max(np.where(missing, -np.inf, x), axis=axis)
    return np.where(missing.all(axis), np.nan, top).astype(x.dtype, copy=False)
