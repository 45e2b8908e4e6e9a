"""slfcl.denoise: OIDN's RTLightmap filter on the direction slices of an SLF's atlas.

Margins measured on these data (23 x 29 atlas, 5 x 7 directions, Gaussian noise of 0.3 x the
signal's std, seeds 0-5, 1 and 3 channels, with and without an elliptic chart): the smooth SLF
gains 8.8 - 12.2 dB SNR; the chart's edge texels gain 7.7 - 9.4 dB more with the off-chart fill
than with black empty atlas space; the glossy synthetic SLF gains 1.4 - 2.6 dB more with
clamp_sigma=2 (the smooth one loses 0.1 - 0.5 dB: the clamp is an option, not the default).
"""
import subprocess
import sys

import numpy as np
import pytest

from slfcl import SurfaceLightField
from slfcl.denoise import denoise_slf, fill_indices
from slfcl.metrics import snr_db
from slfcl.synthetic import glossy_slf

ROWS, COLS, M1, M2 = 23, 29, 5, 7


def smooth_slf(channels=3, seed=0, chart=False, rows=ROWS, cols=COLS):
    """A smooth HDR SLF (values 1 - 15): a spatial wave times a broad lobe that moves across the
    atlas; ``chart``: only an ellipse of the atlas is valid (a chart in empty atlas space)."""
    rng = np.random.default_rng(seed)
    y, x = np.meshgrid(np.linspace(0, 1, rows), np.linspace(0, 1, cols), indexing="ij")
    u, v = np.meshgrid((np.arange(M1) + 0.5) / M1, (np.arange(M2) + 0.5) / M2, indexing="ij")
    H = np.zeros((rows * cols, M1, M2, channels))
    for c in range(channels):
        a, b, p = rng.uniform(0.5, 1.5, 3)
        spatial = 2 + np.sin(2 * np.pi * a * x + p) * np.cos(np.pi * b * y)
        lobe = np.exp(-((u - 0.3 - 0.4 * x.reshape(-1, 1, 1)) ** 2 + (v - 0.5) ** 2) / 0.08)
        H[..., c] = spatial.reshape(-1, 1, 1) * (1 + 4 * lobe)
    mask = np.ones(rows * cols, bool)
    if chart:
        yy, xx = np.divmod(np.arange(rows * cols), cols)
        mask = ((yy - rows / 2) / (rows / 2.2)) ** 2 + ((xx - cols / 2) / (cols / 2.2)) ** 2 < 1
    H[~mask] = 0
    return SurfaceLightField(H.astype(np.float32), atlas_shape=(rows, cols), mask=mask, name="smooth")


def add_noise(clean, seed=100, rel=0.3):
    """The SLF plus Gaussian noise (clipped at 0), with that noise's variance recorded."""
    rng = np.random.default_rng(seed)
    sig = rel * float(clean.radiance[clean.mask].std())
    noisy = np.maximum(clean.radiance + rng.normal(0, sig, clean.radiance.shape), 0).astype(np.float32)
    noisy[~clean.mask] = 0
    return clean.with_radiance(noisy, np.full(noisy.shape, sig * sig, np.float32))


def snr(clean, test, sel=None):
    sel = clean.mask if sel is None else sel
    return snr_db(clean.radiance[sel], test.radiance[sel])


@pytest.mark.parametrize("channels", [3, 1])
def test_denoising_brings_a_noisy_smooth_slf_closer_to_the_clean_one(channels):
    clean = smooth_slf(channels, seed=1, chart=True)
    noisy = add_noise(clean)
    out = denoise_slf(noisy, progress=False)
    assert out.radiance.shape == clean.radiance.shape and out.radiance.dtype == np.float32
    assert snr(clean, out) >= snr(clean, noisy) + 6.0


def test_layout_is_kept_and_invalid_texels_stay_zero_and_unread():
    clean = smooth_slf(seed=2, chart=True)
    noisy = add_noise(clean)
    out = denoise_slf(noisy, progress=False)
    np.testing.assert_array_equal(out.mask, clean.mask)
    np.testing.assert_array_equal(out.texels, clean.texels)
    assert out.atlas_shape == clean.atlas_shape and out.mapping == clean.mapping and out.name == clean.name
    assert out.variance is None and out.meta["denoise"]["filter"] == "oidn RTLightmap"
    assert not out.radiance[~out.mask].any()
    assert (out.radiance >= 0).all()
    # What invalid texels hold is no data: garbage there must not change the result.
    junk = noisy.radiance.copy()
    junk[~noisy.mask] = 1e4
    again = denoise_slf(SurfaceLightField(junk, noisy.texels, noisy.atlas_shape, noisy.mask), progress=False)
    np.testing.assert_array_equal(again.radiance, out.radiance)


def test_off_chart_fill_keeps_the_empty_atlas_space_from_darkening_chart_edges():
    clean = smooth_slf(seed=3, chart=True)
    noisy = add_noise(clean, seed=7)
    filled = denoise_slf(noisy, progress=False)
    # The same data with the empty atlas space as black valid texels: what a plain image filter sees.
    black = denoise_slf(SurfaceLightField(noisy.radiance, atlas_shape=noisy.atlas_shape), progress=False)
    idx = clean.atlas_index()
    on = idx >= 0
    inner = np.zeros_like(on)
    inner[2:-2, 2:-2] = on[:-4, 2:-2] & on[4:, 2:-2] & on[2:-2, :-4] & on[2:-2, 4:] & on[2:-2, 2:-2]
    edge = idx[on & ~inner]
    sel = np.zeros(clean.n_texels, bool)
    sel[edge] = True
    assert snr(clean, filled, sel) >= snr(clean, black, sel) + 4.0


def test_fill_indices_point_at_the_nearest_valid_texel():
    clean = smooth_slf(seed=0, chart=True)
    src, on = fill_indices(clean)
    assert src.shape == clean.atlas_shape and (src >= 0).all() and clean.mask[src].all()
    np.testing.assert_array_equal(src[on], clean.atlas_index()[on])
    rows, cols = clean.atlas_shape
    yy, xx = np.mgrid[0:rows, 0:cols]
    t = clean.texels[clean.mask]
    for y, x in [(0, 0), (rows - 1, cols - 1), (0, cols // 2)]:
        nearest = np.min((t[:, 0] - y) ** 2 + (t[:, 1] - x) ** 2)
        s = clean.texels[src[y, x]]
        assert (s[0] - y) ** 2 + (s[1] - x) ** 2 == nearest


def test_hdr_is_kept_the_filter_is_scale_invariant():
    noisy = add_noise(smooth_slf(seed=4))
    out = denoise_slf(noisy, progress=False)
    big = denoise_slf(noisy.with_radiance(noisy.radiance * 1000), progress=False)
    assert out.radiance.max() > 10                   # not clipped at 1: the input goes to 15
    m = noisy.mask
    rel = np.abs(big.radiance[m] / 1000 - out.radiance[m]).sum() / np.abs(out.radiance[m]).sum()
    assert rel < 1e-2


def test_clamp_sigma_keeps_values_within_k_standard_errors_and_helps_on_glossy_lobes():
    clean = glossy_slf(ROWS, COLS, M1, M2, seed=1, highlight=5.0, invalid_fraction=0.1)
    noisy = add_noise(clean, seed=101)
    plain = denoise_slf(noisy, progress=False)
    k = 2.0
    clamped = denoise_slf(noisy, clamp_sigma=k, progress=False)
    m = noisy.mask
    sd = np.sqrt(noisy.variance[m])
    dev = np.abs(clamped.radiance[m] - noisy.radiance[m])
    assert (dev <= k * sd * (1 + 1e-5) + 1e-6).all()
    assert (np.abs(plain.radiance[m] - noisy.radiance[m]) > k * sd).any()   # the clamp had work to do
    # Its definition: the filter's output clipped to [x - k sd, x + k sd] of the capture x (in
    # float64, then float32), the rest of the SLF as the plain filter leaves it.
    x, sd64 = noisy.radiance[m].astype(np.float64), np.sqrt(noisy.variance[m].astype(np.float64))
    want = np.clip(plain.radiance[m].astype(np.float64), x - k * sd64, x + k * sd64).astype(np.float32)
    assert np.array_equal(clamped.radiance[m], want)
    assert np.array_equal(clamped.radiance[~m], plain.radiance[~m]) and np.array_equal(clamped.mask, plain.mask)
    # Between 1 and k standard errors the filter's values stay: a share of them, so a clamp at
    # the wrong multiple could not pass the check above.
    between = (np.abs(plain.radiance[m] - x) > sd64) & (np.abs(plain.radiance[m] - x) < k * sd64)
    assert between.mean() > 0.05, between.mean()
    assert snr(clean, clamped) >= snr(clean, plain) + 0.5


def test_bad_input_is_named():
    noisy = add_noise(smooth_slf(seed=5))
    with pytest.raises(TypeError, match="SurfaceLightField"):
        denoise_slf(noisy.radiance)
    with pytest.raises(ValueError, match="quality"):
        denoise_slf(noisy, quality="best")
    for bad in (0, -1.0, float("nan"), True, "2"):
        with pytest.raises(ValueError, match="clamp_sigma"):
            denoise_slf(noisy, clamp_sigma=bad)
    with pytest.raises(ValueError, match="variance"):
        denoise_slf(noisy.with_radiance(noisy.radiance), clamp_sigma=2.0)
    # Two valid texels on one atlas position: which one would the slice show?
    t = noisy.texels.copy()
    t[5] = t[3]
    dup = SurfaceLightField(noisy.radiance, t, noisy.atlas_shape, noisy.mask)
    with pytest.raises(ValueError, match="texels 3 and 5 share atlas position"):
        denoise_slf(dup)
    # An SLF whose arrays were changed after it was made is checked again.
    broken = add_noise(smooth_slf(seed=5))
    broken.radiance[7, 1, 2, 0] = np.nan
    with pytest.raises(ValueError, match="NaN at texel 7"):
        denoise_slf(broken)


def test_optional_at_import_with_a_clear_error_when_missing():
    code = (
        "import sys; sys.modules['pyoidn'] = None\n"      # import pyoidn now raises ImportError
        "import slfcl, slfcl.denoise\n"
        "import numpy as np\n"
        "slf = slfcl.SurfaceLightField(np.ones((4, 2, 2, 3), np.float32))\n"
        "try:\n"
        "    slfcl.denoise.denoise_slf(slf)\n"
        "except RuntimeError as e:\n"
        "    print('ERR', e)\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert "ERR" in r.stdout and "pip install slfcl[denoise]" in r.stdout
    r = subprocess.run([sys.executable, "-c", "import sys, slfcl; print('pyoidn' in sys.modules)"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and r.stdout.strip() == "False", r.stderr
