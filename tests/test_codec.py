"""The CEOB codec: clustering, training, per-HRDF coding, quantisation, the file, the public API."""
import numpy as np
import pytest

import slfcl
from slfcl import cluster, metrics, reference
from slfcl.eob import format as fmt
from slfcl.eob import quant
from slfcl.eob import train as eob
from slfcl.synthetic import glossy_slf


@pytest.fixture(scope="module")
def slf():
    return glossy_slf(rows=19, cols=23, m1=8, m2=8, seed=3, invalid_fraction=0.1, black_fraction=0.05)


def small_codec(**kw):
    args = dict(n_clusters=4, n_exemplars=3, train_sparsity=6, tolerance=0.05, train_fraction=0.5, max_iter=6)
    args.update(kw)
    return slfcl.EOBCodec(**args)


def test_round_trip_snr_rises_as_tolerance_falls(runtime, slf, coded):
    snrs, sizes, promised = [], [], []
    for tol in (0.2, 0.1, 0.05, 0.02):
        data = small_codec(tolerance=tol).encode(slf, progress=False)
        back = slfcl.decode(data)
        assert back.radiance.shape == slf.radiance.shape
        assert np.array_equal(back.mask, slf.mask) and np.array_equal(back.texels, slf.texels)
        snrs.append(metrics.snr_db(*coded(slf, data, back)))   # in the coded domain, where the tolerance applies
        sizes.append(len(data))
    assert all(b > a for a, b in zip(snrs, snrs[1:])), snrs
    assert all(b > a for a, b in zip(sizes, sizes[1:])), sizes
    # "rd": |y - y^| <= tolerance |y| over the object: SNR >= -20 log10(tolerance).
    assert all(s >= -20 * np.log10(t) - 1e-3 for s, t in zip(snrs, (0.2, 0.1, 0.05, 0.02))), snrs


def test_tolerance_zero_is_lossless_to_float16(runtime, slf):
    back = slfcl.decode(small_codec(tolerance=0.0).encode(slf, progress=False))
    ref = slf.radiance[slf.mask].astype(np.float64)
    err = np.abs(back.radiance[slf.mask] - ref)
    # float16 bases and mantissas: relative precision 2^-11 per factor, a few factors deep.
    assert np.linalg.norm(err) <= 4e-3 * np.linalg.norm(ref)
    assert metrics.snr_db(ref, back.radiance[slf.mask]) > 50
    back32 = slfcl.decode(small_codec(tolerance=0.0, basis_dtype="float32").encode(slf, progress=False))
    assert metrics.snr_db(ref, back32.radiance[slf.mask]) > 60


def test_deterministic_bytes(runtime, slf):
    from slfcl import cache
    cache.clear()
    a = small_codec(random_state=5).encode(slf, progress=False)
    cached = small_codec(random_state=5)
    b_cached = cached.encode(slf, progress=False)
    assert cached.stats_["cached_training"]          # the second encode reused the training
    cache.clear()
    b = small_codec(random_state=5).encode(slf, progress=False)
    c = small_codec(random_state=6).encode(slf, progress=False)
    assert a == b == b_cached and a != c


def test_what_the_file_holds(runtime, slf):
    codec = small_codec()
    data = codec.encode(slf, progress=False)
    header, sec = slfcl.container.unpack(data)
    nv = slf.n_valid
    # Invalid texels are not in the file; every stored exemplar is used; zero HRDFs cost nothing.
    assert sec["count"].shape == (nv,) and sec["exemplar"].shape == (nv,)
    used = np.unique(sec["exemplar"][sec["count"] > 0])
    assert np.array_equal(used, np.arange(sec["U"].shape[0] + ("shared_dct" in sec)))  # DCT: one past the stored
    # At most the trained ones plus the shared DCT exemplar (flat HRDFs: one coefficient).
    assert codec.stats_["exemplars_stored"] <= codec.stats_["exemplars_trained"] + codec.stats_["dct_exemplar_used"]
    H = slf.radiance[slf.mask]
    zero = ~H.reshape(nv, -1).any(axis=1)
    assert zero.any() and np.all(sec["count"][zero] == 0)
    # Position-major coefficients: one bit-plane per position, the values planar (fmt.pack_coefficients).
    m = slf.radiance.shape[1] * slf.radiance.shape[2]
    assert sec["coef_map"].shape == (m, (nv + 7) // 8) and sec["coef_dz"].shape == (3, sec["count"].sum())
    assert "coef_idx" not in sec and "coef_zz" not in sec
    assert header["codec"] == codec.get_config()
    assert "texels" not in sec                     # the atlas in row-major order needs no coordinates


@pytest.mark.parametrize("kw,what", [
    ({"n_clusters": 0}, "n_clusters"), ({"tolerance": -0.1}, "tolerance"), ({"train_fraction": 0.0}, "train_fraction"),
    ({"train_fraction": 1.5}, "train_fraction"), ({"n_exemplars": 0}, "n_exemplars"), ({"threshold": "rms"}, "threshold"),
    ({"feature": "xyz"}, "feature"), ({"max_iter": -1}, "max_iter"), ({"tolerance": float("nan")}, "tolerance"),
])
def test_bad_parameters(kw, what):
    with pytest.raises(ValueError, match=what):
        slfcl.EOBCodec(**kw)


def test_sparsity_beyond_the_hrdf_and_untouched_input(runtime, slf):
    with pytest.raises(ValueError, match="train_sparsity = 65 exceeds the m1\\*m2 = 64"):
        small_codec(train_sparsity=65).encode(slf)
    before = slf.radiance.copy()
    small_codec().encode(slf, progress=False)
    assert np.array_equal(before, slf.radiance)


def test_training_energy_never_rises_and_bases_stay_orthonormal(runtime, rng):
    H = glossy_slf(rows=13, cols=17, m1=7, m2=9, seed=int(rng.integers(1 << 30))).radiance
    res = eob.train_cluster(H, n_exemplars=4, sparsity=5, max_iter=12, tol=0.0, rng=rng, runtime=runtime)
    E = np.array(res.energy)
    assert len(E) >= 3 and np.all(np.diff(E) <= 0), E
    assert E[-1] < E[0]
    for B in list(res.U) + list(res.V):
        assert np.max(np.abs(B.T @ B - np.eye(len(B)))) < 1e-6


def test_training_updates_each_exemplar_from_its_own_members(runtime, rng):
    """train_cluster updates all exemplars with one projection per step; each exemplar's
    Procrustes steps read its own members only, so one iteration equals the update exemplar by
    exemplar, each on its members alone (its U, then the members re-thresholded, then its V,
    kept where their residual did not rise), written here in float64 numpy."""
    from slfcl.eob.train import bases_of, dense_codes, polar
    H = glossy_slf(rows=11, cols=13, m1=5, m2=7, seed=int(rng.integers(1 << 30))).radiance
    H = H[np.any(H > 0, axis=(1, 2, 3))].astype(np.float32)
    K, T = 4, 6
    seed = int(rng.integers(1 << 30))
    start = eob.train_cluster(H, K, T, max_iter=0, rng=np.random.default_rng(seed), runtime=runtime)
    after = eob.train_cluster(H, K, T, max_iter=1, tol=-1.0, rng=np.random.default_rng(seed), runtime=runtime)
    n, m1, m2, _ = H.shape

    def top_t(Hs, U, V):        # per HRDF: S = U^T H V with its T largest (channel-summed) kept
        S = np.einsum("ip,nijc,jq->npqc", U, Hs.astype(np.float64), V)
        e = (S ** 2).sum(axis=-1).reshape(len(Hs), -1)
        keep = np.zeros_like(e, bool)
        np.put_along_axis(keep, np.argsort(-e, axis=1, kind="stable")[:, :T], True, axis=1)
        S = S * keep.reshape(len(Hs), m1, m2, 1)
        return S, ((Hs - np.einsum("ip,npqc,jq->nijc", U, S, V)) ** 2).sum(axis=(1, 2, 3))

    res = np.stack([top_t(H, start.U[a], start.V[a])[1] for a in range(K)], axis=1)
    assign = np.argmin(res, axis=1)
    U, V = start.U.copy(), start.V.copy()
    for a in range(K):
        Hm = H[assign == a].astype(np.float64)
        if len(Hm) == 0:
            continue
        S, _ = top_t(Hm, U[a], V[a])
        Ua = polar(np.tensordot(np.einsum("nijc,jq->niqc", Hm, V[a]), S, axes=([0, 2, 3], [0, 2, 3])), U[a])
        S, _ = top_t(Hm, Ua, V[a])
        Va = polar(np.tensordot(np.einsum("nijc,ip->npjc", Hm, Ua), S, axes=([0, 1, 3], [0, 1, 3])), V[a])
        if top_t(Hm, Ua, Va)[1].sum() <= res[assign == a, a].sum():
            U[a], V[a] = Ua, Va
    assert len(np.unique(assign)) > 1          # more than one exemplar updated
    assert np.max(np.abs(after.U - U)) < 1e-4 and np.max(np.abs(after.V - V)) < 1e-4


def test_clusters_trained_in_lockstep_are_each_trained_alone(runtime, rng):
    """train_clusters runs each step's projections once for all clusters still iterating: every
    cluster's exemplars, energies and counts are bit for bit what training it alone gives, with
    clusters of other sizes, one that stops early (converged), one of a single HRDF and a black one."""
    H = glossy_slf(rows=11, cols=13, m1=5, m2=7, seed=int(rng.integers(1 << 30))).radiance.astype(np.float32)
    lit = H[np.any(H > 0, axis=(1, 2, 3))]
    parts = [lit[:37], lit[37:38], np.zeros((5, 5, 7, 3), np.float32), lit[38:]]
    seeds = [int(s) for s in rng.integers(1 << 30, size=len(parts))]
    together = eob.train_clusters(parts, 4, 6, max_iter=6, tol=1e-2, rngs=[np.random.default_rng(s) for s in seeds],
                                  runtime=runtime)
    iterations = set()
    for Hc, s, got in zip(parts, seeds, together):
        alone = eob.train_cluster(Hc, 4, 6, max_iter=6, tol=1e-2, rng=np.random.default_rng(s), runtime=runtime)
        assert np.array_equal(got.U, alone.U) and np.array_equal(got.V, alone.V)
        assert got.energy == alone.energy and (got.reseeded, got.reverted) == (alone.reseeded, alone.reverted)
        iterations.add(len(alone.energy))
        # each stops at its own first relative drop <= tol, at E = 0, or after max_iter updates
        E = got.energy
        drops = [(a - b) > 1e-2 * a for a, b in zip(E[:-1], E[1:])]
        assert all(drops[:-1]) and (len(E) in (0, 7) or E[-1] == 0.0 or not drops[-1]), E
    assert len(iterations) > 2           # the clusters stopped after different numbers of iterations


def test_polar_factor(rng):
    for shape_rank in [(6, 6), (6, 2), (6, 0)]:
        m, r = shape_rank
        Z = rng.normal(size=(m, r)) @ rng.normal(size=(r, m)) if r else np.zeros((m, m))
        prev = np.linalg.qr(rng.normal(size=(m, m)))[0]
        P = eob.polar(Z, prev)
        assert np.max(np.abs(P.T @ P - np.eye(m))) < 1e-6
        if r == m:   # full rank: the polar factor maximises tr(P^T Z) over orthonormal P
            Q = np.linalg.qr(rng.normal(size=(m, m)))[0]
            assert np.trace(P.T @ Z) >= np.trace(Q.T @ Z)
        if r == 0:
            assert np.allclose(P, prev)
    # Repeated singular values: still orthonormal and optimal.
    Z = np.diag([2.0, 2.0, 2.0, 1.0])
    assert np.allclose(eob.polar(Z, np.eye(4)), np.eye(4))


def test_polars_of_a_stack_equal_each_alone(rng):
    # The training's updates take every exemplar's polar factor in one batched SVD: each must be
    # bit for bit the matrix's alone (a file does not depend on how many exemplars it has).
    m = 7
    Z = np.stack([rng.normal(size=(m, m)), rng.normal(size=(m, 2)) @ rng.normal(size=(2, m)),
                  np.zeros((m, m)), 1e30 * rng.normal(size=(m, m)), 1e-30 * rng.normal(size=(m, m))])
    prev = np.stack([np.linalg.qr(rng.normal(size=(m, m)))[0] for _ in Z])
    for p in (prev, None):
        got = eob.polars(Z, p)
        for i, z in enumerate(Z):
            alone = eob.polar(z, None if p is None else p[i])
            assert np.array_equal(got[i], alone), i
            assert np.max(np.abs(alone.T @ alone - np.eye(m))) < 1e-6
    with pytest.raises(ValueError, match="non-finite"):
        eob.polars(np.stack([np.eye(3), np.full((3, 3), np.inf)]))


def test_training_sample_is_proportional_and_skips_black(rng):
    norms = np.concatenate([np.zeros(50), np.full(50, 1.0), np.full(50, 9.0)])
    labels = np.zeros(150, int)
    counts = np.zeros(150)
    for _ in range(200):
        s = cluster.training_sample(norms, labels, 0.2, rng)
        assert s.size == 30 and np.unique(s).size == 30
        counts[s] += 1
    assert counts[:50].sum() == 0
    assert counts[100:].mean() > 2.5 * counts[50:100].mean()
    # A cluster of only black texels trains nothing; a tiny lit cluster still gets one.
    s = cluster.training_sample(np.array([0.0, 0.0, 3.0]), np.array([0, 0, 1]), 0.2, rng)
    assert list(s) == [2]


def test_tiny_clusters_and_more_clusters_than_texels(runtime, rng, coded):
    slf = slfcl.SurfaceLightField(glossy_slf(rows=1, cols=5, m1=4, m2=4, seed=1, black_fraction=0).radiance)
    codec = slfcl.EOBCodec(n_clusters=16, n_exemplars=8, train_sparsity=4, tolerance=0.01, max_iter=4)
    data = codec.encode(slf, progress=False)
    assert metrics.snr_db(*coded(slf, data)) >= 40 - 1e-3       # the tolerance's promise, -20 log10(0.01)
    assert codec.stats_["clusters"] <= 5 and codec.stats_["exemplars_trained"] <= 5


def test_per_hrdf_choice_is_the_fewest_coefficients(runtime, rng):
    """The per-HRDF allocation (slfcl.eob.rd.per_hrdf) against the project kernel's twin: per HRDF
    no more coefficients than the best candidate needs, and its budget met."""
    from slfcl.eob import rd
    H = glossy_slf(rows=6, cols=7, m1=5, m2=6, seed=int(rng.integers(1 << 30))).radiance
    n = len(H)
    from scipy.stats import ortho_group
    U = np.stack([ortho_group.rvs(5, random_state=rng) for _ in range(4)])
    V = np.stack([ortho_group.rvs(6, random_state=rng) for _ in range(4)])
    labels = (np.arange(n) % 2)
    thr2 = quant.thresholds2(H, 0.1)
    cand = rd.candidates(H, labels, U, V, [[0, 1], [2, 3]])
    codes = rd.codes(H, U, V, cand, rd.per_hrdf(cand, thr2))
    for i in range(n):
        cands = [0, 1] if labels[i] == 0 else [2, 3]
        _, cnt, _, _ = reference.project(H, U, V, [i, i], cands, thr2, 30)
        assert codes.count[i] <= cnt.min() + 1       # float32 may straddle the threshold by one
        assert codes.residual[i] <= thr2[i] * (1 + 1e-4)


def test_absolute_threshold(runtime, slf):
    # In radiance units for linear files (gamma = 1); with a transfer the threshold is in coded units.
    H = slf.radiance[slf.mask]
    t = quant.thresholds2(H, 0.5, "absolute")
    assert np.all(t == 0.25)
    norm = np.sqrt(np.sum(H.astype(np.float64) ** 2, axis=(1, 2, 3)))
    # The promise, per texel and at the maximum: |H - H^| <= tolerance, plus the rounding of the
    # stored bases (float16: a few 2^-11 off orthonormal, measured up to 1e-5 |H| over 0.05;
    # float32: F32 rounding).
    for basis, slack in (("float16", 2.0 ** -13), ("float32", 1e-5)):
        data = small_codec(tolerance=0.05, threshold="absolute", basis_dtype=basis, gamma=1.0).encode(slf, progress=False)
        back = slfcl.decode(data).radiance[slf.mask]
        per = np.sqrt(np.sum((back.astype(np.float64) - H) ** 2, axis=(1, 2, 3)))
        worst = int(np.argmax(per - slack * norm))
        assert np.all(per <= 0.05 + slack * norm), (basis, per[worst], norm[worst])


@pytest.mark.parametrize("nc", [1, 3])
def test_quantise_spends_the_noise_budget(rng, nc):
    counts = np.array([5, 0, 15, 30, 400])
    offset = np.concatenate([[0], np.cumsum(counts)])
    owner = np.repeat(np.arange(counts.size), counts)

    def per_hrdf(x):
        return np.array([np.sum(x[owner == k] ** 2) for k in range(counts.size)])
    # Values of moderate range (no HRDF at the int16 floor), one very dim HRDF.
    val = rng.normal(size=(offset[-1], nc)) * np.exp(rng.uniform(-3, 3, (offset[-1], 1)))
    val[:5] *= 1e-30
    noise2 = 1e-4 * per_hrdf(val)
    q, e = quant.quantise(val, offset, noise2)
    assert q.dtype == np.int16 and e.dtype == np.int16
    err = per_hrdf(quant.dequantise(q, e, offset).astype(np.float64) - val)
    live = counts > 0
    # The noise made is a hard bound per HRDF (the quantiser checks what it made; float32 output
    # rounding aside), and it is spent: steps at most 2^(1/8) under target make about 0.84 of it
    # on average; where there are enough values to average over (>= 30), at least a quarter.
    assert np.all(err[live] <= noise2[live] * (1 + 1e-4)), err / np.maximum(noise2, 1e-300)
    many = counts * nc >= 30
    assert np.all(err[many] >= 0.25 * noise2[many]), err / np.maximum(noise2, 1e-300)
    # Budget 0: the lossless limit, 15 bits relative to each HRDF's largest value, over a range
    # as wide as float32 allows (e^+-80 times a normal stays inside it).
    val = rng.normal(size=(offset[-1], nc)) * np.exp(np.clip(rng.normal(0, 20, (offset[-1], 1)), -80, 80))
    q0, e0 = quant.quantise(val, offset, np.zeros(counts.size))
    back0 = quant.dequantise(q0, e0, offset).astype(np.float64)
    peak = np.array([np.abs(val[owner == k]).max() if counts[k] else 0 for k in range(counts.size)])
    assert np.all(np.abs(back0 - val) <= 2.0 ** -14 * peak[owner][:, None] * (np.sqrt(3) if nc == 3 else 1))


def test_rate_trials_reuse_every_cluster_counts_training(runtime, trainings):
    """With n_clusters="auto" every cluster count's learned state is one cache entry (one entry
    per count cycled through the cache): encodes at other tolerances train only the counts their
    walk reaches that no encode before trained, each cluster once, with the bytes of a cold encode."""
    from slfcl import cache
    trained = trainings
    s = glossy_slf(12, 12, 6, 6, seed=7)
    kw = dict(n_exemplars=2, train_sparsity=4, max_iter=2)
    tolerances = (0.017, 0.05, 0.003, 0.0005, 0.2)
    cache.clear()
    counts, files = set(), {}
    for tol in tolerances:
        before = len(trained)
        warm = slfcl.EOBCodec(tolerance=tol, **kw)
        files[tol] = warm.encode(s, progress=False)
        tried = set(warm.stats_["clusters_tried"])
        new = trained[before:]
        # Only the counts not trained before, each of their clusters once.
        assert {k for k, _ in new} == tried - counts and len(set(new)) == len(new), (tol, new, counts)
        assert warm.stats_["cached_training"] == (not new)
        if not new:
            assert warm.stats_["seconds"].get("train", 0.0) < 0.05, warm.stats_["seconds"]
        counts |= tried
    assert len(counts) > 1 and len(set(trained)) == len(trained)
    for tol in tolerances:
        cache.clear()
        cold = slfcl.EOBCodec(tolerance=tol, **kw)
        assert cold.encode(s, progress=False) == files[tol] and not cold.stats_["cached_training"]
