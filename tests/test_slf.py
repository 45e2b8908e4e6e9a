import numpy as np
import pytest

from slfcl import SurfaceLightField


def test_valid_slf_and_atlas_index(rng):
    r = rng.random((6, 4, 5, 3)).astype(np.float32)
    slf = SurfaceLightField(r, atlas_shape=(2, 3), mask=np.array([1, 1, 0, 1, 1, 1], bool))
    assert slf.angular_shape == (4, 5) and slf.channels == 3 and slf.n_valid == 5
    img = slf.atlas_index()
    assert img.shape == (2, 3) and img[0, 2] == -1 and img[1, 2] == 5
    assert slf.nbytes == 5 * 4 * 5 * 3 * 4
    one_row = SurfaceLightField(r)
    assert one_row.atlas_shape == (1, 6)


@pytest.mark.parametrize("bad,what", [
    (np.zeros((3, 4, 5), np.float32), "rank 3"),
    (np.zeros((3, 4, 5, 3), np.float64), "float32"),
    (np.zeros((3, 4, 5, 2), np.float32), "C = 1 or 3"),
    (np.zeros((0, 4, 5, 3), np.float32), "empty"),
])
def test_bad_arrays(bad, what):
    with pytest.raises(ValueError, match=what):
        SurfaceLightField(bad)


@pytest.mark.parametrize("value,what", [(np.nan, "NaN"), (np.inf, "infinite"), (-1e-3, "negative")])
def test_bad_values_name_texel_and_direction(value, what):
    r = np.ones((5, 4, 6, 3), np.float32)
    r[3, 2, 5, 1] = value
    r[4, 0, 0, 0] = value
    with pytest.raises(ValueError, match=rf"{what} at texel 3 .*direction \(2, 5\), channel 1"):
        SurfaceLightField(r)
    # An invalid (masked) texel is never looked at.
    SurfaceLightField(r, mask=np.array([1, 1, 1, 0, 0], bool))


def test_bad_texels():
    r = np.ones((2, 2, 2, 1), np.float32)
    with pytest.raises(ValueError, match="texel 1 has col 5 outside"):
        SurfaceLightField(r, texels=np.array([[0, 0], [0, 5]]), atlas_shape=(1, 3))
    with pytest.raises(ValueError, match="mapping"):
        SurfaceLightField(r, mapping="octahedral")


def test_variance_is_optional_and_checked(rng):
    r = rng.random((7, 3, 5, 3), dtype=np.float32)
    assert SurfaceLightField(r).variance is None
    v = rng.random(r.shape, dtype=np.float32)
    s = SurfaceLightField(r, variance=v)
    assert s.variance is v
    assert s.with_radiance(r * 2).variance is None
    with pytest.raises(ValueError, match="variance must be float32"):
        SurfaceLightField(r, variance=v[:6])
    bad = v.copy()
    bad[4, 2, 1, 0] = -1.0
    with pytest.raises(ValueError, match=r"texel 4, direction \(2, 1\), channel 0"):
        SurfaceLightField(r, variance=bad)
    mask = np.ones(7, bool)
    mask[4] = False
    SurfaceLightField(r, mask=mask, variance=bad)   # invalid texels carry no data
