"""Per-cell variance of the Monte-Carlo mean: recorded by the capture, stored with the SLF files.

The capture part is tiny (texels 6, 8x8 directions, 16 vs 128 spp): the variance a capture
records must predict its real squared error against an independent, higher-spp capture."""
import numpy as np
import pytest

from slfcl.io import load_slfs, save_slfs
from slfcl.slf import SurfaceLightField


def _slf(rng, rows, cols, m1, m2, c, with_variance=True, name="obj"):
    n = rows * cols
    mask = rng.random(n) > 0.3
    rad = rng.random((n, m1, m2, c)).astype(np.float32) * 5
    rad[~mask] = 0
    var = (rng.random((n, m1, m2, c)) ** 3 * 1e-2).astype(np.float32) if with_variance else None
    if var is not None:
        var[~mask] = 0
    return SurfaceLightField(rad, None, (rows, cols), mask, "concentric", name, {"spp": 3}, var)


@pytest.mark.parametrize("ext", [".exr", ".npz"])
def test_variance_round_trips(tmp_path, rng, ext):
    slfs = {"a": _slf(rng, 7, 11, 5, 3, 3, name="a"), "b": _slf(rng, 3, 13, 2, 7, 1, name="b"),
            "plain": _slf(rng, 5, 2, 3, 3, 3, with_variance=False, name="plain")}
    p = tmp_path / f"s{ext}"
    save_slfs(p, slfs)
    back = load_slfs(p)
    assert list(back) == list(slfs)
    for k, s in slfs.items():
        b = back[k]
        assert np.array_equal(b.radiance, s.radiance) and np.array_equal(b.mask, s.mask)
        if s.variance is None:
            assert b.variance is None  # files (and objects) without variance still load, as None
        else:
            assert b.variance is not None and b.variance.dtype == np.float32
            assert np.array_equal(b.variance, s.variance)  # exact: stored as 32-bit floats
            assert not np.array_equal(b.variance, b.radiance)


def test_exr_variance_channels_visible_and_checked(tmp_path, rng):
    import OpenEXR
    p = tmp_path / "v.exr"
    save_slfs(p, {"a": _slf(rng, 3, 5, 2, 3, 3, name="a")})
    f = OpenEXR.File(str(p), separate_channels=True)
    chans = dict(f.parts[0].channels)
    assert {"variance.R", "variance.G", "variance.B"} <= set(chans)
    # A file with only part of the variance layer is refused, naming the channel.
    del chans["variance.G"]
    part = f.parts[0]
    bad = tmp_path / "bad.exr"
    OpenEXR.File([OpenEXR.Part(dict(part.header), {k: c.pixels for k, c in chans.items()}, name=part.name())]).write(str(bad))
    with pytest.raises(ValueError, match="variance.G"):
        load_slfs(bad)


def test_bad_stored_variance_is_refused(tmp_path, rng):
    s = _slf(rng, 3, 4, 2, 2, 3, name="a")
    p = tmp_path / "n.npz"
    save_slfs(p, {"a": s})
    data = dict(np.load(p))
    data["0_variance"] = -data["0_variance"] - 1  # negative on valid texels
    np.savez(p, **data)
    with pytest.raises(ValueError, match="variance is negative"):
        load_slfs(p)


@pytest.fixture(scope="module")
def low_high():
    pytest.importorskip("mitsuba")
    from slfcl.capture import capture_slf, load_scene
    scene = load_scene("builtin:spheres", texels=6)
    low = capture_slf(scene, angular=(8, 8), spp=16, seed=1, progress=False)
    high = capture_slf(scene, angular=(8, 8), spp=128, seed=2, progress=False)
    return low, high


def test_capture_variance_predicts_the_real_error(low_high):
    """Per HRDF, the summed variance of both captures predicts Σ (low - high)² (measured median
    ratio 0.95 on the gold sphere, 1.00 on the diffuse plane)."""
    low, high = low_high
    for name in low:
        a, b = low[name], high[name]
        assert a.variance is not None and a.variance.shape == a.radiance.shape
        assert a.meta["stream"] >= 2 and "Monte-Carlo" in a.meta["variance"]
        m = a.mask
        assert np.array_equal(m, b.mask)  # the footprint does not depend on seed or spp
        real = ((a.radiance[m].astype(np.float64) - b.radiance[m]) ** 2).sum((1, 2, 3))
        pred = (a.variance[m].astype(np.float64) + b.variance[m]).sum((1, 2, 3))
        ratio = np.median(real / pred)
        assert 0.6 < ratio < 1.6, (name, ratio)
        # The variance of the mean falls as 1/spp: 8x the samples, about 1/8 the variance.
        fall = np.median(a.variance[m].sum((1, 2, 3)) / np.maximum(b.variance[m].sum((1, 2, 3)), 1e-30))
        assert 5 < fall < 12, (name, fall)


def test_capture_variance_survives_files(tmp_path, low_high):
    low, _ = low_high
    for ext in (".exr", ".npz"):
        save_slfs(tmp_path / f"c{ext}", low)
        back = load_slfs(tmp_path / f"c{ext}")
        for k in low:
            assert np.array_equal(back[k].variance, low[k].variance)


def test_one_sample_gives_no_variance():
    pytest.importorskip("mitsuba")
    from slfcl.capture import capture_slf, load_scene
    s = capture_slf(load_scene("builtin:spheres", texels=(4, 4), objects=["plane"]), angular=(2, 2), spp=1,
                    progress=False)["plane"]
    assert s.variance is None and s.meta["variance"].startswith("none")


def test_merge_moments_matches_numpy(rng):
    """Chunks of awkward sizes (some cells empty in a chunk) merge to numpy's mean and variance."""
    from slfcl.capture.trace import merge_moments
    k, c = 13, 3
    x = rng.normal(5.0, 2.0, (197, c)) * rng.random(c) + 1e3  # a large offset: cancellation would show
    cell = rng.integers(0, k, len(x))
    n, mean, m2 = np.zeros(k), np.zeros((k, c)), np.zeros((k, c))
    for lo, hi in ((0, 7), (7, 60), (60, 61), (61, 197)):
        xs, cs = x[lo:hi], cell[lo:hi]
        nb = np.bincount(cs, minlength=k).astype(float)
        mb = np.stack([np.bincount(cs, xs[:, j], k) for j in range(c)], 1) / np.maximum(nb, 1)[:, None]
        m2b = np.stack([np.bincount(cs, (xs[:, j] - mb[cs, j]) ** 2, k) for j in range(c)], 1)
        n, mean, m2 = merge_moments(n, mean, m2, nb, mb, m2b)
    for i in range(k):
        xi = x[cell == i]
        assert n[i] == len(xi)
        if len(xi):
            assert np.allclose(mean[i], xi.mean(0), rtol=1e-12, atol=0)
        if len(xi) > 1:
            assert np.allclose(m2[i] / (n[i] - 1), xi.var(0, ddof=1), rtol=1e-9, atol=0)
