"""Uniform quantisation at a step chosen from the error budget, with a rate model, shared by the
baselines' rate-controlled layouts (CPCA and K-SVD).

- ``zigzag(q)`` stores signed integers as unsigned (0, -1, 1, -2, ... -> 0, 1, 2, 3, ...) in the
  smallest of uint8 / uint16 / uint32 / uint64 that holds them: the container's zstd then entropy-codes
  the low byte plane and the (mostly zero) high planes cost almost nothing, where two's
  complement would spend the sign again in every high byte. ``unzigzag`` inverts it.
- ``gauss_bits(r)`` / ``gauss_noise(r)``: the entropy (bits) and the mean squared error (as a
  fraction of the variance) of a zero-mean Gaussian of standard deviation r (in steps) rounded to
  the nearest step: the rate model that decides, before anything is quantised, which dictionary
  entries pay for themselves and which step meets a byte budget. At high rate they tend to
  log2(r) + 2.05 bits and 1 / (12 r^2); at low rate to 0 bits and 1 (everything rounds to 0).
- ``LAMBDA_PER_BIT`` * step^2: the slope (squared error per bit) of a uniform quantiser at that
  step, d(step^2/12) / d(log2(1/step)) = ln 2 step^2 / 6, the exchange rate between bytes and error.
"""
from __future__ import annotations

import math

import numpy as np

from .. import container
from .. import noise as noise_mod
from ..container import FormatError
from ..layout import Timer, geometry_parts

LAMBDA_PER_BIT = math.log(2.0) / 6.0
_UINTS = (np.uint8, np.uint16, np.uint32, np.uint64)


def zigzag(q: np.ndarray) -> np.ndarray:
    q = np.asarray(q, np.int64)
    z = np.where(q >= 0, 2 * q, -2 * q - 1)
    top = int(z.max()) if z.size else 0
    if top >= 1 << 53:
        raise ValueError(f"a quantised value ({top}) exceeds 2^53: the step is too fine for the data")
    for t in _UINTS:
        if top <= np.iinfo(t).max:
            return z.astype(t)


def unzigzag(z: np.ndarray, name: str) -> np.ndarray:
    if z.dtype not in [np.dtype(t) for t in _UINTS]:
        raise FormatError(f"section {name!r} has dtype {z.dtype}, expected uint8, uint16, uint32 or uint64")
    if z.size and int(z.max()) >= 1 << 53:
        raise FormatError(f"section {name!r} holds an integer beyond 2^53")
    z = z.astype(np.int64)
    return np.where(z & 1, -(z >> 1) - 1, z >> 1)


def _tables():
    lr = np.linspace(-10.0, 14.0, 481)                      # log2 of r = sigma / step
    bits, noise = np.empty_like(lr), np.empty_like(lr)
    x = np.linspace(-8.0, 8.0, 4001)                         # in standard deviations
    pdf = np.exp(-0.5 * x * x)
    pdf /= pdf.sum()
    for i, l in enumerate(lr):
        r = 2.0 ** l
        if r > 64:                                           # the high-rate limit is exact enough here
            bits[i], noise[i] = l + 0.5 * math.log2(2 * math.pi * math.e), 1.0 / (12 * r * r)
            continue
        k = np.round(x * r)
        p = np.bincount((k - k.min()).astype(np.int64), weights=pdf)
        p = p[p > 0]
        bits[i] = float(-(p * np.log2(p)).sum())
        noise[i] = float(np.sum(pdf * (x - k / r) ** 2))
    return lr, bits, noise


_LR, _BITS, _NOISE = _tables()


_D = _LR[1] - _LR[0]
_PAIRS = np.stack([_BITS, _NOISE], axis=1)          # (grid, 2): one gather serves both tables


def _lookup(lr, table):
    """Linear interpolation on the uniform log2 grid (several times faster than np.interp)."""
    x = (np.clip(lr, _LR[0], _LR[-1]) - _LR[0]) / _D
    i = np.minimum(x.astype(np.int64), len(_LR) - 2)
    f = x - i
    return table[i] * (1.0 - f) + table[i + 1] * f


def gauss_bits(r) -> np.ndarray:
    lr = np.log2(np.maximum(np.asarray(r, np.float64), 2.0 ** -10))
    return np.where(lr > _LR[-1], lr + 2.047, _lookup(lr, _BITS))


def gauss_noise(r) -> np.ndarray:
    r = np.maximum(np.asarray(r, np.float64), 2.0 ** -10)
    lr = np.log2(r)
    return np.where(lr > _LR[-1], 1.0 / (12 * r * r), _lookup(lr, _NOISE))


def gauss_bits_noise(r) -> tuple[np.ndarray, np.ndarray]:
    """(gauss_bits(r), gauss_noise(r)) from one logarithm and one table position: the same
    values bit for bit, about half the work of the two calls."""
    rm = np.maximum(np.asarray(r, np.float64), 2.0 ** -10)
    lr = np.log2(rm)
    x = np.clip(lr, _LR[0], _LR[-1])
    x -= _LR[0]
    x /= _D
    i = x.astype(np.int64)
    np.minimum(i, len(_LR) - 2, out=i)
    f = x - i
    g = 1.0 - f
    lo, up = np.take(_PAIRS, i, axis=0), np.take(_PAIRS, i + 1, axis=0)
    bits = lo[..., 0] * g
    bits += up[..., 0] * f
    noise = lo[..., 1] * g
    noise += up[..., 1] * f
    hi = lr > _LR[-1]
    if hi.any():
        bits = np.where(hi, lr + 2.047, bits)
        noise = np.where(hi, 1.0 / (12 * rm * rm), noise)
    return bits, noise


def label_bits(labels: np.ndarray, k: int) -> float:
    """Order-0 entropy of a label array (bits in all): what zstd spends on it, about."""
    if labels.size == 0 or k <= 1:
        return 0.0
    p = np.bincount(labels, minlength=k) / labels.size
    p = p[p > 0]
    return float(-labels.size * np.sum(p * np.log2(p)))


def steps_section(steps, name: str, n: int) -> np.ndarray:
    """A float32 section of quantisation steps, checked: n finite positive values."""
    s = np.asarray(steps)
    if s.dtype != np.float32 or s.shape != (n,):
        raise FormatError(f"section {name!r} is {s.dtype} {s.shape}, expected float32 ({n},)")
    if n and not (np.all(np.isfinite(s)) and np.all(s > 0)):
        raise FormatError(f"section {name!r} holds a step that is not finite and positive")
    return s.astype(np.float64)


def solve_budget(bits_of, budget_bits, lo=1e-12, hi=1e12, iters=36) -> float:
    """The step s (log-bisection) where the decreasing function bits_of(s) meets budget_bits."""
    a, b = math.log(lo), math.log(hi)
    for _ in range(iters):
        m = 0.5 * (a + b)
        if bits_of(math.exp(m)) > budget_bits:
            a = m
        else:
            b = m
    return math.exp(0.5 * (a + b))


def valid_rows(slf) -> tuple:
    """What the baselines' v1 encoders fit: the valid HRDFs (nv, m1, m2, C), the same as rows X
    (nv, D) float64, and a Timer started now."""
    timer = Timer()
    Hv = slf.radiance[slf.mask]
    return Hv, Hv.reshape(len(Hv), int(np.prod(slf.radiance.shape[1:]))).astype(np.float64), timer


def rd_start(codec, slf) -> tuple:
    """What both rate-distortion encoders start from, the SLF's valid texels in the codec's
    transfer (:func:`slfcl.noise.coded_input`): (the valid HRDFs (nv, m1, m2, C), their rows X
    (nv, D) float64, their noise variance as rows (nv, D), or None without one, the file's header
    (geometry, config and the transfer's entry) and geometry sections, the bits left for the
    payload after the file's fixed cost, a Timer started after the transfer)."""
    Hv, transfer_header, var = noise_mod.coded_input(slf, codec.gamma, codec.noise)
    timer = Timer()
    n, m1, m2, nc = slf.radiance.shape
    D = m1 * m2 * nc
    X = Hv.reshape(len(Hv), D).astype(np.float64)
    V = None if var is None else var.reshape(len(Hv), D)
    header, sections = geometry_parts(slf)
    header["codec"] = codec.get_config()
    if transfer_header is not None:
        header["transfer"] = transfer_header
    overhead = len(container.pack(header, sections)) + 8 * 80        # header, table, frames
    budget = max(codec.bits * len(X) * D - 8.0 * overhead, 0.0)
    return Hv, X, V, header, sections, budget, timer


def v1_config(cfg: dict, added: dict) -> dict:
    """A v1-mode config as older files hold it: the parameters the rd layouts added (``added``:
    name -> default) are left out where they sit at their defaults."""
    return {k: v for k, v in cfg.items() if not (k in added and v == added[k])}
