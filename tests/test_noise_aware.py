"""Noise-aware coding: each HRDF coded down to its own noise energy (discrepancy principle), with
the recorded variance or an estimate of it (slfcl.noise, the EOB codec's ``noise`` modes)."""
import numpy as np
import pytest

import slfcl
from slfcl import metrics, noise, rd
from slfcl.eob import dct_basis
from slfcl.synthetic import glossy_slf


def noisy_slf(rel, seed=1, rows=13, cols=17, m=8):
    """A clean synthetic SLF, and the same plus Gaussian noise of known per-cell variance
    (rel * H)^2 + a small floor (Monte-Carlo noise grows with the radiance)."""
    clean = glossy_slf(rows, cols, m, m, seed=seed, black_fraction=0.0)
    C = clean.radiance
    var = ((rel * C) ** 2 + (0.02 * rel * C.mean()) ** 2).astype(np.float32)
    rng = np.random.default_rng(seed)
    H = np.maximum(C + rng.normal(size=C.shape) * np.sqrt(var), 0).astype(np.float32)
    return clean, slfcl.SurfaceLightField(H, atlas_shape=clean.atlas_shape, variance=var, name="noisy")


def test_from_variance_sums_each_hrdf():
    _, slf = noisy_slf(0.1)
    N = noise.from_variance(slf.variance)
    i = 7
    assert N.shape == (slf.n_texels,) and N[i] == pytest.approx(float(np.sum(slf.variance[i].astype(np.float64))))


def _estimate(H, runtime):
    """The estimate with the codec's candidates: exemplars trained on H, and the DCT pair."""
    from slfcl.eob import train_cluster
    m = H.shape[1]
    res = train_cluster(H, 6, 8, max_iter=4, rng=np.random.default_rng(0), runtime=runtime)
    U = np.concatenate([res.U, dct_basis(m)[None]])
    V = np.concatenate([res.V, dct_basis(m)[None]])
    labels = np.zeros(len(H), np.int64)
    cand = rd.candidates(H, labels, U, V, [list(range(len(U)))])
    return noise.estimate(cand.rel, cand.pair_hrdf, cand.energy, H.shape[3], labels), cand.energy


def test_estimate_is_near_the_true_noise_and_small_on_clean_data(runtime):
    for rel in (0.15, 0.04):
        clean, slf = noisy_slf(rel, m=12)
        est, _ = _estimate(slf.radiance, runtime)
        true = noise.from_variance(slf.variance)
        r = np.median(est / true)
        assert 0.4 <= r <= 2.0, r                  # within a factor of 2 either way
        est0, e0 = _estimate(clean.radiance, runtime)
        # On clean data the "noise" found is far below what this much noise would be.
        assert np.median(est0 / e0) < 0.05 * np.median(true / e0), (np.median(est0 / e0), np.median(true / e0))
