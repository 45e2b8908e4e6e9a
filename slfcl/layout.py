"""The file layout and input checks every codec shares: the texel geometry as header fields and
sections (:func:`geometry_parts` / :func:`geometry_from`), checked section reads, the decoded SLF
(:func:`assemble`), parameter checks, the encoder's input (:func:`as_slf`) and stage timing.
"""
from __future__ import annotations

import time

import numpy as np

from ._version import __version__
from .container import FormatError
from .hemisphere import MAPPINGS
from .slf import SurfaceLightField


def as_slf(slf) -> SurfaceLightField:
    """The input of every encoder, validated now (before any work): a SurfaceLightField (checked
    again, its arrays may have changed since it was made) or a radiance array."""
    if isinstance(slf, SurfaceLightField):
        return slf.validate()
    if isinstance(slf, np.ndarray):
        return SurfaceLightField(slf)
    raise TypeError(f"expected a SurfaceLightField or a (N, m1, m2, C) float32 array, got {type(slf).__name__}")



# The geometry every codec stores the same way -------------------------------------------------

def geometry_parts(slf: SurfaceLightField) -> tuple[dict, dict]:
    """Header fields and sections for the texel layout: the mask (bit-packed) only if some texel
    is invalid, the texel coordinates only if they are not the atlas in row-major order."""
    return geometry_of(slf.radiance.shape, slf.mask, slf.texels, slf.atlas_shape, slf.mapping, slf.name)


def geometry_of(shape, mask, texels, atlas_shape, mapping, name) -> tuple[dict, dict]:
    """:func:`geometry_parts` of an SLF given by its parts (a chunked one: radiance not read)."""
    n, m1, m2, c = shape
    header = {"n_texels": n, "m1": m1, "m2": m2, "channels": c, "mapping": mapping,
              "atlas_shape": list(atlas_shape), "name": name, "slfcl_version": __version__}
    sections = {}
    if not mask.all():
        sections["mask"] = np.packbits(mask)
    rows, cols = atlas_shape
    default = rows * cols == n and np.array_equal(texels, np.stack(np.divmod(np.arange(n), cols), axis=1))
    if not default:
        sections["texels"] = texels[mask].astype(np.int32)
    return header, sections


def _need(header: dict, key: str, kind, lo=None, hi=None):
    v = header.get(key)
    if not isinstance(v, kind) or isinstance(v, bool) or (lo is not None and v < lo) or (hi is not None and v > hi):
        raise FormatError(f"header field {key!r} = {v!r} is missing or out of range")
    return v


def section(sections: dict, name: str, dtype, shape) -> np.ndarray:
    """The named section, checked for dtype and shape (a -1 in shape matches any length)."""
    a = sections.get(name)
    if a is None:
        raise FormatError(f"section {name!r} is missing")
    if a.dtype != np.dtype(dtype) or a.ndim != len(shape) or any(s not in (-1, t) for s, t in zip(shape, a.shape)):
        raise FormatError(f"section {name!r} is {a.dtype} {a.shape}, expected {np.dtype(dtype)} {tuple(shape)}")
    return a


# What a decoder may allocate on a file's word: an all-invalid SLF compresses to almost nothing
# (its mask is zeros), yet decodes to n_texels full HRDFs. Raise it to decode larger light fields.
MAX_DECODED_BYTES = 16 << 30


def check_decoded_size(n: int, m1: int, m2: int, c: int, atlas: list) -> None:
    """FormatError before anything is allocated when the SLF a header declares (float32 radiance
    of every texel, int32 texel coordinates, the atlas image a renderer builds) exceeds
    :data:`MAX_DECODED_BYTES`, read at call time (``slfcl.layout.MAX_DECODED_BYTES = ...``)."""
    need = n * m1 * m2 * c * 4 + n * 8 + int(atlas[0]) * int(atlas[1]) * 4
    if need > MAX_DECODED_BYTES:
        raise FormatError(f"header declares {n} texels of {m1}x{m2}x{c} on a {atlas[0]}x{atlas[1]} atlas: "
                          f"{need / 2 ** 30:.3g} GiB decoded, above the limit of {MAX_DECODED_BYTES / 2 ** 30:.3g} GiB "
                          "(slfcl.layout.MAX_DECODED_BYTES; raise it to decode larger light fields)")


def geometry_from(header: dict, sections: dict, per_texel: str | None = None) -> dict:
    """Checked keyword arguments of SurfaceLightField (all but radiance) from a file.

    ``per_texel`` names a section with one entry per valid texel: without a mask its length must
    be n_texels, checked before anything of that size is made (a damaged n_texels then cannot
    make the reader allocate more than the file's own sections hold)."""
    n = _need(header, "n_texels", int, 1, 1 << 34)
    m1 = _need(header, "m1", int, 1, 65535)
    m2 = _need(header, "m2", int, 1, 65535)
    c = _need(header, "channels", int, 1, 3)
    if c not in (1, 3) or m1 * m2 > 65536:
        raise FormatError(f"unsupported HRDF shape {m1}x{m2}x{c}")
    atlas = header.get("atlas_shape")
    if not (isinstance(atlas, list) and len(atlas) == 2 and all(isinstance(a, int) and 1 <= a <= 1 << 24 for a in atlas)):
        raise FormatError(f"header field 'atlas_shape' = {atlas!r} is invalid")
    check_decoded_size(n, m1, m2, c, atlas)
    if "mask" in sections:
        packed = section(sections, "mask", np.uint8, ((n + 7) // 8,))
        mask = np.unpackbits(packed, count=n).astype(bool)
    else:
        if per_texel is not None:
            a = sections.get(per_texel)
            if a is None or a.ndim < 1 or a.shape[0] != n:
                raise FormatError(f"section {per_texel!r} is {None if a is None else a.shape}, "
                                  f"expected one entry per texel ({n})")
        mask = np.ones(n, bool)
    nv = int(mask.sum())
    if "texels" in sections:
        tv = section(sections, "texels", np.int32, (nv, 2))
        if np.any(tv < 0) or np.any(tv >= np.array(atlas)):
            raise FormatError("section 'texels' has coordinates outside the atlas")
        texels = np.zeros((n, 2), np.int32)
        texels[mask] = tv
    else:
        if atlas[0] * atlas[1] != n:
            raise FormatError(f"atlas {atlas} does not hold the {n} texels and no texel section is present")
        texels = None
    mapping = header.get("mapping")
    name = header.get("name", "")
    if not isinstance(mapping, str) or not isinstance(name, str):
        raise FormatError("header fields 'mapping'/'name' must be strings")
    return {"shape": (n, m1, m2, c), "mask": mask, "texels": texels, "atlas_shape": tuple(atlas),
            "mapping": mapping, "name": name}


def assemble(geometry: dict, valid_radiance: np.ndarray) -> SurfaceLightField:
    """The decoded SLF: valid texels' radiance clamped at 0 (lossy codes undershoot a little),
    invalid texels zero; a decode that is not finite means a damaged file."""
    if not np.all(np.isfinite(valid_radiance)):
        raise FormatError("decoded radiance is not finite: the coefficients are damaged")
    radiance = np.zeros(geometry["shape"], np.float32)
    radiance[geometry["mask"]] = np.maximum(valid_radiance, 0.0)
    try:
        return SurfaceLightField(radiance, geometry["texels"], geometry["atlas_shape"], geometry["mask"],
                                 geometry["mapping"], geometry["name"])
    except ValueError as e:
        raise FormatError(f"decoded light field is invalid: {e}") from None


# A shader sums, per pixel, 2x2 texels x 2x2 direction cells with weights summing to 1: a file
# whose per-texel bound on |radiance| stays below this shades finite pixels (margin for rounding).
SHADE_MAX = float(np.finfo(np.float32).max) / 16


def check_shadeable(geometry: dict, bound: np.ndarray) -> None:
    """A codec's shading tables refuse what its decoder refuses (FormatError): an unknown
    hemisphere mapping (the decoded SLF would be invalid), and texels whose radiance bound
    ``bound`` (per valid texel, from the file's tables) could leave float32 (the decode would not
    be finite)."""
    if geometry["mapping"] not in MAPPINGS:
        raise FormatError(f"header field 'mapping' = {geometry['mapping']!r} is not one of {MAPPINGS}")
    bad = ~(np.asarray(bound, np.float64) <= SHADE_MAX)          # NaN counts as bad
    if bad.any():
        i = int(np.argmax(bad))
        raise FormatError(f"valid texel {i} could shade to {float(bound[i]):.3g}, beyond float32's range: "
                          "the coefficients are damaged")


def check_choice(name, value, choices):
    if value not in choices:
        raise ValueError(f"{name} must be one of {', '.join(map(repr, choices))}, got {value!r}")


def check_number(name, value, lo=None, hi=None, integer=False, lo_open=False):
    ok = isinstance(value, (int, np.integer)) if integer else isinstance(value, (int, float, np.integer, np.floating))
    # float(): a Python int beyond int64 is no ufunc input (TypeError) and may overflow a float.
    if not ok or isinstance(value, bool) or not np.isfinite(float(value) if abs(value) < 1e300 else np.inf) \
            or (lo is not None and (value <= lo if lo_open else value < lo)) or (hi is not None and value > hi):
        rng = f"{'(' if lo_open else '['}{lo if lo is not None else '-inf'}, {hi if hi is not None else 'inf'}]"
        raise ValueError(f"{name} must be {'an integer' if integer else 'a number'} in {rng}, got {value!r}")


class Timer:
    """Wall-clock seconds per named stage (for stats_ and the report)."""

    def __init__(self):
        self.seconds: dict[str, float] = {}
        self._t = time.perf_counter()

    def lap(self, name):
        now = time.perf_counter()
        self.seconds[name] = self.seconds.get(name, 0.0) + now - self._t
        self._t = now
