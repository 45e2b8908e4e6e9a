"""Float16 mantissas under a power-of-two exponent per group: the value storage of the baseline
codecs (CPCA's means and weights, SH's and K-SVD's coefficients)."""
from __future__ import annotations

import numpy as np


def quantise16(val: np.ndarray, offset: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(total, C) values in groups ``offset`` (n + 1,) -> (float16 mantissas, int8 exponent per
    group): each group's largest |value| maps into [0.5, 1), so HDR values cannot overflow
    float16 and every group keeps its 11-bit relative precision."""
    val = np.asarray(val, np.float64)
    n = offset.size - 1
    owner = np.repeat(np.arange(n), np.diff(offset))
    peak = np.zeros(n)
    if val.size:
        np.maximum.at(peak, owner, np.abs(val).reshape(len(val), -1).max(axis=1))
    _, e = np.frexp(peak)
    e = np.clip(np.where(peak > 0, e, 0), -128, 127)     # int8; below 2^-128 mantissas just shrink
    shape = (-1,) + (1,) * (val.ndim - 1)
    return np.ldexp(val, -e[owner].reshape(shape)).astype(np.float16), e.astype(np.int8)
