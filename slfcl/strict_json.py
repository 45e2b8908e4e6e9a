"""JSON as slfcl writes and reads it: only values that come back equal to themselves, and a
reader that refuses what the writer never emits (a key given twice, NaN / Infinity, a number that
overflows a float, like 1e999). Errors are ValueError / TypeError saying what and where; each
caller names its file (:mod:`slfcl.container`, :mod:`slfcl.inputs`)."""
from __future__ import annotations

import json
import math

import numpy as np


def check_safe(value, path: str, max_depth: int, depth: int = 0) -> None:
    """``value`` holds only what JSON gives back equal: None, bool, str, int, finite floats, lists
    and dicts with str keys, nested at most ``max_depth`` levels; ``path`` names it in errors."""
    if depth > max_depth:
        raise ValueError(f"header nests deeper than {max_depth} levels at {path}")
    if value is None or isinstance(value, (bool, str, int)):
        return
    if isinstance(value, float):
        if not math.isfinite(value):
            raise ValueError(f"header value {path} = {value!r} is not finite (JSON has no NaN/Inf)")
        return
    if isinstance(value, list):
        for i, v in enumerate(value):
            check_safe(v, f"{path}[{i}]", max_depth, depth + 1)
        return
    if isinstance(value, dict):
        for k, v in value.items():
            if not isinstance(k, str):
                raise TypeError(f"header key {k!r} in {path} is {type(k).__name__}; JSON keys are strings")
            check_safe(v, f"{path}[{k!r}]", max_depth, depth + 1)
        return
    hint = " (JSON has no tuples: use a list)" if isinstance(value, tuple) else \
        " (convert numpy scalars with int()/float())" if isinstance(value, np.generic) else ""
    raise TypeError(f"header value {path} is {type(value).__name__}, not JSON-safe{hint}")


def unique_keys(pairs) -> dict:
    """``json.loads``' object_pairs_hook: the object's pairs as a dict, ValueError for a key given
    twice (json itself keeps the last)."""
    out = {}
    for k, v in pairs:
        if k in out:
            raise ValueError(f"key {k!r} appears twice")
        out[k] = v
    return out


def finite(s: str) -> float:
    """``json.loads``' parse_float and parse_constant: the number as a float, ValueError for NaN,
    Infinity and numbers beyond float range."""
    v = float(s)
    if not math.isfinite(v):
        raise ValueError(f"non-finite number {s[:20]!r}")
    return v


def loads(text: str):
    """``json.loads`` with the hooks above: ValueError (json's own errors included) or
    RecursionError (nesting deeper than the parser recurses) for anything else."""
    return json.loads(text, object_pairs_hook=unique_keys, parse_float=finite, parse_constant=finite)
