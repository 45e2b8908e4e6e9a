"""The baseline codecs (CPCA, SH, K-SVD): decode kernels against their float64 twins on fresh
random data of awkward sizes, round trips through the container, damage, config, parameters."""
import numpy as np
import pytest

import slfcl
from slfcl import container, metrics
from slfcl.baselines import CPCACodec, KSVDCodec, SHCodec, kernels, reference
from slfcl.baselines.sh import fit_matrix, sh_basis
from slfcl.synthetic import glossy_slf


pytestmark = pytest.mark.usefixtures("one_blas_thread")


@pytest.fixture(scope="module")
def slf():
    return glossy_slf(rows=11, cols=13, m1=6, m2=7, seed=5, invalid_fraction=0.1, black_fraction=0.05)


def rel(a, b):
    return np.linalg.norm(np.asarray(a, np.float64) - b) / max(np.linalg.norm(b), 1e-300)


def halves(rng, shape, spread=2.0):
    return (rng.normal(size=shape) * np.exp(rng.normal(0, spread, shape))).clip(-6e4, 6e4).astype(np.float16)


# Kernels against their twins ------------------------------------------------------------------

@pytest.mark.parametrize("n,m1,m2,c,K", [(997, 7, 13, 3, 5), (211, 16, 16, 1, 3), (37, 1, 1, 3, 2), (101, 2, 9, 3, 7)])
def test_cpca_kernel_matches_twin(runtime, rng, n, m1, m2, c, K):
    D = m1 * m2 * c
    q = rng.integers(0, 9, K)
    q[0] = 0                                             # a cluster with only a mean
    comp_off = np.concatenate([[0], np.cumsum(q)])
    mean, mean_e = halves(rng, (K, D)), rng.integers(-20, 21, K).astype(np.int8)
    comp = halves(rng, (int(comp_off[-1]), D), 0.5)
    cluster = rng.integers(0, K, n)
    w_off = np.concatenate([[0], np.cumsum(q[cluster])])
    weight, w_e = halves(rng, (int(w_off[-1]),)), rng.integers(-20, 21, n).astype(np.int8)
    out = kernels.cpca_decode(mean, mean_e, comp, comp_off, cluster, weight, w_off, w_e, m1, m2, c, runtime=runtime)
    ref = reference.cpca_decode(mean, mean_e, comp, comp_off, cluster, weight, w_off, w_e, m1, m2, c)
    assert out.shape == (n, m1, m2, c) and out.dtype == np.float32
    assert rel(out, ref) <= 1e-5


@pytest.mark.parametrize("n,m1,m2,c,A,kmax", [(997, 7, 13, 3, 37, 9), (211, 16, 16, 1, 300, 20), (61, 1, 1, 1, 2, 2)])
def test_ksvd_kernel_matches_twin(runtime, rng, n, m1, m2, c, A, kmax):
    D = m1 * m2 * c
    atoms = halves(rng, (A, D), 0.3)
    count = rng.integers(0, kmax + 1, n)
    count[::7] = 0                                       # black texels: no pairs
    offset = np.concatenate([[0], np.cumsum(count)])
    atom = np.concatenate([rng.choice(A, k, replace=False) for k in count]).astype(np.uint16)
    value, expo = halves(rng, (int(offset[-1]),)), rng.integers(-30, 31, n).astype(np.int8)
    out = kernels.ksvd_decode(atoms, offset, atom, value, expo, m1, m2, c, runtime=runtime)
    ref = reference.ksvd_decode(atoms, offset, atom, value, expo, m1, m2, c)
    assert rel(out, ref) <= 1e-5
    assert np.all(out[count == 0] == 0)


@pytest.mark.parametrize("n,m1,m2,c,Lmax", [(331, 7, 13, 3, 8), (97, 16, 16, 1, 15), (53, 3, 5, 3, 2), (17, 1, 1, 1, 0)])
def test_sh_kernel_matches_twin(runtime, rng, n, m1, m2, c, Lmax):
    order = rng.integers(0, Lmax + 1, n).astype(np.uint8)
    order[0] = Lmax
    total = int(np.sum((order.astype(int) + 1) ** 2))
    coef, expo = halves(rng, (total, c), 1.0), rng.integers(-20, 21, n).astype(np.int8)
    out = kernels.sh_decode(order, coef, expo, m1, m2, runtime=runtime)
    ref = reference.sh_decode(order, coef, expo, m1, m2)
    assert out.shape == (n, m1, m2, c)
    # Per texel: orders differ, so a few high-order texels must not hide the others' error.
    for i in range(n):
        assert rel(out[i], ref[i]) <= 1e-5, (i, int(order[i]))


def test_sh_basis_is_real_sh(rng):
    """The encoder's basis (the kernel's recurrence, float64) against scipy's complex SH."""
    w = rng.normal(size=(101, 3))
    w /= np.linalg.norm(w, axis=1, keepdims=True)
    w[0] = [0, 0, 1]                                     # the pole: phi undefined
    assert np.max(np.abs(sh_basis(w, 14) - reference.real_sh(w, 14))) < 1e-11
    # Orthonormal over the sphere: a fine equal-area grid on both hemispheres.
    from slfcl.hemisphere import directions
    d = directions(96, 96).reshape(-1, 3)
    d = np.concatenate([d, d * [1, 1, -1]])
    B = sh_basis(d, 4)
    G = B.T @ B * (4 * np.pi / len(d))
    assert np.max(np.abs(G - np.eye(len(G)))) < 1e-3


def test_sh_fit_stays_stable_when_basis_fills_the_hemisphere():
    """(L+1)^2 up to m1*m2: unregularised, the hemisphere's nearly dependent SH give a
    least-squares operator of norm ~1e5-1e6 (float16 coefficients then cancel); damped it stays
    small and still reproduces low-order content."""
    from slfcl.hemisphere import directions
    m1 = m2 = 16
    for L in (8, 15):
        assert np.linalg.norm(fit_matrix(m1, m2, L, 0.0), 2) > 1e4
        A = fit_matrix(m1, m2, L, 1e-6)
        assert np.all(np.isfinite(A)) and np.linalg.norm(A, 2) < 100
        B = sh_basis(directions(m1, m2).reshape(-1, 3), L)
        h = B[:, 2] + 0.5 * B[:, 0]                      # l <= 1 content
        assert rel(B @ (A @ h), h) < 1e-3


# Round trips --------------------------------------------------------------------------------

CODECS = [
    lambda: CPCACodec(n_clusters=4, n_components=3),
    lambda: CPCACodec(n_clusters=3, n_components=2, allocation="uniform", iterations=0),
    lambda: SHCodec(order=3),
    lambda: SHCodec(order=2.4),
    lambda: KSVDCodec(n_atoms=24, sparsity=4, tolerance=0.1, ksvd_iter=1),
    lambda: KSVDCodec(n_atoms=24, sparsity=3, tolerance=0.05, threshold="absolute", max_coefs=5, ksvd_iter=0),
]


# SNR floors a little under what each reaches on this SLF (measured 14.7, 10.9, 13.9, 12.7, 19.7,
# 19.5 dB; the first and fifth are the "rd" defaults at their 20:1 budget); a decoder that outputs
# each texel's mean reaches 5.6 dB.
SNR_FLOORS = [14.0, 10.0, 13.0, 12.0, 19.0, 19.0]


@pytest.mark.parametrize("make,floor", list(zip(CODECS, SNR_FLOORS)))
def test_round_trip(runtime, slf, make, floor):
    codec = make()
    before = slf.radiance.copy()
    data = codec.encode(slf)
    assert np.array_equal(before, slf.radiance)          # the caller's array is never touched
    back = slfcl.decode(data)
    assert back.radiance.shape == slf.radiance.shape
    assert np.array_equal(back.mask, slf.mask) and np.array_equal(back.texels, slf.texels)
    assert np.all(back.radiance[~slf.mask] == 0)
    snr = metrics.snr_db(slf.radiance[slf.mask], back.radiance[slf.mask])
    assert snr > floor, snr
    assert codec.decode(data).radiance.tobytes() == back.radiance.tobytes()
    header, sec = container.unpack(data)
    assert header["codec"] == codec.get_config()
    from slfcl import cache
    cache.clear()
    assert data == make().encode(slf)                    # deterministic bytes, learnt afresh
    with pytest.raises(slfcl.FormatError, match="not"):
        (SHCodec() if codec.codec_id != "sh" else CPCACodec()).decode(data)


def test_quality_follows_the_rate_knob(runtime, slf):
    ref = slf.radiance[slf.mask]

    def snr_size(codec):
        d = codec.encode(slf)
        return metrics.snr_db(ref, slfcl.decode(d).radiance[slf.mask]), len(d)

    for series in ([SHCodec(order=o) for o in (0, 1, 1.5, 3)],
                   [CPCACodec(n_clusters=4, n_components=q, allocation="greedy") for q in (0, 1, 2.5, 6)],
                   [KSVDCodec(n_atoms=32, sparsity=4, tolerance=t, threshold="relative", ksvd_iter=1) for t in (0.3, 0.15, 0.05)]):
        snr, size = zip(*[snr_size(c) for c in series])
        assert all(b > a for a, b in zip(snr, snr[1:])), (series[0].codec_id, snr)
        assert all(b > a for a, b in zip(size, size[1:])), (series[0].codec_id, size)


def test_near_lossless_limits(runtime, slf):
    """Every component kept / a tight tolerance: only the float16 storage is left."""
    ref = slf.radiance[slf.mask]
    D = int(np.prod(slf.radiance.shape[1:]))
    full = slfcl.decode(CPCACodec(n_clusters=2, n_components=D, allocation="uniform", iterations=0).encode(slf))
    assert metrics.snr_db(ref, full.radiance[slf.mask]) > 55
    tight = slfcl.decode(KSVDCodec(n_atoms=D, sparsity=4, tolerance=1e-3, threshold="relative", ksvd_iter=0).encode(slf))
    assert metrics.snr_db(ref, tight.radiance[slf.mask]) > 55


def test_what_the_files_hold(runtime, slf):
    nv = slf.n_valid
    black = ~slf.radiance[slf.mask].reshape(nv, -1).any(axis=1)
    assert black.any()
    codec = KSVDCodec(n_atoms=24, sparsity=4, tolerance=0.1, ksvd_iter=1)
    _, sec = container.unpack(codec.encode(slf))
    assert sec["count"].shape == (nv,) and np.all(sec["count"][black] == 0)   # black costs no pairs
    assert sec["atom"].size == sec["count"].sum()
    _, sec = container.unpack(SHCodec(order=2.5).encode(slf))
    assert sec["order"].shape == (nv,) and set(np.unique(sec["order"])) == {2, 3}
    assert np.count_nonzero(sec["order"] == 3) == round(0.5 * nv)
    codec = CPCACodec(n_clusters=4, n_components=2.5, allocation="greedy")
    _, sec = container.unpack(codec.encode(slf))
    assert sec["cluster"].shape == (nv,) and sec["n_components"].sum() == round(2.5 * len(sec["n_components"]))
    assert sec["weight"].size == sec["n_components"][sec["cluster"]].astype(int).sum()


# Damage -------------------------------------------------------------------------------------

def _repack(data, **changes):
    header, sec = container.unpack(data)
    for k, v in changes.items():
        if v is None:
            del sec[k]
        else:
            sec[k] = v(sec[k]) if callable(v) else v
    return container.pack(header, sec)


@pytest.mark.parametrize("make,changes,match", [
    (CODECS[0], {"cluster": lambda a: a + 100}, "cluster"),
    (CODECS[0], {"weight": lambda a: a[:-1]}, "weight"),
    (CODECS[0], {"components": lambda a: a.astype(np.float32)}, "components"),
    (CODECS[1], {"mean": lambda a: np.full_like(a, np.inf)}, "non-finite"),
    (CODECS[0], {"n_components": None}, "n_components"),
    (CODECS[2], {"order": lambda a: a + 5}, "order"),
    (CODECS[2], {"coef": lambda a: a[:, :1]}, "coef"),
    (CODECS[2], {"exponent": lambda a: a[1:]}, "exponent"),
    (CODECS[4], {"atom": lambda a: a + 1000}, "atom"),
    (CODECS[4], {"count": lambda a: a + 1}, "atom"),
    (CODECS[5], {"value": lambda a: np.full_like(a, np.nan)}, "non-finite"),
])
def test_inconsistent_sections_raise_format_error(runtime, slf, make, changes, match):
    with pytest.raises(slfcl.FormatError, match=match):
        slfcl.decode(_repack(make().encode(slf), **changes))


def test_unknown_codec_in_header(runtime, slf):
    header, sec = container.unpack(SHCodec(order=1).encode(slf))
    header["codec"]["id"] = "sh9"
    with pytest.raises(slfcl.FormatError, match="sh9"):
        slfcl.decode(container.pack(header, sec))


# Configs and parameters ---------------------------------------------------------------------

@pytest.mark.parametrize("cls,kw,what", [
    (CPCACodec, {"n_clusters": 0}, "n_clusters"), (CPCACodec, {"n_components": -1}, "n_components"),
    (CPCACodec, {"n_components": 2.5, "allocation": "uniform"}, "n_components"),
    (CPCACodec, {"allocation": "best"}, "allocation"), (CPCACodec, {"iterations": -1}, "iterations"),
    (CPCACodec, {"random_state": -3}, "random_state"),
    (SHCodec, {"order": -1}, "order"), (SHCodec, {"order": float("nan")}, "order"),
    (SHCodec, {"regularization": -1e-3}, "regularization"),
    (KSVDCodec, {"n_atoms": 0}, "n_atoms"), (KSVDCodec, {"sparsity": 0}, "sparsity"),
    (KSVDCodec, {"tolerance": -0.1}, "tolerance"), (KSVDCodec, {"threshold": "rms"}, "threshold"),
    (KSVDCodec, {"max_coefs": 0}, "max_coefs"), (KSVDCodec, {"alpha": 0.0}, "alpha"),
    (KSVDCodec, {"ksvd_iter": 1.5}, "ksvd_iter"),
])
def test_bad_parameters(cls, kw, what):
    with pytest.raises(ValueError, match=what):
        cls(**kw)


def test_sh_order_beyond_the_hrdf(slf):
    with pytest.raises(ValueError, match=r"order = 6.5 needs 64 basis functions .* m1\*m2 = 42"):
        SHCodec(order=6.5).encode(slf)
