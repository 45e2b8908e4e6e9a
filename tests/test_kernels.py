"""project.cl and reconstruct.cl against their float64 twins (slfcl.reference), on fresh random
data of awkward sizes."""
import numpy as np
import pytest
from scipy.stats import ortho_group

from slfcl import cl as slcl
from slfcl import kernels, reference


def random_bases(rng, k, m):
    return np.stack([ortho_group.rvs(m, random_state=rng) if m > 1 else np.ones((1, 1)) for _ in range(k)])


def glossy_hrdfs(rng, n, m1, m2, c):
    """Positive HRDFs with a spread of lobes and a wide dynamic range."""
    h = rng.random((n, m1, m2, c)) ** 6 * np.exp(rng.normal(0, 2, (n, 1, 1, 1)))
    return h.astype(np.float32)


def rel(a, b):
    return np.linalg.norm(np.asarray(a, np.float64) - b) / max(np.linalg.norm(b), 1e-300)


CASES = [  # n, m1, m2, C, T; m1 * m2 = 91, 256, 10, 40 take the scalar, 16-, 2- and 8-wide selection passes
    (997, 7, 13, 1, 1),
    (997, 7, 13, 3, 5),
    (331, 7, 13, 3, 91),
    (257, 16, 16, 3, 16),
    (61, 1, 1, 1, 1),
    (113, 5, 2, 3, 3),
    (103, 8, 5, 3, 7),
    (89, 4, 12, 1, 48),
]


@pytest.mark.parametrize("n,m1,m2,c,T", CASES)
def test_project_fixed_T_matches_twin(runtime, rng, n, m1, m2, c, T):
    H = glossy_hrdfs(rng, n, m1, m2, c)
    K = 2
    U, V = random_bases(rng, K, m1), random_bases(rng, K, m2)
    ph = np.repeat(np.arange(n), K)
    pe = np.tile(np.arange(K), n)
    res, cnt, idx, val = kernels.project(H, U, V, ph, pe, kmax=T, coeffs=True, runtime=runtime)
    rres, rcnt, ridx, rval = reference.project(H, U, V, ph, pe, np.zeros(n), T)
    energy = np.sum(H.astype(np.float64) ** 2, axis=(1, 2, 3))[ph]
    assert np.array_equal(cnt, rcnt)
    # Residuals relative to each HRDF's energy (a residual of 0 has no relative error to speak of).
    assert np.max(np.abs(res - rres) / energy) <= 1e-5
    if T < m1 * m2:
        assert rel(res, rres) <= 1e-5
    # Top-T checked by kept energy, not indices (ties make indices ambiguous).
    kept = np.sum(val ** 2, axis=(1, 2))
    rkept = np.array([np.sum(v ** 2) for v in rval])
    assert np.max(np.abs(kept - rkept) / energy) <= 1e-5
    same = [p for p in range(ph.size) if np.array_equal(idx[p, :cnt[p]], ridx[p])]
    assert len(same) >= 0.99 * ph.size
    for p in same[:200]:
        assert rel(val[p, :cnt[p]], rval[p]) <= 1e-5


@pytest.mark.parametrize("n,m1,m2,c", [(997, 7, 13, 3), (409, 16, 16, 1), (89, 3, 11, 3)])
@pytest.mark.parametrize("tol", [0.3, 0.05, 0.001])
def test_project_threshold_matches_twin(runtime, rng, n, m1, m2, c, tol):
    H = glossy_hrdfs(rng, n, m1, m2, c)
    H[::17] = 0.0                                   # black texels cost nothing
    K = 3
    U, V = random_bases(rng, K, m1), random_bases(rng, K, m2)
    ph = np.repeat(np.arange(n), K)
    pe = np.tile(np.arange(K), n)
    energy = np.sum(H.astype(np.float64) ** 2, axis=(1, 2, 3))
    thr2 = (tol ** 2) * energy
    res, cnt = kernels.project(H, U, V, ph, pe, thr2, runtime=runtime)
    rres, rcnt, _, _ = reference.project(H, U, V, ph, pe, thr2, m1 * m2)
    assert np.all(cnt[np.repeat(energy == 0, K)] == 0)
    # Greedy counts agree except where float32 rounding straddles the threshold: then by one.
    differ = cnt != rcnt
    assert np.all(np.abs(cnt - rcnt) <= 1)
    assert differ.mean() <= 0.01
    ok = ~differ
    e = np.maximum(energy[ph], 1e-300)
    assert np.max(np.abs(res - rres)[ok] / e[ok]) <= 1e-5
    assert np.all(res <= thr2[ph] * (1 + 1e-4) + 1e-30)   # the promise the coder relies on


def test_project_threshold_caps_at_kmax(runtime, rng):
    H = glossy_hrdfs(rng, 53, 6, 9, 3)
    U, V = random_bases(rng, 1, 6), random_bases(rng, 1, 9)
    ph, pe = np.arange(53), np.zeros(53, int)
    thr2 = np.full(53, 1e-12) * np.sum(H.astype(np.float64) ** 2, axis=(1, 2, 3))
    res, cnt = kernels.project(H, U, V, ph, pe, thr2, kmax=4, runtime=runtime)
    rres, rcnt, _, _ = reference.project(H, U, V, ph, pe, thr2, 4)
    assert np.all(cnt == 4) and np.array_equal(cnt, rcnt)
    assert rel(res, rres) <= 1e-5


@pytest.mark.parametrize("scale", [1e7, 1e-6, 1e-38, 3e5])
def test_project_extreme_scales(runtime, rng, scale):
    m1, m2, c = 8, 8, 3
    H = glossy_hrdfs(rng, 31, m1, m2, c)
    H = (H / H.max() * scale).astype(np.float32)
    U, V = random_bases(rng, 1, m1), random_bases(rng, 1, m2)
    ph, pe = np.arange(31), np.zeros(31, int)
    for T in (1, 5):
        res, cnt = kernels.project(H, U, V, ph, pe, kmax=T, runtime=runtime)
        rres, _, _, _ = reference.project(H, U, V, ph, pe, np.zeros(31), T)
        assert np.all(np.isfinite(res)) and np.all(res > 0)
        assert np.max(np.abs(res - rres) / rres) <= 1e-5


def test_project_ties_and_zeros(runtime):
    """Identity bases make S = H: ties and exact zeros exercise the selection's edge cases."""
    m1, m2 = 4, 5
    H = np.zeros((3, m1, m2, 1), np.float32)
    H[0, :2, :, 0] = 1.0                            # ten equal coefficients
    H[1, 0, 0, 0] = 2.0                             # one
    U, V = np.eye(m1)[None], np.eye(m2)[None]
    ph, pe = np.arange(3), np.zeros(3, int)
    res, cnt, idx, val = kernels.project(H, U, V, ph, pe, np.array([3.5, 0.0, 0.0]), coeffs=True)
    # HRDF 0: total 10, budget 3.5 -> drop three of the ten ties, keep the first seven by index.
    assert cnt[0] == 7 and res[0] == pytest.approx(3.0)
    assert list(idx[0, :7]) == list(range(7))
    assert cnt[1] == 1 and res[1] == 0.0 and idx[1, 0] == 0 and val[1, 0, 0] == pytest.approx(2.0)
    assert cnt[2] == 0 and res[2] == 0.0


@pytest.mark.parametrize("m1,m2,c", [(5, 7, 1), (4, 4, 3), (2, 8, 3), (3, 11, 3)])
def test_project_ties_at_the_cut_match_twin(runtime, rng, m1, m2, c):
    """Identity bases (S = H exactly) and a few energy levels: many ties at every cut, kept or
    dropped in part, under a cap, a threshold or both; tiny levels leave residuals only the
    compensated sum resolves. Indices are compared exactly (ties go to the lowest index)."""
    n, mm = 211, m1 * m2
    levels = np.array([2.0, 1.0, 0.5, 1e-4, 0.0], np.float32)
    mag = levels[rng.integers(0, levels.size, (n, m1, m2))]
    H = (mag[..., None] * rng.choice([-1.0, 1.0], (n, m1, m2, c))).astype(np.float32)
    H[::13] = 0.0
    e = (H.astype(np.float64) ** 2).sum(axis=3).reshape(n, mm)
    # Budgets half-way between two consecutive tails of the sorted energies, so that no float32
    # rounding can move a cut; zero budgets too (keep every non-zero coefficient).
    srt = -np.sort(-e, axis=1)
    tail = np.concatenate([np.cumsum(srt[:, ::-1], axis=1)[:, ::-1], np.zeros((n, 1))], axis=1)
    k = rng.integers(1, mm + 1, n)
    thr2 = 0.5 * (tail[np.arange(n), k] + tail[np.arange(n), k - 1])
    thr2[::5] = 0.0
    U, V = np.eye(m1)[None], np.eye(m2)[None]
    ph, pe = np.arange(n), np.zeros(n, int)
    for kmax in sorted({1, mm // 3, mm}):
        for budget in (None, thr2):
            res, cnt, idx, val = kernels.project(H, U, V, ph, pe, budget, kmax=kmax, coeffs=True, runtime=runtime)
            rres, rcnt, ridx, rval = reference.project(H, U, V, ph, pe, np.zeros(n) if budget is None else budget, kmax)
            assert np.array_equal(cnt, rcnt)
            for p in range(n):
                assert np.array_equal(idx[p, :cnt[p]], ridx[p]), (kmax, p)
                assert np.array_equal(val[p, :cnt[p]], rval[p])
            assert np.all(np.abs(res - rres) <= 1e-6 * rres), kmax   # exact zeros stay exact


def random_codes(rng, n, m1, m2, c, K, kmax):
    counts = rng.integers(0, kmax + 1, n)
    counts[::7] = 0
    offset = np.concatenate([[0], np.cumsum(counts)])
    idx = np.concatenate([np.sort(rng.choice(m1 * m2, k, replace=False)) for k in counts]).astype(np.uint16)
    val = (rng.normal(size=(offset[-1], c)) * np.exp(rng.normal(0, 3, (offset[-1], 1)))).astype(np.float32)
    return rng.integers(0, K, n), offset, idx, val


# m2 = 16, 12, 8, 6 take the float16/4/8/2 vector paths of reconstruct.cl, 13, 1 and 9 the scalar one.
@pytest.mark.parametrize("n,m1,m2,c,kmax", [(997, 7, 13, 3, 20), (211, 16, 16, 1, 64), (37, 1, 1, 3, 1), (101, 2, 9, 3, 18),
                                            (223, 5, 12, 3, 31), (127, 3, 8, 1, 24), (59, 11, 6, 3, 29), (47, 13, 16, 3, 17)])
def test_reconstruct_matches_twin(runtime, rng, n, m1, m2, c, kmax):
    K = 3
    U, V = random_bases(rng, K, m1), random_bases(rng, K, m2)
    ex, offset, idx, val = random_codes(rng, n, m1, m2, c, K, kmax)
    out = kernels.reconstruct(U, V, ex, offset, idx, val, m1, m2, runtime=runtime)
    ref = reference.reconstruct(U, V, ex, offset, idx, val, m1, m2)
    assert out.shape == (n, m1, m2, c) and out.dtype == np.float32
    assert rel(out, ref) <= 1e-5
    assert np.all(out[np.diff(offset) == 0] == 0)


def test_reconstruct_reuses_its_output_buffer(runtime, rng):
    """Decodes of different sizes share one device buffer (no page faults per call); a smaller
    decode after a larger one, and a larger one after it, are each still exact."""
    from slfcl.cl import Runtime
    rt = Runtime(runtime.device)
    shapes = [(307, 7, 16, 3), (17, 3, 5, 1), (401, 7, 16, 3)]
    bufs = []
    for n, m1, m2, c in shapes:
        U, V = random_bases(rng, 2, m1), random_bases(rng, 2, m2)
        ex, offset, idx, val = random_codes(rng, n, m1, m2, c, 2, 9)
        out = kernels.reconstruct(U, V, ex, offset, idx, val, m1, m2, runtime=rt)
        assert rel(out, reference.reconstruct(U, V, ex, offset, idx, val, m1, m2)) <= 1e-5
        bufs.append(rt.scratch(1))
    assert bufs[0] is bufs[1]                      # the small decode reused the first buffer
    assert bufs[2].size >= 401 * 7 * 16 * 3 * 4    # grown for the larger one


def test_project_then_reconstruct_is_lossless(runtime, rng):
    """Keeping every coefficient and decoding gives back H (orthonormal bases)."""
    m1, m2, c, n = 9, 6, 3, 41
    H = glossy_hrdfs(rng, n, m1, m2, c)
    U, V = random_bases(rng, 2, m1), random_bases(rng, 2, m2)
    ex = rng.integers(0, 2, n)
    _, cnt, idx, val = kernels.project(H, U, V, np.arange(n), ex, coeffs=True, runtime=runtime)
    offset = np.concatenate([[0], np.cumsum(cnt)])
    flat_idx = np.concatenate([idx[i, :cnt[i]] for i in range(n)])
    flat_val = np.concatenate([val[i, :cnt[i]] for i in range(n)])
    out = kernels.reconstruct(U, V, ex, offset, flat_idx, flat_val, m1, m2, runtime=runtime)
    assert rel(out, H.astype(np.float64)) <= 1e-5


def test_specialisations_are_distinct_programs_and_lazy(runtime, rng):
    """Each (m1, m2, C) gets its own program, built on first use only, then cached."""
    U3, V5 = random_bases(rng, 1, 3), random_bases(rng, 1, 5)
    U5, V3 = random_bases(rng, 1, 5), random_bases(rng, 1, 3)
    a = glossy_hrdfs(rng, 4, 3, 5, 1)
    b = glossy_hrdfs(rng, 4, 5, 3, 1)
    key_a = (("project.cl",), (("KW", 1), ("M1", 3), ("M2", 5), ("NC", 1)))
    key_b = (("project.cl",), (("KW", 1), ("M1", 5), ("M2", 3), ("NC", 1)))
    from slfcl.cl import Runtime
    runtime = Runtime(runtime.device)       # a fresh one: what earlier tests (or seeds) built does not count
    assert key_a not in runtime._programs and key_b not in runtime._programs  # nothing built ahead
    before = runtime.builds
    ra, _ = kernels.project(a, U3, V5, np.arange(4), np.zeros(4, int), kmax=2, runtime=runtime)
    assert runtime.builds == before + 1 and key_a in runtime._programs and key_b not in runtime._programs
    kernels.project(a, U3, V5, np.arange(4), np.zeros(4, int), kmax=2, runtime=runtime)
    assert runtime.builds == before + 1             # cached
    rb, _ = kernels.project(b, U5, V3, np.arange(4), np.zeros(4, int), kmax=2, runtime=runtime)
    assert runtime.builds == before + 2
    for h, u, v, r in ((a, U3, V5, ra), (b, U5, V3, rb)):
        rr, _, _, _ = reference.project(h, u, v, np.arange(4), np.zeros(4, int), np.zeros(4), 2)
        assert rel(r, rr) <= 1e-5
    src = {k: runtime._programs[k].get_info(runtime.cl.program_info.SOURCE) for k in (key_a, key_b)}
    assert "#define M1 3\n" in src[key_a] and "#define M1 5\n" in src[key_b]


def test_batched_launches_give_the_same_result(runtime, rng, monkeypatch):
    """Inputs larger than one launch are streamed in batches; the result does not change."""
    n, m1, m2, c = 211, 5, 7, 3
    U, V = random_bases(rng, 2, m1), random_bases(rng, 2, m2)
    ex, offset, idx, val = random_codes(rng, n, m1, m2, c, 2, 9)
    H = glossy_hrdfs(rng, n, m1, m2, c)
    whole = kernels.reconstruct(U, V, ex, offset, idx, val, m1, m2, runtime=runtime)
    # Pairs in shuffled order (batches take them sorted by HRDF, and write back where they came
    # from), a threshold, and the coefficients themselves: indices and values per pair.
    ph, pe = rng.permutation(np.repeat(np.arange(n), 2)), rng.integers(0, 2, 2 * n)
    thr2 = 0.05 ** 2 * np.sum(H.astype(np.float64) ** 2, axis=(1, 2, 3))
    calls = [lambda: kernels.project(H, U, V, ph, pe, thr2, kmax=4, coeffs=True, runtime=runtime),
             lambda: kernels.project(H, U, V, ph, pe, kmax=4, runtime=runtime)]
    one = [c() for c in calls]
    monkeypatch.setattr(slcl, "MAX_BATCH_BYTES", 3000)         # a few HRDFs per launch
    assert list(slcl.batches(10, 1000, 1)) == [(0, 3), (3, 6), (6, 9), (9, 10)]
    assert np.array_equal(kernels.reconstruct(U, V, ex, offset, idx, val, m1, m2, runtime=runtime), whole)
    for a, b in zip(one, [c() for c in calls]):
        assert len(a) == len(b) and all(np.array_equal(x, y) for x, y in zip(a, b))
    # And what the launches agree on is right: the float64 twin's kept energy, pair by pair.
    res, cnt, _, cval = one[0]
    rres, rcnt, _, rval = reference.project(H, U, V, ph, pe, thr2, 4)
    e = np.sum(H.astype(np.float64) ** 2, axis=(1, 2, 3))[ph]
    same = cnt == rcnt
    assert same.mean() > 0.9
    kept = np.sum(cval ** 2, axis=(1, 2))
    assert np.max(np.abs(kept - np.array([np.sum(v ** 2) for v in rval]))[same] / e[same]) <= 1e-5
