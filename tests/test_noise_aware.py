"""Noise-aware coding: each HRDF coded down to its own noise energy (discrepancy principle), with
the recorded variance or an estimate of it (slfcl.noise, the EOB codec's ``noise`` modes)."""
import numpy as np
import pytest

import slfcl
from slfcl import metrics, noise
from slfcl.eob import rd
from slfcl.eob.train import dct_basis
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
    from slfcl.eob.train import train_cluster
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


def test_residual_matches_the_stored_noise_energy_per_hrdf(runtime):
    # 16x16 directions: lobes compact in few coefficients, noise spread over 256 (on 8x8 the
    # discrepancy principle removes as much signal as noise: measured -0.8 dB at 10 % noise).
    clean, slf = noisy_slf(0.1, m=16)
    c = slfcl.EOBCodec(n_clusters=2, n_exemplars=4, train_sparsity=6, max_iter=4, tolerance=1e-4, noise="variance",
                      noise_floor=True, noise_kappa=0)
    data = c.encode(slf, device=runtime, progress=False)
    back = slfcl.decode(data, device=runtime)
    assert c.stats_["noise"] == "variance" and c.stats_["noise_limited"] > 0.95
    # In the coded domain (the transfer), where the promise applies: the noise energy there is the
    # variance taken through the transfer's derivative.
    from conftest import _coded
    from slfcl import container, transfer
    g, e = transfer.from_header(container.unpack(data)[0], container.FormatError)
    N = noise.from_variance(transfer.variance(slf.variance, slf.radiance, g, e))
    y, y_hat = _coded(slf, data, back)
    r = np.sum((y_hat - y) ** 2, axis=(1, 2, 3))
    # The discrepancy principle: coded down to the noise energy, not below, not above.
    ratio = r / N
    assert np.all(ratio <= 1.0 + 1e-3), ratio.max()
    assert np.median(ratio) >= 0.75, np.median(ratio)
    # What is left out is mostly noise: the decode is nearer the clean SLF than the input is.
    assert metrics.snr_db(clean.radiance, back.radiance) > metrics.snr_db(clean.radiance, slf.radiance)
    # Without the floor the same tolerance codes the noise: a much larger file, as noisy as its input.
    off = slfcl.EOBCodec(n_clusters=2, n_exemplars=4, train_sparsity=6, max_iter=4, tolerance=1e-4, noise="off")
    assert len(off.encode(slf, device=runtime, progress=False)) > 2 * c.stats_["bytes"]


def test_estimated_noise_is_used_and_said_so(runtime):
    clean, slf = noisy_slf(0.1, m=16)
    bare = slfcl.SurfaceLightField(slf.radiance, atlas_shape=slf.atlas_shape)
    kw = dict(n_clusters=2, n_exemplars=4, train_sparsity=6, max_iter=4, tolerance=1e-3)
    est = slfcl.EOBCodec(noise="auto", **kw)
    data = est.encode(bare, device=runtime, progress=False)
    assert est.stats_["noise"] == "estimated"
    var = slfcl.EOBCodec(noise="auto", **kw)
    var.encode(slf, device=runtime, progress=False)
    assert var.stats_["noise"] == "variance"
    none = slfcl.EOBCodec(noise="variance", **kw)
    big = none.encode(bare, device=runtime, progress=False)
    assert none.stats_["noise"].startswith("off")
    assert len(data) < len(big)
    back = slfcl.decode(data).radiance
    assert metrics.snr_db(clean.radiance, back) > metrics.snr_db(clean.radiance, slf.radiance)
