"""Greedy coding of HRDFs with their cluster's exemplars, and value quantisation.

Per HRDF, per exemplar of its cluster, project.cl keeps the largest coefficients until the
residual |H - H^| is under the threshold; the exemplar needing the fewest wins (ties: least
error). Counts vary per HRDF: an all-zero HRDF costs none, an unreachable threshold caps at
m1 * m2 (lossless up to the value precision).

Values are quantised uniformly per HRDF (see :func:`quantise`): the tolerance's error budget is
split between the dropped coefficients and the quantisation noise, so the step follows the error
the user allowed, and the integers are small enough for the entropy coder to pack them tight.
:func:`code_and_quantise` does both steps under one budget (what the EOB codec stores).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import kernels

THRESHOLDS = ("relative", "absolute")
QUANT_SHARE = 0.25   # share of the error budget kept for quantisation noise (tools/bench_codec.py)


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


def greedy_code(hrdf, labels, U, V, cluster_exemplars, thr2, runtime=None) -> Codes:
    """Code every HRDF with the exemplars of its cluster. ``cluster_exemplars[c]`` lists the
    global exemplar indices of cluster c (into U, V)."""
    hrdf = np.ascontiguousarray(hrdf, np.float32)
    n, m1, m2, nc = hrdf.shape
    kmax = m1 * m2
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


def code_and_quantise(hrdf, labels, U, V, cluster_exemplars, tolerance, threshold="relative",
                      runtime=None) -> tuple[Codes, np.ndarray, np.ndarray]:
    """Greedy codes of every HRDF and their quantised values, both within one error budget per
    HRDF (:func:`thresholds2` of ``tolerance``). Returns (codes, int16 values, int16 step
    exponents), as :func:`greedy_code` and :func:`quantise`.

    The budget: (1 - QUANT_SHARE) for dropped coefficients, the rest (at least QUANT_SHARE) for
    quantisation noise; an HRDF the empty code already fits (tolerance >= 1) stores nothing (an
    infinite drop budget), instead of coefficients it does not need."""
    energy = np.sum(np.asarray(hrdf, np.float64) ** 2, axis=(1, 2, 3))
    thr2 = thresholds2(hrdf, tolerance, threshold)
    drop2 = np.where(energy <= thr2, np.inf, (1 - QUANT_SHARE) * thr2)
    codes = greedy_code(hrdf, labels, U, V, cluster_exemplars, drop2, runtime=runtime)
    qval, step = quantise(codes.val, codes.offset, np.maximum(thr2 - codes.residual, 0.0))
    return codes, qval, step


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


# Zigzag (0, -1, 1, -2, ... -> 0, 1, 2, 3, ...): small magnitudes of either sign become small
# unsigned integers, so the high byte plane is almost all zeros and the low one carries no sign
# flips; with the values stored channel by channel (planar) zstd-shuffle packs them 24 % tighter
# than interleaved int16 (glossy_slf 64x64 at 38 dB: 156 KB instead of 206 KB).

def zigzag(q: np.ndarray) -> np.ndarray:
    q = np.asarray(q, np.int32)
    return ((q << 1) ^ (q >> 31)).astype(np.uint16)


def unzigzag(z: np.ndarray) -> np.ndarray:
    z = np.asarray(z, np.int32)
    return ((z >> 1) ^ -(z & 1)).astype(np.int16)


# Position-major coefficients (the default layout) ------------------------------------------------
#
# Stored texel by texel, the values of one HRDF follow each other: a mix of every position's
# magnitudes, which zstd's per-block statistics see as one wide distribution. Stored position by
# position instead (all texels' coefficient at position j, then j + 1, ...), texels grouped by
# exemplar within a position, neighbouring texels' values at the same position follow each other:
# their differences are small, and the positions each texel keeps become one bit-plane per position.
# Measured (tools/bench_codec.py --snr 38, 16 384 HRDFs): values 549 -> 264 kB, indices 70 -> 43 kB.

def exemplar_rank(exemplar: np.ndarray) -> np.ndarray:
    """(nv,) int64: each texel's place when the texels are ordered by exemplar (stable: by texel
    within an exemplar)."""
    order = np.argsort(np.asarray(exemplar), kind="stable")
    rank = np.empty(order.size, np.int64)
    rank[order] = np.arange(order.size)
    return rank


def pack_map(idx: np.ndarray, owner: np.ndarray, rank: np.ndarray, mm: int) -> np.ndarray:
    """uint8 (mm, ceil(nv / 8)): row j holds, bit-packed (np.packbits order: the first texel in the
    high bit), one bit per texel in exemplar order (``rank``), set where the texel keeps position j."""
    nv = rank.size
    out = np.zeros((mm, (nv + 7) // 8), np.uint8)
    r = rank[np.asarray(owner, np.int64)]
    np.bitwise_or.at(out, (np.asarray(idx, np.int64), r >> 3), (128 >> (r & 7)).astype(np.uint8))
    return out


def stream_order(idx: np.ndarray, owner: np.ndarray, rank: np.ndarray) -> np.ndarray:
    """Permutation of the coefficients (texel-major) into the stream: position, then exemplar
    order (``rank`` of the owner)."""
    return np.lexsort((rank[np.asarray(owner, np.int64)], np.asarray(idx, np.int64)))


def delta_runs(q: np.ndarray, new_run: np.ndarray) -> np.ndarray:
    """uint16 zigzag of each value minus the one before it in its run (the first of a run as it
    is), along the last axis, with int16 wrap-around: exact for every int16."""
    x = np.asarray(q, np.int32)
    d = x.copy()
    d[..., 1:] -= np.where(new_run[1:], 0, x[..., :-1])
    return zigzag(d.astype(np.int16))


def undelta_runs(z: np.ndarray, new_run: np.ndarray) -> np.ndarray:
    """int16 values back from :func:`delta_runs` (a cumulative sum within runs, mod 2^16)."""
    d = unzigzag(z).astype(np.int64)
    cs = np.cumsum(d, axis=-1)
    if cs.shape[-1] == 0:
        return cs.astype(np.int16)
    start = np.maximum.accumulate(np.where(new_run, np.arange(new_run.size), 0))
    return (cs - cs[..., start] + d[..., start]).astype(np.int16)


def _entropy_bits(z: np.ndarray, seg: np.ndarray, n_seg: int) -> np.ndarray:
    """(rows, n_seg) order-0 entropy in bits of each row's values within each segment."""
    out = np.zeros((z.shape[0], n_seg))
    for r in range(z.shape[0]):
        key, cnt = np.unique(seg * 65536 + z[r].astype(np.int64), return_counts=True)
        owner = key >> 16
        size = np.bincount(owner, cnt, minlength=n_seg)
        out[r] = np.bincount(owner, cnt * np.log2(size[owner] / cnt), minlength=n_seg)
    return out


def choose_deltas(q: np.ndarray, new_run: np.ndarray, seg: np.ndarray, n_seg: int) -> tuple[np.ndarray, np.ndarray]:
    """Per row (channel) and segment (position) of the stream, the run deltas where their order-0
    entropy is lower than that of the values themselves (smooth neighbours: deltas are small;
    noise: a difference of two noisy values is noisier than either). -> (uint8 (rows, n_seg) flags,
    the uint16 stream)."""
    raw, dz = zigzag(q), delta_runs(q, new_run)
    flags = (_entropy_bits(dz, seg, n_seg) < _entropy_bits(raw, seg, n_seg)).astype(np.uint8)
    return flags, np.where(flags[:, seg].astype(bool), dz, raw)


def pack_coefficients(idx, qval, count, exemplar, mm):
    """-> (``coef_map`` uint8 (mm, ceil(nv / 8)), ``coef_delta`` uint8 (C, mm), ``coef_dz`` uint16
    (C, total)) of texel-major coefficients: positions as bit-planes (:func:`pack_map`); values
    channel-planar in stream order (:func:`stream_order`), zigzag-coded, in the (channel, position)
    streams ``coef_delta`` flags each minus the previous one of the same position and exemplar
    (:func:`delta_runs`, :func:`choose_deltas`)."""
    count = np.asarray(count, np.int64)
    owner = np.repeat(np.arange(count.size), count)
    rank = exemplar_rank(exemplar)
    o = stream_order(idx, owner, rank)
    pos, ex = np.asarray(idx, np.int64)[o], np.asarray(exemplar, np.int64)[owner[o]]
    new_run = np.ones(o.size, bool)
    new_run[1:] = (pos[1:] != pos[:-1]) | (ex[1:] != ex[:-1])
    q = np.asarray(qval, np.int16)
    q = q.reshape(o.size, q.shape[-1] if q.ndim == 2 else 1)
    flags, dz = choose_deltas(q[o].T, new_run, pos, mm)
    return pack_map(idx, owner, rank, mm), flags, np.ascontiguousarray(dz)


def map_positions(bitmap, exemplar) -> tuple[np.ndarray, np.ndarray]:
    """(position, texel) of every coefficient a ``coef_map`` holds, in stream order."""
    bits = np.unpackbits(bitmap, axis=1, count=len(exemplar))
    pos, r = np.nonzero(bits)                       # position-major, exemplar order within: the stream
    return pos, np.argsort(np.asarray(exemplar), kind="stable")[r]


def unpack_values(pos, texel, flags, dz, exemplar):
    """Texel-major (idx uint16 (total,), values int16 (total, C)) from :func:`map_positions` and
    the value stream."""
    ex = np.asarray(exemplar, np.int64)[texel]
    new_run = np.ones(pos.size, bool)
    new_run[1:] = (pos[1:] != pos[:-1]) | (ex[1:] != ex[:-1])
    x = np.where(np.asarray(flags, bool)[:, pos], undelta_runs(dz, new_run), unzigzag(dz))   # (C, total), stream order
    back = np.lexsort((pos, texel))                 # texel-major, positions increasing
    return pos[back].astype(np.uint16), np.ascontiguousarray(x[:, back].T)


def unpack_coefficients(bitmap, flags, dz, exemplar):
    """Texel-major (count (nv,), idx uint16 (total,), values int16 (total, C)) back from
    :func:`pack_coefficients` (shapes, flags and counts checked by the caller: slfcl.rd.read_coefficients)."""
    pos, texel = map_positions(bitmap, exemplar)
    return (np.bincount(texel, minlength=len(exemplar)),) + unpack_values(pos, texel, flags, dz, exemplar)
