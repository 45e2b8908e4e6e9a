"""The transfer function the codecs code in: y = (H + e)^g - e^g, a power law with a linear toe.

Why: a coder spends its bytes where the squared error of what it codes is largest. In linear
radiance that is the highlights, while a tone-mapped image shows errors in the mid-tones and
shadows (sRGB brightens them): at equal bytes, coding linear radiance leaves visible error in
the bulk of the image. A power law g < 1 compresses the highlights and expands the shadows, as a
display transfer does, so the coder's error goes where images see it. The default g = 1/3 is
the exponent of perceived lightness (CIE L* grows as the cube root of luminance); g = 1/2 would be
the variance-stabilising transform of Monte-Carlo (Poisson-like) noise, whose variance grows
with the radiance; either makes the noise in the coded domain far more uniform across cells than
in radiance, which is what EOB's noise support and the white-noise estimate (:mod:`slfcl.noise`)
assume. g = 1/3 measured at least as good as 1/2 on every scene probed (tools/bench_images.py;
docs/baselines.md has the figures).

The offset e = OFFSET_REL x the object's mean radiance keeps the slope finite at 0 (and the
variance's first-order transfer, var_y = var (dy/dH)^2, finite) and makes the transfer scale
free: an SLF scaled by any factor codes the same. Decoding takes y back with
H = (max(y, 0) + e^g)^(1/g) - e, clamped at 0. The renderer takes each texel's four direction
cells back before interpolating (cl_kernels/eob_shade.cl), so its pixels are the bilinear
interpolation of the decoded HRDFs, as for a linear file (interpolating y and taking the pixel
back would darken contrasty HRDFs: Jensen's inequality on a convex curve).
"""
from __future__ import annotations

import math

import numpy as np

GAMMA_MIN = 0.1
OFFSET_REL = 0.01


def check_gamma(gamma) -> float:
    if isinstance(gamma, bool) or not isinstance(gamma, (int, float, np.integer, np.floating)) \
            or not GAMMA_MIN <= gamma <= 1.0:      # a NaN fails the range too; no ufunc (a huge int)
        raise ValueError(f"gamma must be a number in [{GAMMA_MIN}, 1] (1: linear), got {gamma!r}")
    return float(gamma)


def offset_for(H: np.ndarray) -> float:
    """e for these HRDFs: OFFSET_REL x their mean radiance (1 for an all-black object)."""
    m = float(np.mean(np.asarray(H, np.float64))) if np.size(H) else 0.0
    return OFFSET_REL * m if m > 0 and np.isfinite(m) else 1.0


def forward(H, gamma: float, offset: float) -> np.ndarray:
    """y = (H + e)^g - e^g (float64; H >= 0)."""
    H = np.asarray(H, np.float64)
    if gamma == 1.0:
        return H.copy()
    # As e^g (exp(g log(1 + H/e)) - 1): no cancellation for H << e, exactly 0 at H = 0 (the
    # difference of two powers left a last-bit residue where vector and scalar powers differ).
    return np.maximum(offset ** gamma * np.expm1(gamma * np.log1p(H / offset)), 0.0)


def inverse(y, gamma: float, offset: float) -> np.ndarray:
    """H = (max(y, 0) + e^g)^(1/g) - e, at least 0 (float64)."""
    y = np.asarray(y, np.float64)
    if gamma == 1.0:
        return np.maximum(y, 0.0)
    return np.where(y > 0, np.maximum((np.maximum(y, 0.0) + offset ** gamma) ** (1.0 / gamma) - offset, 0.0), 0.0)


def variance(var, H, gamma: float, offset: float) -> np.ndarray:
    """The variance of y to first order: var (g (H + e)^(g - 1))^2 (float64)."""
    var = np.asarray(var, np.float64)
    if gamma == 1.0:
        return var.copy()
    return var * (gamma * (np.asarray(H, np.float64) + offset) ** (gamma - 1.0)) ** 2


def to_header(gamma: float, offset: float) -> dict:
    return {"gamma": float(gamma), "offset": float(offset)}


def from_header(header: dict, FormatError) -> tuple[float, float]:
    """(gamma, offset) of a file: its "transfer" entry, or linear (1, 0) when it has none."""
    t = header.get("transfer")
    if t is None:
        return 1.0, 0.0
    if not isinstance(t, dict) or set(t) != {"gamma", "offset"}:
        raise FormatError(f"header 'transfer' must be {{'gamma': g, 'offset': e}}, got {t!r}")
    g, e = t["gamma"], t["offset"]
    for name, v in (("gamma", g), ("offset", e)):
        # abs() first: a Python int beyond int64 is no ufunc input, and beyond 1e308 no float
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not (abs(v) < 1e300 and math.isfinite(v)):
            raise FormatError(f"header 'transfer': {name} {v!r} is not a finite number")
    if not GAMMA_MIN <= g <= 1.0:
        raise FormatError(f"header 'transfer': gamma {g} is outside [{GAMMA_MIN}, 1]")
    if not 0.0 < e <= 1e30:
        raise FormatError(f"header 'transfer': offset {e} is outside (0, 1e30]")
    return float(g), float(e)
