"""Quantisation of EOB's values and bases, and the error budget they share with the dropped
coefficients.

The tolerance promises an error; :class:`Budget` splits it into three shares: the bases'
rounding (quantised bases only), the values' quantisation noise, and the coefficients the
allocation drops (the rest). Values are quantised uniformly per HRDF in an opponent colour space
(:func:`quantise`) with the step that spends that HRDF's noise share; bases are quantised to the
step their share allows (:func:`prepare_bases`).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

THRESHOLDS = ("relative", "absolute")
QUANT_SHARE = 0.25   # share of the error budget for the values' quantisation noise
BASIS_SHARE = 0.05   # share for the bases' rounding (quantised bases only)


@dataclass(frozen=True)
class Budget:
    """Shares of the tolerance's error: ``basis`` (bases' rounding), ``quant`` (values'
    quantisation noise) and ``drop`` (the dropped coefficients: what is left)."""
    basis: float = 0.0
    quant: float = QUANT_SHARE

    @classmethod
    def for_bases(cls, basis_dtype: str) -> "Budget":
        """The budget of bases stored as ``basis_dtype``: "auto" quantises them (a share),
        float16/float32 take none."""
        return cls(BASIS_SHARE if basis_dtype == "auto" else 0.0)

    @property
    def drop(self) -> float:
        return 1.0 - self.quant - self.basis

    @property
    def floor_drop(self) -> float:
        """Share of a noise floor the dropped coefficients take (the values' rounding the rest)."""
        return 1.0 - self.quant


def thresholds2(hrdf: np.ndarray, tolerance: float, mode: str = "relative") -> np.ndarray:
    """Allowed squared residual per HRDF: relative: (tol |H_i|)^2; absolute: tol^2 (|.| the
    Frobenius norm over directions and channels)."""
    if mode == "relative":
        return tolerance ** 2 * np.sum(np.asarray(hrdf, np.float64) ** 2, axis=(1, 2, 3))
    if mode == "absolute":
        return np.full(len(hrdf), float(tolerance) ** 2)
    raise ValueError(f"threshold must be one of {THRESHOLDS}, got {mode!r}")


# Orthonormal colour transform (luminance + two opponent axes): R, G, B of one coefficient are
# strongly correlated, so the opponent values are small and cost few bits; being orthonormal it
# leaves the error energy, hence the tolerance's promise, unchanged.
OPPONENT = np.array([[1, 1, 1], [1, 0, -1], [1, -2, 1]], np.float64) / np.sqrt([[3], [2], [6]])
DEAD_ZONE = 0.0        # values within 0.5 + DEAD_ZONE of a step round toward zero (0: nearest)
STEP_DENOM = 8          # steps are 2^(e / 8): an exponent e per HRDF, steps at most 9 % off target
INT_MAX = 32767


def quantise(val: np.ndarray, offset: np.ndarray, noise2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Uniform scalar quantisation of each HRDF's coefficients with the step that spends its
    allowed noise energy ``noise2`` (expected error Delta^2 / 12 per value), in the opponent colour
    space. Returns (int16 values (total, C), int16 step exponent e per HRDF, Delta = 2^(e/8)).

    A step never gets so small that a value leaves int16: then the precision is 15 bits relative
    to the HRDF's largest coefficient (the lossless limit, tolerance 0)."""
    n = offset.size - 1
    cnt = np.diff(offset)
    nc = val.shape[1] if val.ndim == 2 else 1
    w = val @ OPPONENT.T if nc == 3 else np.asarray(val, np.float64)
    owner = np.repeat(np.arange(n), cnt)
    peak = np.zeros(n)
    if w.size:
        np.maximum.at(peak, owner, np.abs(w).max(axis=1))
    live = peak > 0
    want = np.sqrt(12.0 * np.maximum(noise2, 0.0) / np.maximum(cnt * nc, 1))
    e = np.zeros(n, np.int64)
    with np.errstate(divide="ignore"):
        e_want = np.floor(STEP_DENOM * np.log2(want))
        e_min = np.ceil(STEP_DENOM * np.log2(peak / INT_MAX))
    e[live] = np.maximum(np.where(want[live] > 0, e_want[live], -np.inf), e_min[live])
    if np.any(np.abs(e) > INT_MAX):
        raise ValueError("coefficient magnitudes beyond 2^4096 cannot be stored")
    # The step above spends the budget on average (Delta^2 / 12); rounding can make more. Where
    # it did, take the next finer step until the noise really made is within the budget (or the
    # step is the finest int16 allows), so the tolerance is a bound per HRDF, not an average.
    todo = live.copy()
    q = np.zeros(w.shape)
    for _ in range(1 + 2 * INT_MAX):
        rows = todo[owner]
        step = np.exp2(e / STEP_DENOM)
        x = w[rows] / step[owner[rows]][:, None]
        q[rows] = np.rint(x) if DEAD_ZONE == 0 else np.sign(x) * np.floor(np.abs(x) + (0.5 - DEAD_ZONE))
        noise = np.bincount(owner[rows], np.sum((q[rows] * step[owner[rows]][:, None] - w[rows]) ** 2, axis=1),
                            minlength=n)
        todo = todo & (noise > noise2) & (e > e_min)
        if not todo.any():
            break
        e[todo] -= 1
    return q.astype(np.int16), e.astype(np.int16)


def step_exponent_max(channels: int) -> int:
    """The largest step exponent e whose every int16 value q * 2^(e/8), taken back from the
    opponent colour space (|rows| sum to at most 1.69), is a finite float32 (897 for C = 3)."""
    gain = float(np.abs(OPPONENT).sum(axis=0).max()) if channels == 3 else 1.0
    return int(np.floor(STEP_DENOM * np.log2(float(np.finfo(np.float32).max) / ((INT_MAX + 1) * gain))))


def dequantise(q: np.ndarray, exponent: np.ndarray, offset: np.ndarray) -> np.ndarray:
    owner = np.repeat(np.arange(exponent.size), np.diff(offset))
    w = q.astype(np.float64) * np.exp2(exponent.astype(np.float64) / STEP_DENOM)[owner][:, None]
    return (w @ OPPONENT if q.shape[1] == 3 else w).astype(np.float32)


# Exemplar bases at the precision the tolerance needs ------------------------------------------
#
# Entries of an orthonormal basis lie in [-1, 1]. Rounding them to a step Delta adds about
# (m1 + m2) Delta^2 / 12 |H|^2 to the error of an HRDF coded with the pair (each of the m1 + m2
# rows of U and V perturbs every coefficient's contribution), so a step from the error budget
# keeps that share of the promise; the small integers then cost a few bits each after the
# container's zstd instead of float16's 16.
BASIS_E_MIN = -119       # finest basis step 2^(-119/8): |q| <= 30048 fits int16


def basis_exponent(rel2: float, m1: int, m2: int) -> int:
    """The step exponent e (Delta = 2^(e/8)) whose rounding noise, relative to |H|^2, is at most
    ``rel2``; the finest int16 allows for a zero budget."""
    if not rel2 > 0:
        return BASIS_E_MIN
    delta = np.sqrt(12.0 * rel2 / (m1 + m2))
    return int(np.clip(np.floor(STEP_DENOM * np.log2(delta)), BASIS_E_MIN, 0))


def quantise_bases(B: np.ndarray, exponent: np.ndarray) -> np.ndarray:
    """int16 (E, m, m) B / 2^(e_a / 8), one exponent per basis."""
    step = np.exp2(np.asarray(exponent, np.float64) / STEP_DENOM)[:, None, None]
    return np.rint(np.asarray(B, np.float64) / step).astype(np.int16)


def dequantise_bases(q: np.ndarray, exponent: np.ndarray) -> np.ndarray:
    """float32 (E, m, m) bases from their integers and step exponents."""
    step = np.exp2(np.asarray(exponent, np.float64) / STEP_DENOM)[:, None, None]
    return (q.astype(np.float64) * step).astype(np.float32)



def basis_step_exponent(basis_dtype, tolerance, allocation, max_energy, m1, m2):
    """The bases' step exponent at ``tolerance`` ("auto": the basis share of its error budget;
    "absolute": relative to the largest HRDF energy), None for float16/float32 bases. Tolerances
    with the same exponent give the same bases."""
    if basis_dtype != "auto":
        return None
    rel2 = Budget.for_bases(basis_dtype).basis * float(tolerance) ** 2
    if allocation == "absolute":
        rel2 /= max(max_energy, 1e-300)
    return basis_exponent(rel2, m1, m2)


def prepare_bases(Us, Vs, shared, m1, m2, basis_dtype, tolerance, allocation, max_energy):
    """The exemplar pairs at the precision the file stores them (the coder projects with exactly
    these values): "auto" integers at the step the budget's basis share allows ("absolute":
    relative to the largest HRDF energy ``max_energy``), or float16/float32; the shared DCT pair
    in float32, as the decoder computes it. -> (U, V float32, step exponents or None, Budget)."""
    from .train import dct_basis
    E = len(Us)
    budget = Budget.for_bases(basis_dtype)
    if basis_dtype == "auto":
        basis_exp = np.full(E, basis_step_exponent(basis_dtype, tolerance, allocation, max_energy, m1, m2), np.int16)
        U = dequantise_bases(quantise_bases(np.array(Us), basis_exp), basis_exp)
        V = dequantise_bases(quantise_bases(np.array(Vs), basis_exp), basis_exp)
    else:
        store = np.float16 if basis_dtype == "float16" else np.float32
        U = np.array(Us).astype(store).astype(np.float32)
        V = np.array(Vs).astype(store).astype(np.float32)
        basis_exp = None
    # The shared DCT pair is not stored: the decoder computes it, in float32 as here.
    U[shared] = dct_basis(m1).astype(np.float32)
    V[shared] = dct_basis(m2).astype(np.float32)
    return U, V, basis_exp, budget
