"""Numerical stability of the EOB codec on stiff and extreme light fields (issue 7).

Every case encodes and decodes one SLF with warnings raised as errors and checks:
  - the decode is finite and the caller's array is untouched;
  - the error is within what the tolerance promises, per texel (see :func:`promised_error`);
  - the training energy of every cluster never rises;
  - the stored exemplars are orthonormal to 1e-6 (float32 bases);
  - project.cl and reconstruct.cl agree with their float64 twins to 1e-5 on this case's data.

Warnings: ``filterwarnings("error::RuntimeWarning")`` (not ``np.errstate(all="raise")``) because it
turns what NumPy reports by default (divide, overflow, invalid: RuntimeWarning) into an error, but
not underflow, which NumPy ignores by default and which is the expected, harmless fate of squaring
1e-40 radiance. Code that knowingly divides by zero says so locally with np.errstate, which wins.
Only NumPy's warnings: a driver's or a library's warnings (a compiler note on some CPU) are not
what these tests are about.
"""
import numpy as np
import pytest

import slfcl
from slfcl import container, kernels, reference, transfer
from slfcl.eob import train as eob
from slfcl.eob.quant import STEP_DENOM, thresholds2
from slfcl.hemisphere import directions
from slfcl.synthetic import glossy_slf

pytestmark = pytest.mark.filterwarnings("error::RuntimeWarning")

F32_SLACK = 1e-5   # float32 projection / reconstruction rounding, relative to |H|
F32_TINY = 2.0 ** -150   # half the spacing of float32 denormals: the output's absolute precision


def codec(**kw):
    args = dict(n_clusters=3, n_exemplars=3, train_sparsity=4, tolerance=0.05, train_fraction=1.0, max_iter=6,
                tol=0.0, basis_dtype="float32", random_state=1, threshold="relative")  # a per-HRDF promise
    args.update(kw)
    return slfcl.EOBCodec(**args)


def promised_error(H, sections, tolerance, threshold):
    """Per texel, the error the codec promises: |H - H^| <= max(sqrt(thr2), value precision) +
    float32 rounding (relative, and the absolute spacing of denormals in the output). thr2 = (tolerance |H|)^2 (relative) or tolerance^2 (absolute); the coder spends
    (1 - QUANT_SHARE) of it on dropped coefficients and the rest on quantisation, and checks the
    quantisation error it really made, so the sum is a hard bound. The value precision is what
    tolerance 0 can reach: half a quantisation step per stored value."""
    thr = np.sqrt(thresholds2(H, tolerance, threshold))
    step = np.exp2(sections["step"].astype(np.float64) / STEP_DENOM)
    floor = 0.5 * step * np.sqrt(sections["count"].astype(np.float64) * H.shape[3])
    norm = np.sqrt(np.sum(H.astype(np.float64) ** 2, axis=(1, 2, 3)))
    return np.maximum(thr, floor) + F32_SLACK * norm + F32_TINY * np.sqrt(H[0].size)


def rel(a, b):
    return np.linalg.norm(np.asarray(a, np.float64) - b) / max(np.linalg.norm(b), 1e-300)


def check(slf, runtime, **kw):
    """Encode + decode with the checks of the module docstring; -> (codec, sections, decoded valid
    radiance, per-texel error, per-texel bound)."""
    c = codec(**kw)
    before = slf.radiance.copy()
    data = c.encode(slf, device=runtime, progress=False)
    assert np.array_equal(slf.radiance, before, equal_nan=True), "encode changed the caller's array"
    back = slfcl.decode(data, device=runtime)
    R = back.radiance
    assert R.shape == slf.radiance.shape and np.all(np.isfinite(R))
    assert np.all(R[~slf.mask] == 0)
    H = slf.radiance[slf.mask].astype(np.float64)
    Hd = R[slf.mask].astype(np.float64)
    header, sec = container.unpack(data)
    # The promise holds for what is coded: y = (H + e)^g - e^g (linear when the file has no
    # transfer); the decode's clamp at 0 only brings y^ nearer to y >= 0.
    g, e = transfer.from_header(header, container.FormatError)
    Hy, Hdy = transfer.forward(H, g, e), transfer.forward(Hd, g, e)
    err = np.sqrt(np.sum((Hdy - Hy) ** 2, axis=(1, 2, 3)))
    bound = promised_error(Hy, sec, c.tolerance, c.threshold)
    worst = int(np.argmax(err - bound)) if err.size else 0
    assert np.all(err <= bound), f"texel {worst}: error {err[worst]:.4g} > bound {bound[worst]:.4g}"
    for k, t in enumerate(c.stats_["training"]):
        E = np.array(t["energy"])
        assert np.all(np.diff(E) <= 0), f"cluster {k}: training energy rose: {E}"
    U, V = sec["U"].astype(np.float64), sec["V"].astype(np.float64)
    for B in list(U) + list(V):
        assert np.max(np.abs(B.T @ B - np.eye(len(B)))) < 1e-6
    twins(Hy.astype(np.float32), sec, c, runtime)
    norm = np.sqrt(np.sum(Hy ** 2, axis=(1, 2, 3)))
    lit = norm > 0
    ratio = float(np.max(err[lit] / bound[lit])) if lit.any() else 0.0
    print(f"max err/|H| {np.max(err[lit] / norm[lit]) if lit.any() else 0.0:.3g}, max err/bound {ratio:.3g}, "
          f"mean count {sec['count'].mean():.2f}")
    return c, sec, Hd, err, bound


def twins(H, sec, c, runtime, max_pairs=400):
    """project.cl and reconstruct.cl against reference.py on this case's data and bases."""
    n = len(H)
    E = len(sec["U"])
    if n == 0 or E == 0:
        return
    U, V = sec["U"].astype(np.float32), sec["V"].astype(np.float32)
    ph = np.arange(n)[:max_pairs]
    pe = np.asarray(sec["exemplar"], np.int64)[ph] % E
    energy = np.sum(H.astype(np.float64) ** 2, axis=(1, 2, 3))
    thr2 = thresholds2(H, c.tolerance, c.threshold)
    T = min(c.train_sparsity, H.shape[1] * H.shape[2])
    res, cnt, _, val = kernels.project(H, U, V, ph, pe, kmax=T, coeffs=True, runtime=runtime)
    rres, rcnt, _, rval = reference.project(H, U, V, ph, pe, np.zeros(n), T)
    e = np.maximum(energy[ph], 1e-300)
    assert np.max(np.abs(res - rres) / e) <= 1e-5
    kept = np.sum(val ** 2, axis=(1, 2))
    assert np.max(np.abs(kept - np.array([np.sum(v ** 2) for v in rval])) / e) <= 1e-5
    res, cnt = kernels.project(H, U, V, ph, pe, thr2, runtime=runtime)
    rres, rcnt, _, _ = reference.project(H, U, V, ph, pe, thr2, H.shape[1] * H.shape[2])
    # float32 may straddle a threshold by one coefficient; thresholds below float32's resolution
    # of |H|^2 (absolute tolerances on very bright texels) only promise the float32 residual.
    fine = thr2[ph] >= 1e-10 * energy[ph]
    assert np.all(np.abs(cnt - rcnt)[fine] <= 1)
    assert np.all(res[~fine] <= thr2[ph][~fine] + 1e-6 * energy[ph][~fine])
    ok = cnt == rcnt
    assert np.max((np.abs(res - rres) / e)[ok], initial=0.0) <= 1e-5
    offset = np.concatenate([[0], np.cumsum(sec["count"], dtype=np.int64)])
    vals = slfcl.eob.quant.dequantise(sec["coef_val"], sec["step"], offset)
    m = min(n, max_pairs)
    m1, m2 = H.shape[1:3]
    out = kernels.reconstruct(U, V, sec["exemplar"][:m], offset[:m + 1], sec["coef_idx"], vals, m1, m2, runtime=runtime)
    ref = reference.reconstruct(U, V, sec["exemplar"][:m], offset[:m + 1], sec["coef_idx"], vals, m1, m2)
    assert rel(out, ref) <= 1e-5


def slf_of(H, **kw):
    return slfcl.SurfaceLightField(np.ascontiguousarray(H, np.float32), **kw)


def glossy(rng, rows=6, cols=7, m1=6, m2=6, c=3, **kw):
    return glossy_slf(rows=rows, cols=cols, m1=m1, m2=m2, channels=c, seed=int(rng.integers(1 << 30)),
                      supersample=1, black_fraction=0.05, **kw).radiance.astype(np.float64)


def ggx(m1, m2, alpha, n_texels, rng, c=3):
    """Unfiltered GGX lobes (normal distribution of the half vector) around random mirror
    directions, sampled at cell centres: alpha = 0.01 puts nearly all energy in one cell."""
    w = directions(m1, m2).reshape(-1, 3)
    out = np.zeros((n_texels, m1 * m2, c))
    for i in range(n_texels):
        th, ph = rng.uniform(0, 1.2), rng.uniform(0, 2 * np.pi)
        r = np.array([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)])
        cos = np.clip(w @ r, -1, 1)
        d = alpha ** 2 / (np.pi * ((alpha ** 2 - 1) * cos ** 2 + 1) ** 2)
        out[i] = d[:, None] * rng.uniform(0.5, 1.0, c)[None, :] + 1e-3
    return out.reshape(n_texels, m1, m2, c)


# --------------------------------------------------------------------------------- HDR values

def test_radiance_spanning_1e_6_to_1e7(runtime, rng):
    H = glossy(rng, rows=8, cols=8)
    H *= 10.0 ** rng.uniform(-6, 7, (len(H), 1, 1, 1)) / np.maximum(H.max(axis=(1, 2, 3), keepdims=True), 1e-30)
    H[0] = 1e-6
    H[0, 1, 2] = 1e7                      # one texel spanning the whole range itself
    H[1] = glossy(rng)[2] * 1e7 / 50
    check(slf_of(H), runtime, tolerance=0.02)
    check(slf_of(H), runtime, tolerance=0.02, threshold="absolute")


def test_values_above_float16_range(runtime, rng):
    H = glossy(rng) / 50.0 * 3e6           # peaks far above 65504, float16's largest value
    # Linear (gamma = 1): coded values above float16's range too (a transfer would bring them under).
    c, sec, Hd, _, _ = check(slf_of(H), runtime, tolerance=0.01, gamma=1.0)
    assert Hd.max() > 65504
    # float16 bases stay in range too (|entries| <= 1); their own rounding adds ~1e-3 relative.
    data = codec(tolerance=0.01, basis_dtype="float16", gamma=1.0).encode(slf_of(H), device=runtime, progress=False)
    back = slfcl.decode(data, device=runtime).radiance.astype(np.float64)
    assert np.all(np.isfinite(back))
    lit = H.max(axis=(1, 2, 3)) > 0
    per = np.sqrt(np.sum((back - H)[lit] ** 2, axis=(1, 2, 3)) / np.sum(H[lit] ** 2, axis=(1, 2, 3)))
    assert per.max() <= 0.01 + 4e-3


def test_denormals(runtime, rng):
    H = glossy(rng)
    H = H / H.max() * 1e-38
    H[:10] *= 1e-2                          # 1e-40: float32 denormals
    H[10, 0, 0, 0] = 1.4e-45                # the smallest denormal alone in a texel
    H[10, 1:] = 0.0
    c, sec, Hd, err, bound = check(slf_of(H), runtime, tolerance=0.05)
    lit = H[:11].max(axis=(1, 2, 3)) > 0
    assert np.all(Hd[:11][lit].max(axis=(1, 2, 3)) > 0)   # not flushed to zero


# ---------------------------------------------------------------------------- degenerate data

def test_all_zero_slf(runtime):
    H = np.zeros((17, 5, 4, 3))
    c, sec, Hd, _, _ = check(slf_of(H), runtime)
    assert np.all(Hd == 0) and sec["count"].sum() == 0 and sec["U"].shape[0] == 0


def test_single_texel(runtime, rng):
    G = glossy(rng)
    lit = np.flatnonzero(G.reshape(len(G), -1).any(axis=1))   # glossy() blackens some: pick a lit one
    H = G[lit[0]:lit[0] + 1]
    c, sec, Hd, _, _ = check(slf_of(H), runtime, n_clusters=8, n_exemplars=4)
    assert sec["U"].shape[0] == 1


def test_fewer_texels_than_clusters(runtime, rng):
    H = glossy(rng)[:3]
    c, *_ = check(slf_of(H), runtime, n_clusters=16, n_exemplars=2)
    assert c.stats_["clusters"] <= 3


def test_cluster_smaller_than_K(runtime, rng):
    # Constructed, not left to K-means over random lobes: 28 texels of one lobe shape (brightness
    # and a 1 % ripple vary; the clustering feature ignores brightness) and 2 of one sharp lobe
    # at two brightnesses. Any 2-means split but this one costs far more: the small cluster is those 2.
    G = glossy(rng, rows=2, cols=3)
    one = G[np.argmax(G.sum(axis=(1, 2, 3)))]          # a lit one (glossy() blackens a few)
    H = one[None] * rng.uniform(0.2, 5.0, (30, 1, 1, 1)) * (1 + 0.01 * rng.standard_normal((30,) + one.shape))
    H[:2] = ggx(6, 6, 0.05, 1, rng) * np.array([1.0, 3.0])[:, None, None, None]
    c, sec, *_ = check(slf_of(H), runtime, n_clusters=2, n_exemplars=6)
    sizes = sorted(t["train_hrdfs"] for t in c.stats_["training"])
    assert sizes == [2, 28], sizes          # train_fraction 1: every HRDF of a cluster trains it


def test_K_is_one(runtime, rng):
    check(slf_of(glossy(rng)), runtime, n_exemplars=1)


@pytest.mark.parametrize("mixed", [False, True])
def test_constant_hrdfs_cost_one_coefficient(runtime, rng, mixed):
    n = 40
    H = np.ones((n, 6, 7, 3)) * rng.uniform(0.01, 100, (n, 1, 1, 3))
    if mixed:                               # diffuse texels among glossy ones
        G = glossy(rng, rows=5, cols=8, m1=6, m2=7)
        H = np.concatenate([G, H])
    c, sec, *_ = check(slf_of(H), runtime, tolerance=0.01, n_clusters=4)
    flat = slice(len(H) - n, len(H))
    assert np.all(sec["count"][flat] == 1), sec["count"][flat]


def test_rank_one_hrdfs(runtime, rng):
    n, m1, m2 = 50, 7, 5
    a, b = rng.random((n, m1)), rng.random((n, m2))
    H = np.einsum("ni,nj->nij", a, b)[..., None] * rng.uniform(0.5, 2, (n, 1, 1, 3))
    check(slf_of(H), runtime, tolerance=0.02)
    # One lobe shape at many brightnesses: the bases learn it, one coefficient each.
    H1 = np.outer(a[0], b[0])[None, :, :, None] * rng.uniform(0.1, 10, (n, 1, 1, 1))
    # Linear (gamma = 1): a power transfer of a rank-one lobe is not rank one.
    c, sec, *_ = check(slf_of(H1), runtime, tolerance=1e-3, n_clusters=1, gamma=1.0)
    assert np.all(sec["count"] == 1)


def test_thousands_of_identical_hrdfs(runtime, rng):
    one = glossy(rng)[5]
    H = np.repeat(one[None], 3000, axis=0)
    c, sec, Hd, _, _ = check(slf_of(H), runtime, n_clusters=8, n_exemplars=4, train_fraction=0.5)
    assert np.all(Hd == Hd[0])              # identical input, identical codes, identical decode
    assert np.unique(sec["count"]).size == 1


# ------------------------------------------------------------------------------ sharp lobes

def test_delta_lobe(runtime, rng):
    n, m1, m2 = 30, 8, 8
    H = np.zeros((n, m1, m2, 3))
    H[np.arange(n), rng.integers(0, m1, n), rng.integers(0, m2, n)] = rng.uniform(1, 1e4, (n, 3))
    c, sec, *_ = check(slf_of(H), runtime, tolerance=0.01)
    check(slf_of(H), runtime, tolerance=0.0)


def test_near_mirror_ggx(runtime, rng):
    H = ggx(16, 16, 0.01, 24, rng)
    check(slf_of(H), runtime, tolerance=0.02, train_sparsity=8)


# ------------------------------------------------------------------------------- parameters

@pytest.mark.parametrize("T", [1, 36])
def test_train_sparsity_extremes(runtime, rng, T):
    check(slf_of(glossy(rng)), runtime, train_sparsity=T)


@pytest.mark.parametrize("tolerance", [0.0, 1.0, 3.0])
def test_tolerance_extremes(runtime, rng, tolerance):
    H = glossy(rng)
    c, sec, Hd, err, _ = check(slf_of(H), runtime, tolerance=tolerance)
    if tolerance >= 1:                      # the empty code meets the promise: nothing stored
        assert sec["count"].sum() == 0 and np.all(Hd == 0)
    else:   # lossless to the value precision: half a step of 2^(1/8) |peak| / 32767 per stored value
        y = transfer.forward(H, c.gamma, transfer.offset_for(H))         # what is coded (every texel valid)
        norm = np.sqrt(np.sum(y ** 2, axis=(1, 2, 3)))
        per_value = 0.5 * 2 ** (1 / STEP_DENOM) / 32767
        assert np.all(err <= per_value * np.sqrt(sec["count"] * H.shape[3]) * norm + F32_SLACK * norm)


@pytest.mark.parametrize("m1,m2,c,n", [(5, 11, 3, 40), (1, 1, 3, 30), (1, 1, 1, 30), (2, 2, 1, 40), (2, 2, 3, 40),
                                       (64, 64, 1, 6), (7, 3, 1, 40)])
def test_angular_shapes_and_channels(runtime, rng, m1, m2, c, n):
    H = glossy_slf(rows=1, cols=n, m1=m1, m2=m2, channels=c, seed=int(rng.integers(1 << 30)), supersample=1).radiance
    T = min(4, m1 * m2)
    check(slfcl.SurfaceLightField(H), runtime, train_sparsity=T, n_exemplars=2, max_iter=3)


# ------------------------------------------------------------------------------- Procrustes

def _polar_checks(Z, prev, rng):
    P = eob.polar(Z, prev)
    m = len(Z)
    assert np.all(np.isfinite(P))
    assert np.max(np.abs(P.T @ P - np.eye(m))) < 1e-12
    s = np.linalg.svd(Z, compute_uv=False)
    # Optimal: tr(P^T Z) reaches the nuclear norm, the maximum over orthonormal matrices.
    assert np.trace(P.T @ Z) >= s.sum() * (1 - 1e-9) - 1e-300
    return P


@pytest.mark.parametrize("rank", [0, 1, 3, 5])
@pytest.mark.parametrize("scale", [1e-300, 1.0, 1e300])
def test_polar_rank_deficient(rng, rank, scale):
    m = 6
    prev = np.linalg.qr(rng.normal(size=(m, m)))[0]
    A, B = np.linalg.qr(rng.normal(size=(m, m)))[0], np.linalg.qr(rng.normal(size=(m, m)))[0]
    Z = scale * (A[:, :rank] * rng.uniform(1, 2, rank)) @ B[:, :rank].T
    P = _polar_checks(Z, prev, rng)
    # On the determined subspace P maps as Z does; on the rest it is the orthonormal map onto
    # the complement of Z's range nearest to prev (the eps * prev term decides only there).
    assert np.allclose(P @ B[:, :rank], A[:, :rank], atol=1e-8)
    N, Ac = B[:, rank:], A[:, rank:]
    u, _, vt = np.linalg.svd(Ac.T @ prev @ N)
    assert np.allclose(P @ N, Ac @ (u @ vt), atol=1e-6)
    if rank == 0:
        assert np.allclose(P, prev, atol=1e-12)


@pytest.mark.parametrize("sv", [[2, 2, 2, 1], [1, 1, 1, 1], [3, 3, 1e-13, 1e-13], [5, 1, 1, 0]])
def test_polar_repeated_singular_values(rng, sv):
    m = len(sv)
    A, B = np.linalg.qr(rng.normal(size=(m, m)))[0], np.linalg.qr(rng.normal(size=(m, m)))[0]
    Z = (A * np.array(sv, float)) @ B.T
    prev = np.linalg.qr(rng.normal(size=(m, m)))[0]
    P = _polar_checks(Z, prev, rng)
    if min(sv) > 1e-6:                      # full rank: the polar factor is unique, A B^T
        assert np.allclose(P, A @ B.T, atol=1e-6)


def test_training_on_degenerate_clusters_stays_orthonormal(runtime, rng):
    """train_cluster itself (float64 bases): identical, rank-1 and zero-padded HRDFs."""
    one = glossy(rng)[0].astype(np.float32)
    for H in (np.repeat(one[None], 50, 0), np.concatenate([one[None], np.zeros((9,) + one.shape, np.float32)])):
        res = eob.train_cluster(H, 4, 3, max_iter=5, tol=0.0, rng=rng, runtime=runtime)
        assert np.all(np.diff(res.energy) <= 0)
        for B in list(res.U) + list(res.V):
            assert np.max(np.abs(B.T @ B - np.eye(len(B)))) < 1e-6


# ------------------------------------------------------------------------------- bad input

ALL_CODECS = [lambda: codec(), lambda: slfcl.get_codec({"id": "cpca", "n_clusters": 2, "n_components": 2}),
              lambda: slfcl.get_codec({"id": "sh", "order": 1}),
              lambda: slfcl.get_codec({"id": "ksvd", "n_atoms": 8, "sparsity": 2, "ksvd_iter": 1})]


@pytest.mark.parametrize("make", ALL_CODECS, ids=["eob", "cpca", "sh", "ksvd"])
def test_bad_radiance_is_refused_before_any_work_and_input_is_untouched(runtime, rng, make):
    c = make()
    slf = slf_of(glossy(rng, rows=3, cols=4, m1=4, m2=4))
    before = slf.radiance.copy()
    c.encode(slf, device=runtime, progress=False)
    assert np.array_equal(slf.radiance, before)
    # Arrays changed after the SLF was made are checked again at encode, naming texel and value.
    for value, what in ((np.nan, "NaN"), (np.inf, "infinite"), (-2.0, "negative")):
        slf.radiance[7, 1, 2, 0] = value
        with pytest.raises(ValueError, match=rf"{what} at texel 7 .*direction \(1, 2\), channel 0"):
            c.encode(slf, device=runtime, progress=False)
        slf.radiance[7, 1, 2, 0] = 1.0
    slf.radiance = slf.radiance.astype(np.float64)
    with pytest.raises(ValueError, match="float32"):
        c.encode(slf, device=runtime, progress=False)
    for bad in (np.zeros((4, 4, 3), np.float32), np.zeros((2, 4, 4, 2), np.float32)):
        with pytest.raises(ValueError, match="rank 3|C = 1 or 3"):
            c.encode(bad, device=runtime, progress=False)
    with pytest.raises(TypeError):
        c.encode([[1.0]], device=runtime, progress=False)


@pytest.mark.parametrize("kw,what", [
    ({"n_clusters": 0}, "n_clusters"), ({"n_exemplars": 0}, "n_exemplars"), ({"tolerance": -1e-9}, "tolerance"),
    ({"tolerance": float("inf")}, "tolerance"), ({"train_fraction": 0.0}, "train_fraction"),
    ({"train_fraction": 1.0000001}, "train_fraction"), ({"train_fraction": -0.5}, "train_fraction"),
    ({"train_sparsity": 0}, "train_sparsity"), ({"n_clusters": 2.5}, "n_clusters"), ({"n_clusters": True}, "n_clusters"),
])
def test_impossible_parameters_name_themselves(kw, what):
    with pytest.raises(ValueError, match=what):
        codec(**kw)


def test_train_sparsity_beyond_the_hrdf_is_refused_before_clustering(monkeypatch, rng):
    from slfcl import cluster
    monkeypatch.setattr(cluster, "kmeans", lambda *a, **k: pytest.fail("clustering ran before the check"))
    with pytest.raises(ValueError, match="train_sparsity = 10 exceeds the m1\\*m2 = 9"):
        codec(train_sparsity=10).encode(slf_of(glossy(rng, m1=3, m2=3)), progress=False)


# Kernel builds on any x86-64 CPU (issue 22) ---------------------------------------------------------

def _fresh_runtime(runtime):
    """A Runtime of the same device with an empty program cache (the shared one has built before)."""
    from slfcl.cl import Runtime
    return Runtime(runtime.device)


def test_a_build_log_is_kept_from_users_and_shown_on_request(runtime, capfd, monkeypatch):
    """A program whose compiler says something (here: a macro redefined, on any device) builds
    without a warning reaching the user; SLFCL_SHOW_BUILD_LOG=1 prints the log on stderr."""
    import warnings
    noisy = {"M1": 4, "M2": 4, "NC": 1, "KW": 16, "MM": 16}   # project.cl defines MM itself
    monkeypatch.delenv("SLFCL_SHOW_BUILD_LOG", raising=False)
    rt = _fresh_runtime(runtime)
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        rt.program(("project.cl",), noisy)
    assert [str(w.message) for w in seen] == []
    log = rt.build_logs[(("project.cl",), tuple(sorted(noisy.items())))]
    if not log:   # a driver that keeps no log: nothing to show, nothing shown
        assert capfd.readouterr().err == ""
        return
    assert "MM" in log
    assert capfd.readouterr().err == ""
    monkeypatch.setenv("SLFCL_SHOW_BUILD_LOG", "1")
    rt = _fresh_runtime(runtime)
    rt.program(("project.cl",), noisy)
    err = capfd.readouterr().err
    assert "build log of project.cl" in err and "MM" in err


def _clang():
    import shutil
    for name in ("clang-15", "clang"):
        if shutil.which(name):
            return shutil.which(name)
    return None


def _programs():
    """Every program slfcl builds, as (files, defines), with the specialisations the code makes:
    project.cl's key widths with and without coefficients, reconstruct.cl's row widths, the
    blocks' decode, the baselines' decoders, each registered codec's (its shading subclasses', and the raw SLF's)
    shader and cell-cache decode pass, for one and three channels."""
    import slfcl.baselines  # noqa: F401  (registers the baseline codecs)
    from slfcl import codecs, render
    progs = [(("project.cl",), {"M1": 64, "M2": 64, "NC": 1, "KW": kw, **extra})
             for kw in (16, 8, 4, 2, 1) for extra in ({}, {"WRITE_COEFFS": 1})]
    progs += [(("reconstruct.cl",), kernels.defines(8, m2, nc, VW=kernels.vector_width(m2)))
              for m2 in (64, 16, 8, 4, 6, 5) for nc in (1, 3)]
    progs += [((f,), kernels.defines(16, 16, 3)) for f in ("cpca.cl", "ksvd.cl", "sh.cl")]
    progs += [(("blocks.cl",), {"BB": bb, "D": 768}) for bb in (4, 9, 16)]      # slfcl.eob.blocks' decode
    # A codec's shading subclasses (slfcl.eob.codec.EOBSegments: files coded in blocks) have shaders too.
    shading = [sub for c in codecs._REGISTRY.values() for sub in c.__subclasses__() if sub.shader is not c.shader]
    for cls in [render.RawSLF, *codecs._REGISTRY.values(), *shading]:
        shader = getattr(cls, "shader", None)
        if shader is None:
            continue
        for nc in (1, 3):
            d = {**kernels.defines(16, 16, nc), **shader.defines, **({shader.bound: 8} if shader.bound else {})}
            progs.append((shader.files, d))
            if shader.cells is not None:
                progs.append((shader.cell_files, d))
    progs.append((("pixels.cl",), {"RUN": kernels.LIST_RUN}))     # the renderer's lists of object pixels
    progs.append((("bench.cl",), {"NC": 3}))   # tools/bench_render.py's memory floor
    return progs


def test_every_kernel_file_is_in_a_program_checked_for_its_abi():
    from slfcl.cl import kernel_dir
    files = {p.name for p in kernel_dir().iterdir() if p.name.endswith(".cl")}
    used = {"common.cl"} | {f for fs, _ in _programs() for f in fs}
    assert files - used == set(), "add these kernels' programs to _programs()"
    assert used - files == set()


@pytest.mark.parametrize("march", ["haswell", "x86-64", "skylake-avx512"])
def test_no_kernel_passes_a_vector_whose_abi_depends_on_the_cpu(march):
    """Every program compiled by clang (PoCL's compiler: Debian's PoCL depends on clang-15) for an
    AVX2 CPU without AVX-512, for plain x86-64 and for AVX-512 (each takes another common.cl FW): no call passes or returns a vector whose ABI
    depends on the CPU's extensions (clang's -Wpsabi, e.g. a float16 to fma or vstore16 without
    avx512f; PoCL's log of such a build made pyopencl raise a CompilerWarning on AVX2 machines).
    Fails, not skips, without clang: where PoCL is, its compiler is."""
    import os
    import subprocess
    from concurrent.futures import ThreadPoolExecutor
    from slfcl.cl import program_source
    clang = _clang()
    assert clang is not None, "no clang-15 (PoCL's compiler) to compile OpenCL C for another CPU"

    def compile_(prog):
        files, d = prog
        r = subprocess.run([clang, "-x", "cl", "-cl-std=CL1.2", "-Xclang", "-finclude-default-header",
                            "-target", "x86_64-unknown-linux-gnu", f"-march={march}", "-O2", "-S", "-emit-llvm",
                            "-o", "/dev/null", "-"], input=program_source(files, d),
                           capture_output=True, text=True, timeout=120)
        return files, d, r
    with ThreadPoolExecutor(max(1, min(4, os.cpu_count() or 1))) as pool:
        results = list(pool.map(compile_, _programs()))
    for files, d, r in results:
        assert r.returncode == 0, (files, d, r.stderr[-2000:])
    bad = [(files, d, [x for x in r.stderr.splitlines() if "Wpsabi" in x][:3])
           for files, d, r in results if "Wpsabi" in r.stderr]
    assert bad == [], bad


@pytest.mark.parametrize("fw", [4, 8])
def test_every_vector_width_gives_the_same_bits(runtime, rng, monkeypatch, fw):
    """common.cl's FW (the widest vector a built-in may take: 16 with AVX-512, 8 with AVX, 4 on any
    x86-64) splits reconstruct.cl's rows and the cell-cache decode passes' 16 lanes: per lane the
    same operations, so each narrower width gives this CPU's bits (set by hand here, where the
    CPU picks one)."""
    from dataclasses import replace
    from slfcl.baselines.cpca import CPCACodec
    from slfcl.eob import EOBCodec
    from slfcl.render import Renderer
    from test_lod import smooth_gbuffer

    m1, K, nc = 5, 3, 3
    for m2 in (32, 24):       # rows of 16- and 8-wide vectors
        n = int(rng.integers(20, 40))
        U = np.linalg.qr(rng.normal(size=(K, m1, m1)))[0].astype(np.float32)
        V = np.linalg.qr(rng.normal(size=(K, m2, m2)))[0].astype(np.float32)
        cnt = rng.integers(0, 12, n)
        offset = np.concatenate([[0], np.cumsum(cnt)])
        idx = np.concatenate([np.sort(rng.choice(m1 * m2, c, replace=False)) for c in cnt]).astype(np.uint16)
        val = rng.normal(size=(offset[-1], nc)).astype(np.float32)
        ex = rng.integers(0, K, n)
        args = (U, V, ex, offset, idx, val, m1, m2)
        native = kernels.reconstruct(*args, runtime=runtime)
        with monkeypatch.context() as mp:
            plain = kernels.defines
            mp.setattr(kernels, "defines", lambda *a, **k: {**plain(*a, **k), "FW": fw})
            narrow = kernels.reconstruct(*args, runtime=runtime)
        assert np.array_equal(native.view(np.uint32), narrow.view(np.uint32)), m2

    slf = glossy_slf(9, 7, 7, 21, seed=int(rng.integers(1 << 30)), invalid_fraction=0.2)
    gb = smooth_gbuffer(rng, 23, 37, ["o"])
    for codec in (EOBCodec(n_clusters=3, n_exemplars=3, train_sparsity=6, max_iter=3, tolerance=0.005),
                  CPCACodec(n_clusters=3, n_components=4, allocation="uniform", iterations=1)):
        files = {"o": codec.encode(slf, progress=False)}
        native = Renderer(files, device=runtime)
        cls = type(codec)
        monkeypatch.setattr(cls, "shader", replace(cls.shader, defines={**cls.shader.defines, "FW": fw}))
        narrow = Renderer(files, device=runtime)
        monkeypatch.undo()
        assert narrow._defines["FW"] == fw and "FW" not in native._defines
        a, b = native.render(gb), narrow.render(gb)
        assert native.cache_stats == narrow.cache_stats and native.cache_stats["cells"] > 0 and np.isfinite(a).all()
        assert np.array_equal(np.asarray(a).view(np.uint32), np.asarray(b).view(np.uint32)), cls.__name__
