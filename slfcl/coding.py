"""Greedy coding of HRDFs with their cluster's exemplars, and value quantisation.

Per HRDF, per exemplar of its cluster, project.cl keeps the largest coefficients until the
residual |H - H^| is under the threshold; the exemplar needing the fewest wins (ties: least
error). Counts vary per HRDF: an all-zero HRDF costs none, an unreachable threshold caps at
m1 * m2 (lossless up to the value precision).

Values are stored as float16 mantissas under a per-HRDF power-of-two exponent (int8): the
largest |value| of each HRDF maps into [0.5, 1), so nothing overflows for any float32 radiance
and every HRDF keeps float16's 11-bit relative precision.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import kernels

THRESHOLDS = ("relative", "absolute")


def thresholds2(hrdf: np.ndarray, tolerance: float, mode: str = "relative") -> np.ndarray:
    """Allowed squared residual per HRDF: relative: (tol |H_i|)^2; absolute: tol^2 (|.| the
    Frobenius norm over directions and channels)."""
    if mode == "relative":
        return tolerance ** 2 * np.sum(np.asarray(hrdf, np.float64) ** 2, axis=(1, 2, 3))
    if mode == "absolute":
        return np.full(len(hrdf), float(tolerance) ** 2)
    raise ValueError(f"threshold must be one of {THRESHOLDS}, got {mode!r}")


@dataclass
class Codes:
    exemplar: np.ndarray     # (n,) int64 global exemplar index (0 where count is 0)
    offset: np.ndarray       # (n + 1,) int64
    idx: np.ndarray          # (total,) uint16 packed r * m2 + c, increasing within an HRDF
    val: np.ndarray          # (total, C) float64
    residual: np.ndarray     # (n,) squared residual of the dropped coefficients

    @property
    def count(self) -> np.ndarray:
        return np.diff(self.offset)


def greedy_code(hrdf, labels, U, V, cluster_exemplars, thr2, kmax=None, runtime=None) -> Codes:
    """Code every HRDF with the exemplars of its cluster. ``cluster_exemplars[c]`` lists the
    global exemplar indices of cluster c (into U, V)."""
    hrdf = np.ascontiguousarray(hrdf, np.float32)
    n, m1, m2, nc = hrdf.shape
    kmax = m1 * m2 if kmax is None else kmax
    exemplar = np.zeros(n, np.int64)
    for c, ex in enumerate(cluster_exemplars):
        members = np.flatnonzero(labels == c)
        if members.size == 0:
            continue
        if len(ex) == 0:
            if np.any(hrdf[members]):
                raise RuntimeError(f"cluster {c} has light but no exemplars")  # training guarantees one
            continue
        ex = np.asarray(ex, np.int64)
        ph = np.repeat(members, ex.size)
        pe = np.tile(ex, members.size)
        res, cnt = kernels.project(hrdf, U, V, ph, pe, thr2, kmax, runtime=runtime)
        res, cnt = res.reshape(-1, ex.size), cnt.reshape(-1, ex.size)
        # Fewest coefficients first, then least error, then lowest exemplar index.
        row = np.repeat(np.arange(members.size), ex.size)
        order = np.lexsort((np.tile(np.arange(ex.size), members.size), res.ravel(), cnt.ravel(), row))
        best = order[::ex.size] % ex.size
        exemplar[members] = ex[best]
    res, cnt, idx, val = kernels.project(hrdf, U, V, np.arange(n), exemplar, thr2, kmax, coeffs=True, runtime=runtime)
    exemplar[cnt == 0] = 0
    live = np.arange(kmax)[None, :] < cnt[:, None]
    offset = np.concatenate([[0], np.cumsum(cnt, dtype=np.int64)])
    return Codes(exemplar, offset, idx[live], val[live], res)


def quantise(val: np.ndarray, offset: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(total, C) float values -> (float16 mantissas (total, C), int8 exponent per HRDF)."""
    n = offset.size - 1
    cnt = np.diff(offset)
    owner = np.repeat(np.arange(n), cnt)
    peak = np.zeros(n)
    if val.size:
        np.maximum.at(peak, owner, np.abs(val).max(axis=1))
    _, e = np.frexp(peak)                 # peak = f * 2^e, f in [0.5, 1)
    # int8 range; below 2^-128 the mantissas just get smaller (float32 itself ends at 2^-149).
    e = np.clip(np.where(peak > 0, e, 0), -128, 127)
    mant = np.ldexp(val, -e[owner][:, None]).astype(np.float16)
    return mant, e.astype(np.int8)


def dequantise(mant: np.ndarray, exponent: np.ndarray, offset: np.ndarray) -> np.ndarray:
    owner = np.repeat(np.arange(exponent.size), np.diff(offset))
    return np.ldexp(mant.astype(np.float32), exponent.astype(np.int32)[owner][:, None]).astype(np.float32)
