"""A small cache of learned state (clusters, dictionaries, trained exemplars) keyed by a digest
of the data and the learning parameters: the rate search re-encodes one SLF many times with only
the rate knob changed, and must not learn again each time. ``clear()`` before timing a cold encode.
"""
from __future__ import annotations

import hashlib
from collections import OrderedDict

import numpy as np

_CACHE: OrderedDict = OrderedDict()
_CACHE_SIZE = 4


def data_key(H: np.ndarray) -> str:
    """A digest of an array's shape, dtype and bytes."""
    h = hashlib.blake2b(digest_size=16)
    h.update(repr((H.shape, H.dtype.str)).encode())
    h.update(np.ascontiguousarray(H).view(np.uint8).reshape(-1).data)
    return h.hexdigest()


def cached(key, compute) -> tuple[object, bool]:
    """(compute() once per key, whether it came from the cache): a small LRU; values must be
    treated as read-only."""
    if key in _CACHE:
        _CACHE.move_to_end(key)
        return _CACHE[key], True
    value = compute()
    _CACHE[key] = value
    while len(_CACHE) > _CACHE_SIZE:
        _CACHE.popitem(last=False)
    return value, False


def peek(key):
    """The value cached under ``key`` (now the most recent), or None: nothing is computed."""
    if key not in _CACHE:
        return None
    _CACHE.move_to_end(key)
    return _CACHE[key]


def clear() -> None:
    _CACHE.clear()
