"""Baseline codecs for honest comparisons with CEOB at equal bytes: clustered PCA
(:class:`CPCACodec`), per-texel spherical harmonics (:class:`SHCodec`) and a learned sparse
dictionary (:class:`KSVDCodec`). Each is a registered :class:`slfcl.codecs.Codec` writing the
same ``.slfc`` container, so ``slfcl.decode`` reads their files once this package is imported;
each decodes with its own OpenCL kernel (cl_kernels/cpca.cl, sh.cl, ksvd.cl).

Every codec declares ``rate_knob = (parameter, lo, hi, scale, decreasing)``: the continuous
parameter :mod:`slfcl.rate` searches to hit a file size (``decreasing``: larger values give
smaller files).
"""
from __future__ import annotations

import hashlib
from collections import OrderedDict

import numpy as np

_CACHE: OrderedDict = OrderedDict()
_CACHE_SIZE = 4


def data_key(H: np.ndarray) -> str:
    """A digest of the valid radiance: learned state cached under it is reused by later encodes
    of the same data (the rate search re-encodes one SLF many times with one knob changed)."""
    h = hashlib.blake2b(digest_size=16)
    h.update(repr((H.shape, H.dtype.str)).encode())
    h.update(np.ascontiguousarray(H).view(np.uint8).reshape(-1).data)
    return h.hexdigest()


def cached(key, compute):
    """compute() once per key (a small LRU); results must be treated as read-only."""
    if key in _CACHE:
        _CACHE.move_to_end(key)
        return _CACHE[key]
    value = compute()
    _CACHE[key] = value
    while len(_CACHE) > _CACHE_SIZE:
        _CACHE.popitem(last=False)
    return value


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


from .cpca import CPCACodec  # noqa: E402
from .ksvd import KSVDCodec  # noqa: E402
from .sh import SHCodec  # noqa: E402

__all__ = ["CPCACodec", "SHCodec", "KSVDCodec"]
