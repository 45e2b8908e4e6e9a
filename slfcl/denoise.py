"""Denoising of captured surface light fields with Intel Open Image Denoise (its ``RTLightmap``
filter, made for HDR lightmaps), before encoding.

Each direction cell (i, j) of an SLF is an HDR lightmap over the object's atlas: the image of
radiance[:, i, j, :] laid out at the texels' (row, col). :func:`denoise_slf` filters every such
slice and puts the result back on the texels:

1. atlas texels off the charts are filled with the value of the nearest valid texel (an
   edge-preserving dilation, computed once for all slices), so the filter sees no black border
   around each chart: otherwise the empty atlas space bleeds into the charts and darkens their
   edges; after filtering, only the valid texels are kept (invalid ones stay zero);
2. each slice is denoised (a single-channel SLF goes through as grey RGB and comes back as the
   mean of the three channels);
3. optionally (``clamp_sigma=k``, needs the SLF's ``variance``) each value moves at most k standard
   errors of its Monte-Carlo mean away from the captured one: a denoiser that erases a real
   feature (a highlight smaller than its filter) is pulled back to what the capture supports;
4. negative outputs are clipped to zero (radiance is non-negative; the filter may undershoot).

``clamp_sigma`` is off by default: it lowered the SNR of the built-in scenes' captures and helps
only where the filter erases sharp glossy lobes (docs/baselines.md has the figures).

HDR is kept: values are filtered in linear units, no tone map, no clipping at 1. The result has
the input's texels, mask, mapping and meta (with a ``denoise`` entry); no variance (the old one
described the noisy input).

``pyoidn`` is optional: ``import slfcl`` never needs it; calling :func:`denoise_slf` without it
raises a RuntimeError naming ``pip install slfcl[denoise]``. Neighbouring charts that touch in the
atlas can still exchange a little radiance across their common border (the filter knows texels,
not charts); leave a gutter between charts where that matters.
"""
from __future__ import annotations

import numpy as np

from .slf import SurfaceLightField

QUALITIES = ("high", "balanced", "fast")


def _pyoidn():
    try:
        import pyoidn
    except ImportError as e:
        raise RuntimeError("denoising needs Intel Open Image Denoise for Python: pip install slfcl[denoise] "
                           "(or pip install pyoidn)") from e
    return pyoidn


def fill_indices(slf: SurfaceLightField) -> tuple[np.ndarray, np.ndarray]:
    """(atlas image of HRDF indices with every off-chart texel given its nearest valid texel's
    index, (rows, cols) bool of the valid atlas texels). ValueError if two valid texels share
    one atlas position (the slices would be ambiguous)."""
    from scipy import ndimage
    v = np.flatnonzero(slf.mask)
    if v.size == 0:
        raise ValueError(f"{slf!r} has no valid texel to denoise")
    pos = slf.texels[v, 0].astype(np.int64) * slf.atlas_shape[1] + slf.texels[v, 1]
    uniq, first, counts = np.unique(pos, return_index=True, return_counts=True)
    if (counts > 1).any():
        k = int(np.argmax(counts > 1))
        dup = v[pos == uniq[k]]
        raise ValueError(f"valid texels {int(dup[0])} and {int(dup[1])} share atlas position "
                         f"{tuple(int(x) for x in slf.texels[dup[0]])}: an atlas slice needs one texel per position")
    idx = slf.atlas_index()
    on = idx >= 0
    if on.all():
        return idx, on
    # For every atlas texel, the coordinates of the nearest on-chart texel (Euclidean).
    near = ndimage.distance_transform_edt(~on, return_distances=False, return_indices=True)
    return idx[near[0], near[1]], on


def denoise_slf(slf: SurfaceLightField, quality: str = "high", clamp_sigma: float | None = None,
                progress: bool = True) -> SurfaceLightField:
    """The SLF with every direction slice of its atlas denoised by OIDN's RTLightmap filter
    (see the module for the steps).

    quality      "high" (default), "balanced" or "fast" (OIDN's quality / speed trade)
    clamp_sigma  None, or k > 0: keep each value within k standard errors (sqrt of the SLF's
                 ``variance``) of the captured one; ValueError if the SLF has no variance
    progress     a progress bar over the direction slices
    """
    if not isinstance(slf, SurfaceLightField):
        raise TypeError(f"denoise_slf takes a SurfaceLightField, got {type(slf).__name__}")
    slf.validate()
    if quality not in QUALITIES:
        raise ValueError(f"quality must be one of {', '.join(QUALITIES)}, got {quality!r}")
    if clamp_sigma is not None:
        if isinstance(clamp_sigma, bool) or not isinstance(clamp_sigma, (int, float, np.integer, np.floating)) \
                or not np.isfinite(clamp_sigma) or clamp_sigma <= 0:
            raise ValueError(f"clamp_sigma must be None or a number > 0, got {clamp_sigma!r}")
        if slf.variance is None:
            raise ValueError(f"clamp_sigma needs the SLF's per-cell variance, and {slf!r} has none "
                             "(capture records it; or pass clamp_sigma=None)")
    oidn = _pyoidn()
    from tqdm.auto import tqdm
    src, _ = fill_indices(slf)
    rows, cols = slf.atlas_shape
    n, m1, m2, c = slf.radiance.shape
    v = np.flatnonzero(slf.mask)
    tr, tc = slf.texels[v, 0], slf.texels[v, 1]
    rad = slf.radiance
    out = np.zeros_like(rad)
    cells = [(i, j) for i in range(m1) for j in range(m2)]
    for i, j in tqdm(cells, desc=f"denoise {slf.name or 'SLF'}", unit="slice", disable=None if progress else True):
        img = np.ascontiguousarray(rad[src, i, j, :], np.float32)        # (rows, cols, C), charts dilated
        if c == 1:
            img = np.repeat(img, 3, axis=-1)
        den = np.asarray(oidn.denoise(img, filter_type="RTLightmap", quality=quality), np.float32)
        if den.shape != (rows, cols, 3):
            raise RuntimeError(f"the denoiser returned shape {den.shape} for a {rows}x{cols} slice")
        den = den.mean(axis=-1, keepdims=True) if c == 1 else den
        out[v, i, j, :] = den[tr, tc]
    if not np.all(np.isfinite(out[v])):
        raise RuntimeError("the denoiser returned values that are not finite")
    if clamp_sigma is not None:
        sd = np.sqrt(slf.variance[v].astype(np.float64)) * float(clamp_sigma)
        x = rad[v].astype(np.float64)
        out[v] = np.clip(out[v], x - sd, x + sd).astype(np.float32)
    np.maximum(out, 0.0, out=out)
    res = slf.with_radiance(out)
    res.meta["denoise"] = {"filter": "oidn RTLightmap", "quality": quality,
                           "oidn": getattr(oidn, "__version__", "") or str(getattr(oidn, "version", "")),
                           "clamp_sigma": None if clamp_sigma is None else float(clamp_sigma)}
    return res
