"""Equal knowledge for the baselines (slfcl.noise, CPCA / K-SVD / SH ``gamma`` and ``noise``): the
transfer recorded in the file and taken back on decode, the noise propagated through the
transfer's derivative, each numpy path against its definition, and a noise-aware CPCA whose
residual has the energy the noise predicts (a noise-blind one codes some of the noise)."""
import json
import math

import numpy as np
import pytest

import slfcl
from slfcl import container, noise, transfer
from slfcl.baselines.cpca import CPCACodec, NOISE_KAPPA as CPCA_KAPPA
from slfcl.baselines.ksvd import KSVDCodec, NOISE_KAPPA as KSVD_KAPPA
from slfcl.baselines.sh import SHCodec, shrink, span_basis
from slfcl.synthetic import glossy_slf


def test_the_baselines_kappa_is_eobs():
    from slfcl.eob import rd
    assert CPCA_KAPPA == KSVD_KAPPA == rd.SUPPORT_KAPPA


def test_numpy_paths_against_their_definitions(rng):
    P = rng.normal(size=(5, 23))
    v = rng.uniform(0, 2, size=23)
    want = [sum(P[j, d] ** 2 * v[d] for d in range(23)) for j in range(5)]
    assert noise.projected_noise(P, v) == pytest.approx(want, rel=1e-12)
    s2 = np.array([0.0, 1.0, 4.0, 0.5, 9.0])
    n2 = np.array([1.0, 2.0, 1.0, 0.5, 0.0])
    assert noise.wiener_gain(s2, n2).tolist() == pytest.approx([0.0, 0.0, 0.75, 0.0, 1.0], abs=0)
    # SH's shrink: in an orthonormal basis of the SH's span, each coordinate by its Wiener gain.
    Q = span_basis(3, 5, 2)
    assert Q.shape == (15, 9) and np.allclose(Q.T @ Q, np.eye(9), atol=1e-12)
    H = rng.normal(size=(4, 15, 3))
    var = rng.uniform(0, 1, size=(4, 15, 3))
    got = shrink(H, var, Q)
    for i in range(4):
        for c in range(3):
            x = H[i, :, c]
            want = x.copy()
            for b in range(9):
                z = Q[:, b] @ x
                s2 = Q[:, b] ** 2 @ var[i, :, c]
                want -= Q[:, b] * z * (1 - max(0.0, 1 - s2 / z ** 2))
            assert got[i, :, c] == pytest.approx(want, rel=1e-10, abs=1e-12)
    # The noise in the transfer's domain: the variance times the squared derivative (finite differences).
    slf = glossy_slf(5, 7, 3, 4, seed=2, black_fraction=0.0)
    slf.variance = (0.01 * slf.radiance ** 2 + 1e-4).astype(np.float32)
    Y, th, V = noise.coded_input(slf, 1 / 3, "variance")
    H = slf.radiance[slf.mask].astype(np.float64)
    e = th["offset"]
    assert th["gamma"] == pytest.approx(1 / 3) and e == pytest.approx(0.01 * H.mean(), rel=1e-12)
    assert Y == pytest.approx(((H + e) ** (1 / 3) - e ** (1 / 3)).astype(np.float32), rel=1e-6)
    h = 1e-6 * (H + e)
    d = (transfer.forward(H + h, 1 / 3, e) - transfer.forward(H - h, 1 / 3, e)) / (2 * h)
    assert V == pytest.approx(slf.variance[slf.mask] * d * d, rel=1e-5)
    assert noise.coded_input(slf, 1 / 3, "off")[2] is None
    Y1, th1, V1 = noise.coded_input(slf, 1.0, "variance")
    assert th1 is None and np.array_equal(Y1, slf.radiance[slf.mask]) and np.array_equal(V1, slf.variance[slf.mask])


@pytest.mark.parametrize("cfg", [dict(id="cpca", n_clusters=3, noise_rule="wiener"), dict(id="cpca", n_clusters=3),
                                 dict(id="ksvd", n_atoms=12), dict(id="sh", order=2)])
def test_transfer_is_recorded_taken_back_and_the_config_is_json(runtime, cfg):
    slf = glossy_slf(9, 11, 4, 4, seed=3, highlight=5.0, invalid_fraction=0.1)
    slf.variance = (0.001 * slf.radiance ** 2).astype(np.float32)
    codec = slfcl.get_codec({**cfg, "gamma": 1 / 3, "noise": "variance", **({"bits": 12.0} if "bits" in
                            slfcl.get_codec(cfg).get_config() else {"order": 3})})
    data = codec.encode(slf, progress=False)
    header, _ = container.unpack(data)
    assert header["transfer"]["gamma"] == pytest.approx(1 / 3)
    assert header["transfer"]["offset"] == pytest.approx(transfer.offset_for(slf.radiance[slf.mask]), rel=1e-12)
    cfg_back = json.loads(json.dumps(codec.get_config()))
    assert slfcl.get_codec(cfg_back) == codec and cfg_back["noise"] == "variance"
    assert slfcl.get_codec(cfg_back).encode(slf, progress=False) == data
    back = slfcl.decode(data)
    m = slf.mask
    # Decoded in radiance: near the input (in the transfer's domain the codec's own error).
    snr = slfcl.metrics.snr_db(slf.radiance[m], back.radiance[m])
    assert snr > {"cpca": 30, "ksvd": 20, "sh": 10}[cfg["id"]], snr
    linear = slfcl.get_codec({**cfg_back, "gamma": 1.0}).encode(slf, progress=False)
    assert "transfer" not in container.unpack(linear)[0]


def test_a_cpca_file_in_the_transfer_is_not_shaded_from_its_codes(runtime):
    from slfcl.render import Renderer
    slf = glossy_slf(6, 7, 4, 4, seed=1)
    from slfcl.report.measure import renderer_for
    data = CPCACodec(n_clusters=2, gamma=1 / 3).encode(slf)
    linear = CPCACodec(n_clusters=2).encode(slf)
    assert not CPCACodec.shades_codes(container.unpack(data)[0]) and CPCACodec.shades_codes(container.unpack(linear)[0])
    with pytest.raises(ValueError, match="cannot shade this 'cpca' file from its codes"):
        Renderer({"o": data})
    Renderer({"o": slfcl.decode(data)})                           # its decode shades
    # every caller that chooses a renderer asks the codec: the judge shades the decode, raw
    assert renderer_for({"o": data}, {"o": slfcl.decode(data)})[1] == "raw*"
    assert renderer_for({"o": linear}, {"o": slfcl.decode(linear)})[1] == "cpca"


@pytest.mark.parametrize("cls, kw, what", [
    (CPCACodec, dict(gamma=2.0), "gamma"), (CPCACodec, dict(noise="estimate"), "noise"),
    (CPCACodec, dict(noise_rule="soft"), "noise_rule"), (CPCACodec, dict(noise_kappa=-1), "noise_kappa"),
    (CPCACodec, dict(allocation="greedy", n_components=2, n_clusters=2, gamma=0.5), "allocation"),
    (KSVDCodec, dict(threshold="relative", noise="variance"), "threshold"), (KSVDCodec, dict(gamma=0.0), "gamma"),
    (SHCodec, dict(noise="yes"), "noise"), (SHCodec, dict(gamma=True), "gamma")])
def test_bad_knowledge_parameters(cls, kw, what):
    with pytest.raises((ValueError, TypeError), match=what):
        cls(**kw)


def test_v1_configs_stay_as_older_files_hold_them():
    cfg = CPCACodec(allocation="greedy", n_components=2, n_clusters=2).get_config()
    assert not {"gamma", "noise", "noise_kappa", "noise_rule"} & set(cfg)
    assert not {"gamma", "noise", "noise_kappa"} & set(KSVDCodec(threshold="relative", n_atoms=4).get_config())


def _low_rank(n, m, rank, sigma, seed):
    """n HRDFs of m x m x 3 values: a mean plus ``rank`` strong components, plus white Gaussian
    noise of variance sigma^2 per value (recorded). -> (clean, noisy)."""
    rng = np.random.default_rng(seed)
    D = m * m * 3
    B = np.linalg.qr(rng.normal(size=(D, rank)))[0].T                       # orthonormal (rank, D)
    W = rng.normal(size=(n, rank)) * sigma * np.sqrt(40.0 * n) / np.sqrt(n)  # each component ~ 40 x its noise
    C = 5.0 + W @ B
    X = C + rng.normal(size=C.shape) * sigma
    shape = (n, m, m, 3)
    clean = slfcl.SurfaceLightField(C.reshape(shape).astype(np.float32), atlas_shape=(n // 20, 20))
    var = np.full(shape, sigma * sigma, np.float32)
    noisy = slfcl.SurfaceLightField(X.reshape(shape).astype(np.float32), atlas_shape=(n // 20, 20), variance=var)
    return clean, noisy


def test_noise_aware_cpca_leaves_out_the_energy_the_noise_predicts(runtime):
    """One cluster, a mean and r strong components plus white noise: the support keeps the r
    components (eigenvalue ~ 41 n sigma^2 > kappa n sigma^2) and none of the noise ones (the
    largest noise eigenvalue, Marchenko-Pastur: sigma^2 (sqrt(n) + sqrt(D))^2 < kappa n sigma^2
    here), so what it leaves out of the noisy input is the noise outside the kept subspace:
    E = sigma^2 (n - 1)(D - r) (the mean takes one dof per value), a chi-square of that many dof
    (relative sd sqrt(2 / dof)); the quantisation adds what the same codec leaves out of the clean
    input. A noise-blind CPCA at the same bits keeps noise components and leaves out less."""
    n, m, r, sigma = 400, 6, 3, 0.01
    D = m * m * 3
    assert (math.sqrt(n) + math.sqrt(D)) ** 2 < CPCA_KAPPA * n
    clean, noisy = _low_rank(n, m, r, sigma, seed=4)
    kw = dict(n_clusters=1, iterations=0, bits=14.0)
    aware = CPCACodec(noise="variance", **kw)
    back = slfcl.decode(aware.encode(noisy))
    assert aware.stats_["components"] == [r]
    left = float(np.sum((noisy.radiance.astype(np.float64) - back.radiance) ** 2))
    predicted = sigma ** 2 * (n - 1) * (D - r)
    quant = CPCACodec(noise="off", n_components=r, **kw)
    qerr = float(np.sum((clean.radiance.astype(np.float64) - slfcl.decode(quant.encode(clean)).radiance) ** 2))
    tol = 5 * math.sqrt(2 / ((n - 1) * (D - r))) + qerr / predicted
    assert abs(left / predicted - 1) < tol, (left / predicted, tol)
    blind = CPCACodec(noise="off", **kw)
    left_blind = float(np.sum((noisy.radiance.astype(np.float64) - slfcl.decode(blind.encode(noisy)).radiance) ** 2))
    assert blind.stats_["components"][0] > r and left_blind < (1 - tol) * predicted
    # Against the truth the support is the better file: it keeps only the noise inside its r components.
    err = float(np.sum((clean.radiance.astype(np.float64) - back.radiance) ** 2))
    assert err == pytest.approx(sigma ** 2 * n * (r + 1), rel=5 * math.sqrt(2 / (n * (r + 1))) + qerr / err)


def test_wiener_rule_shrinks_each_component_by_its_noise(runtime):
    """Rule "wiener": the stored weights of component j are the least-squares ones times
    1 - N_j / eigenvalue_j (kept where the eigenvalue exceeds N_j: some noise components too, with
    small gains). Along the one strong component (eigenvalue ~ 41 N, the support rule's only one)
    the file's weights carry (1 - N / eigenvalue)^2 of the support rule's energy."""
    n, m, sigma = 400, 4, 0.01
    clean, noisy = _low_rank(n, m, 1, sigma, seed=5)
    kw = dict(n_clusters=1, iterations=0, bits=14.0, noise="variance")
    sup = slfcl.decode(CPCACodec(noise_rule="support", **kw).encode(noisy)).radiance.astype(np.float64)
    wie = slfcl.decode(CPCACodec(noise_rule="wiener", **kw).encode(noisy)).radiance.astype(np.float64)
    mu = sup.reshape(n, -1).mean(axis=0)                             # the stored mean (weights: zero mean)
    S, Wn = sup.reshape(n, -1) - mu, wie.reshape(n, -1) - mu
    u = np.linalg.svd(S, full_matrices=False)[2][0]
    es, ew = np.sum((S @ u) ** 2), np.sum((Wn @ u) ** 2)
    assert es == pytest.approx(np.sum(S * S), rel=1e-6)              # the support kept one component
    lam, N = es, sigma ** 2 * n                                       # N: its noise energy (white, unit-norm row)
    assert ew / es == pytest.approx((1 - N / lam) ** 2, rel=2e-3)
    assert np.sum(Wn * Wn) > ew                                       # and noise components, shrunk


def test_ksvd_support_keeps_no_step_at_or_below_kappa_times_its_noise():
    """The planner's support (definition): a path step stays only where its gain exceeds
    kappa x its noise, and a path stops at its first step that does not."""
    rng = np.random.default_rng(2)
    n, T, A = 40, 6, 9
    R = np.sort(rng.uniform(0, 1, size=(n, T + 1)), axis=1)[:, ::-1].copy() * 10
    order = np.stack([rng.permutation(A)[:T] for _ in range(n)])
    g = R[:, :-1] - R[:, 1:]
    step_noise = g / rng.uniform(1, 8, size=g.shape)              # gain / noise in [1, 8]: some pass kappa 4
    codec = KSVDCodec(n_atoms=A, noise="variance", prune=False)
    plan = codec._planner(R, order, A, 50, step_noise=step_noise)
    ok = np.cumprod(g > codec.noise_kappa * step_noise, axis=1).astype(bool)
    for s in (1e-4, 1e-2, 1.0):
        kt = plan(s)[2]
        assert not np.any(kt & ~ok)
    assert plan(1e-4)[2].sum() == ok.sum() and ok.sum() < ok.size       # fine steps keep all the support
    assert KSVDCodec(n_atoms=A, prune=False)._planner(R, order, A, 50)(1e-4)[2].all()


def test_ksvd_codes_of_a_zero_atom_are_least_norm(rng):
    """The refit on the stored atoms: regular systems solved exactly; a singular one (an atom
    stored as zeros) by least squares, its coefficient 0 and the others exact."""
    from slfcl.baselines.ksvd import solve_codes
    B = rng.normal(size=(3, 2, 7))
    B[1, 1] = 0.0
    G = np.einsum("rtd,rsd->rts", B, B)
    x = rng.normal(size=(3, 7))
    y = np.einsum("rtd,rd->rt", B, x)
    got = solve_codes(G, y)
    assert got[0] == pytest.approx(np.linalg.solve(G[0], y[0]), rel=1e-10)
    assert got[1, 1] == 0.0 and got[1, 0] == pytest.approx(y[1, 0] / G[1, 0, 0], rel=1e-10)
