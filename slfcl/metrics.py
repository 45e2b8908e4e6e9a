"""Error metrics and tone mapping, with their definitions stated (tools disagree otherwise).

- ``snr_db(ref, test)`` = 10 log10(sum ref^2 / sum (ref - test)^2), over every value given
  (the codec literature's SNR of the radiance itself, no tone mapping).
- ``psnr_db(ref, test, peak)`` = 10 log10(peak^2 / mean (ref - test)^2); slfcl compares images
  after :func:`tonemap` (so values lie in [0, 1]) with peak = 1.
- ``tonemap(rgb, exposure)`` = sRGB encoding of clip(exposure * rgb, 0, 1) (no operator curve).
- ``noise_snr_db(radiance, variance)`` = 10 log10(sum radiance^2 / sum variance): the SNR of a
  Monte-Carlo capture against its own mean (what its noise alone costs).
"""
from __future__ import annotations

import numpy as np


def noise_snr_db(radiance, variance) -> float:
    noise = float(np.sum(np.asarray(variance, np.float64)))
    sig = float(np.sum(np.asarray(radiance, np.float64) ** 2))
    return float("inf") if noise == 0.0 else (float("-inf") if sig == 0.0 else 10.0 * np.log10(sig / noise))


def snr_db(ref, test) -> float:
    ref = np.asarray(ref, np.float64)
    err = float(np.sum((ref - np.asarray(test, np.float64)) ** 2))
    sig = float(np.sum(ref * ref))
    if err == 0.0:
        return float("inf")
    if sig == 0.0:
        return float("-inf")
    return 10.0 * np.log10(sig / err)


def psnr_db(ref, test, peak: float = 1.0) -> float:
    mse = float(np.mean((np.asarray(ref, np.float64) - np.asarray(test, np.float64)) ** 2))
    return float("inf") if mse == 0.0 else 10.0 * np.log10(peak * peak / mse)


def tonemap(rgb, exposure: float = 1.0) -> np.ndarray:
    """Linear radiance -> sRGB-encoded floats in [0, 1]."""
    x = np.clip(np.asarray(rgb, np.float64) * exposure, 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1.0 / 2.4) - 0.055)


def to_uint8(img01) -> np.ndarray:
    return np.round(np.clip(img01, 0.0, 1.0) * 255.0).astype(np.uint8)
