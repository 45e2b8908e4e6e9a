"""Rate–distortion allocation, exemplar pruning and quantised bases (slfcl.eob.rd, slfcl.eob.quant)."""
import numpy as np
import pytest
from scipy.stats import ortho_group

from slfcl import reference
from slfcl.eob import format as fmt
from slfcl.eob import coder, neighbours, quant, rd
from slfcl.eob.train import dct_basis
from slfcl.synthetic import glossy_slf


def _bases(rng, m1, m2, k):
    U = np.stack([ortho_group.rvs(m1, random_state=rng) for _ in range(k)] + [dct_basis(m1)])
    V = np.stack([ortho_group.rvs(m2, random_state=rng) for _ in range(k)] + [dct_basis(m2)])
    return U, V


@pytest.fixture(scope="module")
def case():
    rng = np.random.default_rng(11)
    H = glossy_slf(rows=7, cols=11, m1=5, m2=7, seed=4, supersample=1, black_fraction=0.1).radiance
    U, V = _bases(rng, 5, 7, 4)
    labels = np.arange(len(H)) % 2
    ce = [[0, 1, 4], [2, 3, 4]]
    return H, labels, U, V, ce, rd.candidates(H, labels, U, V, ce)


def test_candidates_match_the_projection_twin(case):
    H, labels, U, V, ce, cand = case
    e = np.sum(H.astype(np.float64) ** 2, axis=(1, 2, 3))
    assert np.all(e[cand.pair_hrdf] > 0) and np.all(np.diff(cand.pair_hrdf) >= 0)
    for p in range(0, cand.pair_hrdf.size, 7):
        h, a = cand.pair_hrdf[p], cand.pair_ex[p]
        # The projection twin's residual at each count is the tail of the sorted energies.
        for k in (0, 3, 11):
            res, cnt, _, _ = reference.project(H, U, V, [h], [a], np.zeros(len(H)), k)
            assert cnt[0] == k
            assert abs(res[0] - e[h] * cand.tail[p, k]) <= 1e-5 * e[h]
        assert np.all(np.diff(cand.rel[p]) <= 0)


def test_per_hrdf_meets_every_budget_with_the_fewest(case):
    H, labels, U, V, ce, cand = case
    thr2 = quant.thresholds2(H, 0.1)
    a = rd.per_hrdf(cand, thr2)
    c = rd.codes(H, U, V, cand, a)
    lit = cand.energy > 0
    assert np.all(c.residual[lit] <= thr2[lit] * (1 + 1e-5))
    for i in np.flatnonzero(lit)[::5]:
        cands = ce[labels[i]]
        _, cnt, _, _ = reference.project(H, U, V, [i] * 3, cands, thr2, 35)
        assert c.count[i] <= cnt.min() + 1        # float32 energies may straddle by one
    # The reconstruction from the kept coefficients has exactly the dropped energy as error.
    for i in np.flatnonzero(lit)[:6]:
        S = np.zeros((35, H.shape[3]))
        S[c.idx[c.offset[i]:c.offset[i + 1]]] = c.val[c.offset[i]:c.offset[i + 1]]
        a_ = c.exemplar[i]
        Hh = np.einsum("ip,pqc,jq->ijc", U[a_], S.reshape(5, 7, -1), V[a_])
        assert abs(np.sum((Hh - H[i]) ** 2) - c.residual[i]) <= 1e-6 * cand.energy[i]


def test_rd_meets_the_target_with_no_more_coefficients_than_per_hrdf(case):
    H, labels, U, V, ce, cand = case
    for tol in (0.3, 0.1, 0.03):
        per = rd.per_hrdf(cand, quant.thresholds2(H, tol))
        target = float(per.dropped.sum())
        glob = rd.rate_distortion(cand, target)
        assert glob.dropped.sum() <= target * (1 + 1e-6)
        # One criterion for all HRDFs: the same total error with fewer (or as many) coefficients.
        assert glob.count.sum() <= per.count.sum()
    # Monotone: a larger target never keeps more.
    counts = [rd.rate_distortion(cand, f * float(np.sum(cand.energy))).count.sum() for f in (1e-4, 1e-3, 1e-2, 0.1)]
    assert all(b <= a for a, b in zip(counts, counts[1:])) and counts[0] > counts[-1]


def test_noise_floor_caps_the_count(case):
    H, labels, U, V, ce, cand = case
    floor2 = 0.02 * cand.energy
    a = rd.rate_distortion(cand, 1e-9 * float(cand.energy.sum()), floor2=floor2)
    c = rd.codes(H, U, V, cand, a)
    lit = cand.energy > 0
    # Coded down to the floor, not below: the residual is within one coefficient of it.
    assert np.all(c.residual[lit] <= floor2[lit] * (1 + 1e-5))
    first = a.pair[lit]
    last_kept = cand.rel[first, np.maximum(a.count[lit] - 1, 0)] * cand.energy[lit]
    assert np.all(c.residual[lit] + last_kept > floor2[lit] * (1 - 1e-5))
    assert np.all(a.noise_limited[lit])


def test_prune_removes_exemplars_that_do_not_pay(case):
    H, labels, U, V, ce, cand = case
    per = rd.per_hrdf(cand, quant.thresholds2(H, 0.1))
    cost = rd.pair_costs(cand, "per-hrdf", thr2=quant.thresholds2(H, 0.1))
    free = rd.prune(cand, cost, np.zeros(len(U)), len(U), keep=(4,))
    used = np.unique(cand.pair_ex[per.pair[per.pair >= 0]])
    assert set(np.flatnonzero(free)) == set(used) | {4}        # free: exactly the used ones stay
    dear = rd.prune(cand, cost, np.full(len(U), 1e9), len(U), keep=(4,))
    assert np.array_equal(np.flatnonzero(dear), [4])          # only what is never removed
    # At a moderate price, what stays saves more than it costs.
    price = np.full(len(U), 3.0)
    live = rd.prune(cand, cost, price, len(U), keep=(4,))
    total = lambda lv: rd.per_hrdf(cand, quant.thresholds2(H, 0.1), live=lv).count.sum() + price[lv].sum() - price[4]
    assert total(live) <= total(np.ones(len(U), bool))
    # And no exemplar that stays could go with a gain: each saves at least its price.
    bites = 0
    for p in (1.0, 2.0, 3.0, 5.0, 8.0):
        price = np.full(len(U), p)
        live = rd.prune(cand, cost, price, len(U), keep=(4,))
        for a in np.flatnonzero(live):
            if a != 4:
                without = live.copy()
                without[a] = False
                assert total(without) >= total(live), (p, a)
        bites += 0 < live.sum() - 1 < len(U) - 1       # some but not all trained exemplars pruned
    assert bites >= 2, bites


@pytest.mark.parametrize("m1,m2", [(5, 7), (13, 3)])
def test_quantised_bases_round_trip_within_the_step(rng, m1, m2):
    B = np.stack([ortho_group.rvs(m1, random_state=rng) for _ in range(3)])
    for rel2 in (0.0, 1e-6, 1e-3):
        e = np.full(3, quant.basis_exponent(rel2, m1, m2), np.int16)
        q = quant.quantise_bases(B, e)
        assert q.dtype == np.int16
        back = quant.dequantise_bases(q, e).astype(np.float64)
        step = 2.0 ** (e[0] / quant.STEP_DENOM)
        assert np.max(np.abs(back - B)) <= 0.5 * step * (1 + 1e-6) + 1e-7
        if rel2 > 0:
            assert (m1 + m2) * step ** 2 / 12 <= rel2
            # ... and the coarsest step that does (a finer one buys precision nobody asked for)
            coarser = 2.0 ** ((e[0] + 1) / quant.STEP_DENOM)
            assert e[0] == 0 or (m1 + m2) * coarser ** 2 / 12 > rel2, (rel2, e[0])


# ------------------------------------------------------------------------------ the codec

import slfcl                                  # noqa: E402
from slfcl import container, metrics, rate    # noqa: E402


@pytest.fixture(scope="module")
def small():
    return glossy_slf(rows=17, cols=19, m1=8, m2=8, seed=5, invalid_fraction=0.05)


def test_pruning_never_makes_a_larger_file_and_drops_what_does_not_pay(runtime, small):
    for kw in ({"tolerance": 0.05}, {"tolerance": 0.02, "threshold": "relative"}, {"tolerance": 0.01, "basis_dtype": "float16"}):
        args = dict(n_clusters=4, n_exemplars=6, train_sparsity=6, max_iter=4, **kw)
        on = slfcl.EOBCodec(prune=True, **args)
        off = slfcl.EOBCodec(prune=False, **args)
        a, b = on.encode(small, device=runtime, progress=False), off.encode(small, device=runtime, progress=False)
        assert len(a) <= len(b), kw
        assert on.stats_["exemplars_stored"] <= off.stats_["exemplars_stored"]
    # 24 exemplars of 8x8 for 300 texels: most cannot pay for themselves.
    assert on.stats_["pruned"] and on.stats_["exemplars_stored"] < off.stats_["exemplars_stored"]


def test_size_falls_monotonically_with_the_rate_knob(runtime, small):
    name, lo, hi, scale, decreasing = rate.rate_knob(slfcl.EOBCodec(), small)
    assert (name, decreasing) == ("tolerance", True) and slfcl.EOBCodec.rate_knob[0] == "tolerance"
    sizes, snrs = [], []
    for tol in np.geomspace(0.003, 0.5, 9):
        # Linear (gamma = 1): the tolerance is the relative error of what is coded.
        c = slfcl.EOBCodec(n_clusters=4, n_exemplars=4, train_sparsity=6, max_iter=4, tolerance=float(tol), gamma=1.0)
        data = c.encode(small, device=runtime, progress=False)
        sizes.append(len(data))
        snrs.append(metrics.snr_db(small.radiance[small.mask], slfcl.decode(data).radiance[small.mask]))
    assert all(b <= a for a, b in zip(sizes, sizes[1:])), sizes
    assert all(b <= a + 0.05 for a, b in zip(snrs, snrs[1:])), snrs
    # "rd": tolerance is the object's relative error; the SNR is -20 log10(tolerance) and not
    # much more (what the values' rounding leaves unspent); the quantised bases' share of the
    # budget holds on average only (up to 3 % more error, 0.13 dB; 0.152 dB at 0.003 with another
    # CPU's BLAS kernels, whose training rounds differently); a coder that overspends (half the
    # error budget: -3 dB) fails here.
    for tol, snr in zip(np.geomspace(0.003, 0.5, 9)[:6], snrs[:6]):
        assert -20 * np.log10(tol) - 0.2 <= snr <= -20 * np.log10(tol) + 0.6, (tol, snr)


def test_rd_beats_per_hrdf_thresholds_at_equal_bytes(runtime, small):
    """The global criterion's whole point: more SNR for the same file size."""

    common = dict(n_clusters=4, n_exemplars=4, train_sparsity=6, max_iter=4)
    target = small.nbytes // 30
    out = {}
    for thr in ("rd", "relative", "absolute"):
        data, _, _ = rate.encode_to_size(slfcl.EOBCodec(threshold=thr, **common), small, target, device=runtime)
        out[thr] = metrics.snr_db(small.radiance[small.mask], slfcl.decode(data).radiance[small.mask]) - \
            10 * np.log10(len(data) / target)          # a 1 % size miss is worth ~0.05 dB
    assert out["rd"] >= max(out["relative"], out["absolute"]) - 0.1, out


def test_new_format_sections_and_damage(runtime, small):
    # Linear (gamma = 1): the SNR below is then the tolerance's promise in radiance.
    c = slfcl.EOBCodec(n_clusters=3, n_exemplars=3, train_sparsity=6, max_iter=3, tolerance=0.02, gamma=1.0)
    data = c.encode(small, device=runtime, progress=False)
    header, sec = container.unpack(data)
    assert sec["U"].dtype == np.uint16 and sec["basis_step"].shape == (sec["U"].shape[0],)
    assert "coef_val" not in sec and sec["coef_dz"].shape == (3, sec["count"].sum())
    back = slfcl.decode(data)
    # Old readers' layout, float16 bases, decodes through the same reader.
    c16 = slfcl.EOBCodec(n_clusters=3, n_exemplars=3, train_sparsity=6, max_iter=3, tolerance=0.02, basis_dtype="float16")
    _, sec16 = container.unpack(c16.encode(small, device=runtime, progress=False))
    assert sec16["U"].dtype == np.float16 and "basis_step" not in sec16
    # Bad basis steps and flags are format errors naming the section.
    for name, bad in (("basis_step", lambda a: a + 200), ("shared_dct", lambda a: a + 1), ("basis_step", lambda a: a[:-1]),
                      ("coef_dz", lambda a: a[:, :-1]), ("coef_map", lambda a: a[:-1])):
        if name not in sec:
            continue
        s2 = dict(sec)
        s2[name] = bad(sec[name]).astype(sec[name].dtype)
        with pytest.raises(slfcl.FormatError, match=name):
            slfcl.decode(container.pack(header, s2))
    assert metrics.snr_db(small.radiance[small.mask], back.radiance[small.mask]) > 30


def test_zigzag_round_trips_every_int16(rng):
    q = np.concatenate([np.arange(-32768, 32768), rng.integers(-40, 40, 1001)]).astype(np.int16)
    z = fmt.zigzag(q)
    assert z.dtype == np.uint16 and np.array_equal(fmt.unzigzag(z), q)
    assert np.array_equal(fmt.zigzag(np.array([0, -1, 1, -2, 2], np.int16)), [0, 1, 2, 3, 4])


def test_version1_files_read_to_the_same_tables_bit_for_bit():
    """The v1 fixtures' bases and values come out of the new reader exactly as v1 read them."""
    from pathlib import Path
    files = sorted((Path(__file__).parent / "fixtures").glob("v1_eob*.slfc"))
    assert files
    for f in files:
        header, sec = container.unpack(container.load(f))
        t = slfcl.EOBCodec.read_codes(header, sec)
        assert np.array_equal(t["U"], sec["U"].astype(np.float32)) and np.array_equal(t["V"], sec["V"].astype(np.float32))
        offset = np.concatenate([[0], np.cumsum(sec["count"], dtype=np.int64)])
        assert np.array_equal(t["val"], quant.dequantise(sec["coef_val"], sec["step"], offset))
        assert np.array_equal(t["idx"], sec["coef_idx"])


@pytest.mark.parametrize("kind", ["cells", "white"])
def test_noise_support_matches_its_definition(case, rng, kind):
    """Per (cluster, exemplar), a position stays where the members' energy exceeds kappa times
    their noise there (numpy float64 projections); outside it nothing is usable, and the worth
    of what stays is e - 2 N_i / mm against the truth."""
    H, labels, U, V, ce, _ = case
    n, m1, m2, C = H.shape
    mm = m1 * m2
    # Noise of about half the mean: the support then leaves out about a quarter of the positions
    # (at 0.05 x the mean it keeps them all and the checks below could not fail).
    var = (rng.uniform(0.2, 1.0, H.shape) * 0.5 * H.astype(np.float64).mean()) ** 2
    noise = ("cells", var) if kind == "cells" else ("white", var.sum(axis=(1, 2, 3)))
    kappa = 2.5
    cand = rd.candidates(H, labels, U, V, ce, noise, kappa)
    H64 = H.astype(np.float64)
    E = np.sum(H64 ** 2, axis=(1, 2, 3))
    Ntot = var.sum(axis=(1, 2, 3))
    for c, ex in enumerate(ce):
        members = np.flatnonzero((labels == c) & (E > 0))
        for j, a in enumerate(ex):
            S = np.einsum("xr,nxyc,ys->nrsc", U[a], H64[members], V[a])
            if kind == "cells":
                N = np.einsum("xr,nxyc,ys->nrsc", U[a] ** 2, var[members], V[a] ** 2).sum(-1)
            else:
                N = np.repeat((Ntot[members] / mm)[:, None, None], m1, 1).repeat(m2, 2)
            want = np.sum((S ** 2).sum(-1) - kappa * N, axis=0).ravel() > 0
            row = cand.support[c * max(map(len, ce)) + j]
            assert np.array_equal(row, want), (c, a)
            for i, h in enumerate(members[:5]):
                p = np.flatnonzero((cand.pair_hrdf == h) & (cand.pair_ex == a))[0]
                worth = ((S[i] ** 2).sum(-1).ravel() - 2 * Ntot[h] / mm) / E[h]
                worth = np.sort(np.where(want & (worth > 0), worth, 0))[::-1]
                assert np.allclose(cand.rel[p], worth, rtol=1e-5, atol=1e-7)
                assert cand.usable[p] == np.sum(worth > 0)
    assert 0.1 < 1 - cand.support.mean() < 0.6, cand.support.mean()     # the support leaves out a share
    # What an allocation keeps lies in the support of each HRDF's chosen pair, and is its largest
    # coefficients there (float64 projections); for many HRDFs their largest overall are not.
    alloc = rd.rate_distortion(cand, 1e-6 * float(np.sum(E)))
    codes = rd.codes(H, U, V, cand, alloc)
    assert codes.count.sum() > 0
    bites = 0
    for h in np.flatnonzero(codes.count > 0):
        p = alloc.pair[h]
        row = cand.support[cand.pair_slot[p]]
        kept = codes.idx[codes.offset[h]:codes.offset[h + 1]]
        assert np.all(row[kept])
        assert codes.count[h] <= cand.usable[p]
        a = cand.pair_ex[p]
        e = (np.einsum("xr,xyc,ys->rsc", U[a], H64[h], V[a]) ** 2).sum(-1).ravel()
        k = int(codes.count[h])
        assert np.array_equal(np.sort(kept), np.sort(np.argsort(-np.where(row, e, -1), kind="stable")[:k])), h
        bites += not np.all(row[np.argsort(-e, kind="stable")[:k]])
    assert bites >= 3, bites


def test_noise_aware_files_keep_only_supported_coefficients_and_shrink_with_the_knob(runtime):
    """EOB with a noise support: sizes never grow as the tolerance grows (also below the
    reachable limit, where exemplars are priced at the least worth kept), and the decode is
    nearer the clean SLF than the noisy input is."""
    import slfcl
    from slfcl import container, metrics
    from test_noise_aware import noisy_slf
    clean, slf = noisy_slf(0.1, m=8)
    sizes = []
    for tol in (1e-4, 1e-3, 0.01, 0.03, 0.1, 0.3):
        c = slfcl.EOBCodec(n_clusters=2, n_exemplars=3, train_sparsity=6, max_iter=3, tolerance=tol, noise="variance")
        data = c.encode(slf, device=runtime, progress=False)
        sizes.append(len(data))
        assert c.stats_["noise"] == "variance" and 0 < c.stats_["noise_support"] < 1
    assert all(b <= a for a, b in zip(sizes, sizes[1:])), sizes
    assert sizes[0] < 3 * sizes[2], sizes              # no dictionary bought to keep noise
    back = slfcl.decode(data, device=runtime)
    header, sections = container.unpack(data)
    assert metrics.snr_db(clean.radiance, slfcl.decode(
        slfcl.EOBCodec(n_clusters=2, n_exemplars=3, train_sparsity=6, max_iter=3, tolerance=1e-3,
                       noise="variance").encode(slf, device=runtime, progress=False)).radiance) \
        > metrics.snr_db(clean.radiance, slf.radiance)
    assert back.radiance.shape == slf.radiance.shape and header["codec"]["noise"] == "variance"


def test_support_floor_is_what_no_allocation_keeps(case, rng):
    """The floor (slfcl.eob.rd.support_floor): per HRDF, over its live pairs, the least of what lies
    out of the noise support or has no positive worth, 1 - N_i/|H_i|^2 - sum of its worths (times
    |H_i|^2 and the weight); the rd allocation meets the tolerance on top of it, so every
    tolerance is reachable, and keeps the allocation's threshold positive."""
    H, labels, U, V, ce, _ = case
    var = (rng.uniform(0.2, 1.0, H.shape) * 0.08 * H.astype(np.float64).mean()) ** 2
    cand = rd.candidates(H, labels, U, V, ce, ("cells", var), 3.0)
    E = cand.energy
    share = var.sum(axis=(1, 2, 3)) / np.where(E > 0, E, 1)
    w = rng.uniform(0.5, 2.0, E.size)
    lives = []
    for a in range(U.shape[0]):                             # every exemplar pruned in turn (the DCT too)
        lives.append(np.ones(U.shape[0], bool))
        lives[-1][a] = False
    rises = 0
    for lv in [None] + lives:
        want = 0.0
        for i in np.flatnonzero(E > 0):
            ps = [p for p in np.flatnonzero(cand.pair_hrdf == i) if lv is None or lv[cand.pair_ex[p]]]
            if ps:
                want += w[i] * E[i] * min(max(1.0 - share[i] - float(np.sum(cand.rel[p].astype(np.float64))), 0.0)
                                          for p in ps)
        assert rd.support_floor(cand, w, lv) == pytest.approx(want, rel=1e-5)
        rises += lv is not None and rd.support_floor(cand, w, lv) > rd.support_floor(cand, w) * (1 + 1e-4)
    assert rises >= 2, rises                       # pruning someone's least-floor exemplar raises the floor
    floor = rd.support_floor(cand, w)
    assert floor > 0 and rd.support_floor(rd.candidates(H, labels, U, V, ce), w) == 0.0   # no support: none
    for extra in (1e-6, 1e-3, 1e-2):
        target = floor + extra * float(np.sum(w * E))
        a = rd.rate_distortion(cand, target, w)
        assert 0 < a.threshold < np.inf
        assert np.sum(w * a.dropped) <= target * (1 + 1e-6)


def test_auto_clusters_take_the_smallest_file(runtime, rng):
    """EOB's "auto" clusters: 1, 2, 4, 8 and 16 coded in turn to one target, the tolerance on top
    of the least of their noise floors, until two counts in a row make no smaller file than the
    best before them or miss the target one of them met; of those that meet it the smallest file
    is kept; the count of the least floor always
    meets it, and its file is then the one a fixed count makes, section for section; sizes never
    grow with the tolerance (what the rate search needs)."""
    import slfcl
    from slfcl import container
    from test_noise_aware import noisy_slf
    _, slf = noisy_slf(0.1, m=8)
    kw = dict(n_exemplars=3, train_sparsity=6, max_iter=3)
    auto = slfcl.EOBCodec(tolerance=0.01, **kw)
    data = auto.encode(slf, device=runtime, progress=False)
    st = auto.stats_
    tried, met, floors = st["clusters_tried"], st["clusters_met"], st["floors"]   # count -> bytes, floor
    ks = list(tried)
    assert ks == [1, 2, 4, 8, 16][:len(ks)] and len(ks) > 1
    # The walk ends at the second count in a row that makes no smaller file than the best before
    # it or does not meet the target one before it met, or after 16.
    best, misses = None, 0
    for i, q in enumerate(ks):
        if q not in met and best is None:
            continue
        if best is not None and (q not in met or tried[q] >= best):
            misses += 1
            assert misses < 2 or i == len(ks) - 1, (tried, met)
            continue
        best, misses = tried[q], 0
    assert len(ks) == 5 or misses == 2, (tried, met)
    least = min(floors, key=floors.get)
    assert least in met and len(data) == min(tried[k] for k in met)
    k = min(met, key=lambda k: (tried[k], -k))
    assert st["clusters"] <= k
    fixed = {q: slfcl.EOBCodec(n_clusters=q, tolerance=0.01, **kw).encode(slf, device=runtime, progress=False)
             for q in (least, k)}
    # The least floor's coder has the same target alone: the same sections.
    f = container.unpack(fixed[least])[1]
    if k == least:
        got = container.unpack(data)[1]
        assert set(got) == set(f) and all(np.array_equal(got[n], f[n]) for n in got)
    else:     # another count met the tighter shared target with fewer bytes than the least floor's
        assert tried[k] < tried[least] and floors[k] > floors[least]
    sizes = [len(slfcl.EOBCodec(tolerance=t, **kw).encode(slf, device=runtime, progress=False))
             for t in (0.003, 0.006, 0.01, 0.02, 0.04, 0.08)]
    assert all(b <= a for a, b in zip(sizes, sizes[1:])), sizes


def test_auto_clusters_at_a_tolerance_only_the_least_floor_meets(runtime):
    """Just above the least floor (a tolerance of 1e-4 on top of it), every other count's own
    floor lies above the shared target: only the least floor's count meets it, and its file is
    the one that count alone makes."""
    import slfcl
    from slfcl import container
    from test_noise_aware import noisy_slf
    _, slf = noisy_slf(0.1, m=8)
    kw = dict(n_exemplars=3, train_sparsity=6, max_iter=3, tolerance=1e-4)
    auto = slfcl.EOBCodec(**kw)
    data = auto.encode(slf, device=runtime, progress=False)
    floors = auto.stats_["floors"]
    least = min(floors, key=floors.get)
    # The premise: every other floor lies clearly above the least (more than the 1e-8 relative
    # error the tolerance adds on top of it).
    assert all(f > floors[least] * (1 + 1e-3) for k, f in floors.items() if k != least), floors
    assert auto.stats_["clusters_met"] == [least], (auto.stats_["clusters_met"], floors)
    fixed = slfcl.EOBCodec(n_clusters=least, **kw).encode(slf, device=runtime, progress=False)
    got, want = container.unpack(data)[1], container.unpack(fixed)[1]
    assert set(got) == set(want) and all(np.array_equal(got[n], want[n]) for n in got)


def test_support_kappa_is_the_documented_default_and_leaves_out_more_as_it_grows(case, rng):
    """SUPPORT_KAPPA (a measured default the README quotes) is what the codec and the candidates
    use unless told; the larger kappa, the fewer positions the support keeps and the larger the
    floor (kappa = 2 is the break-even of keeping a position, see slfcl.eob.rd)."""
    import re
    from pathlib import Path
    import slfcl
    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    quoted = re.search(r"`noise_kappa` = (\d+(?:\.\d+)?)", readme)
    assert quoted and rd.SUPPORT_KAPPA == float(quoted.group(1)) == 4.0
    assert slfcl.EOBCodec().noise_kappa == rd.SUPPORT_KAPPA
    H, labels, U, V, ce, _ = case
    var = (rng.uniform(0.2, 1.0, H.shape) * 0.5 * H.astype(np.float64).mean()) ** 2
    noise = ("cells", var)
    default = rd.candidates(H, labels, U, V, ce, noise)
    at = {k: rd.candidates(H, labels, U, V, ce, noise, k) for k in (1.0, 2.0, 4.0, 8.0)}
    assert np.array_equal(default.support, at[4.0].support) and np.array_equal(default.rel, at[4.0].rel)
    kept = [at[k].support.mean() for k in sorted(at)]
    floors = [rd.support_floor(at[k]) for k in sorted(at)]
    assert all(b < a for a, b in zip(kept, kept[1:])), kept
    assert all(b > a for a, b in zip(floors, floors[1:])), floors


def _shrink_case(case, rng, kind):
    """The case's HRDFs with a noise a fair share of them ("cells": per-cell variance, "white": its
    sum), coded at a small target -> (H, labels, U, V, ce, var, noise, candidates, allocation, codes)."""
    H, labels, U, V, ce, _ = case
    var = (rng.uniform(0.2, 1.0, H.shape) * 0.5 * H.astype(np.float64).mean()) ** 2
    noise = ("cells", var) if kind == "cells" else ("white", var.sum(axis=(1, 2, 3)))
    cand = rd.candidates(H, labels, U, V, ce, noise, 2.5)
    alloc = rd.rate_distortion(cand, 1e-6 * float(np.sum(H.astype(np.float64) ** 2)))
    return H, labels, U, V, ce, var, noise, cand, alloc, rd.codes(H, U, V, cand, alloc)


def _noise_twin(var, kind, Ua, Va, j):
    """(m1 * m2,) float64 noise energy of HRDF j's coefficients on the pair (Ua, Va), channels summed."""
    if kind == "cells":
        return np.einsum("xr,xyc,ys->rsc", Ua ** 2, var[j], Va ** 2).sum(-1).ravel()
    return np.full(Ua.shape[1] * Va.shape[1], var[j].sum() / (Ua.shape[1] * Va.shape[1]))


@pytest.mark.parametrize("kind", ["cells", "white"])
def test_wiener_shrinks_each_kept_value_by_its_gain(case, rng, kind):
    """coder.wiener: every kept value times max(0, 1 - N / e), N its channel-summed noise energy (the
    variance on the squared basis pair, or white), e its channel-summed energy; the residual grows
    by what the shrink takes (float64 einsums as the twin)."""
    H, labels, U, V, ce, var, noise, cand, alloc, c = _shrink_case(case, rng, kind)
    mm = H.shape[1] * H.shape[2]
    got = coder.wiener(c, U, V, noise, mm)
    shrunk = 0
    for h in np.flatnonzero(c.count > 0):
        a = c.exemplar[h]
        N = _noise_twin(var, kind, U[a], V[a], h)
        sl = slice(c.offset[h], c.offset[h + 1])
        e = np.sum(c.val[sl] ** 2, axis=1)
        g = np.clip(1 - N[c.idx[sl].astype(int)] / e, 0, 1)
        assert np.allclose(got.val[sl], c.val[sl] * g[:, None], rtol=1e-9, atol=0)
        assert got.residual[h] == pytest.approx(c.residual[h] + np.sum((1 - g) ** 2 * e), rel=1e-9)
        shrunk += int(np.sum(g < 1))
    assert shrunk > 10                                  # the noise is large enough to move values
    assert np.array_equal(got.idx, c.idx) and np.array_equal(got.offset, c.offset)


def _atlas(n, rng, rows=9):
    """(n, 2) distinct atlas slots of a rows x ceil(..) atlas with holes, in a random order."""
    cols = -(-2 * n // rows)
    slots = rng.permutation(rows * cols)[:n]
    return np.stack(np.divmod(slots, cols), axis=1)


@pytest.mark.parametrize("radius", [0, 1, 2])
def test_atlas_neighbours_are_the_same_clusters_texels_around(rng, radius):
    """neighbours.atlas_neighbours against a loop over every pair: per texel, the texel at each offset
    (row-major over the window, the texel itself at the centre) if it is there and in its cluster."""
    for n in (1, 2, 37, 61):
        tex = _atlas(n, rng)
        labels = rng.integers(0, 3, n)
        got = neighbours.atlas_neighbours(tex + np.array([5, 2]), labels, radius)
        w = 2 * radius + 1
        assert got.shape == (n, w * w)
        for i in range(n):
            for q, (dr, dc) in enumerate((dr, dc) for dr in range(-radius, radius + 1) for dc in range(-radius, radius + 1)):
                at = np.flatnonzero((tex[:, 0] == tex[i, 0] + dr) & (tex[:, 1] == tex[i, 1] + dc) & (labels == labels[i]))
                assert got[i, q] == (at[0] if at.size else -1)
        assert np.array_equal(got[:, w * w // 2], np.arange(n))


@pytest.mark.parametrize("kind", ["cells", "white"])
def test_the_wiener_gain_pools_the_atlas_neighbours(case, rng, kind):
    """coder.wiener with the candidates' pooled energies (rd.candidates with neighbours): a kept
    value's gain is max(0, 1 - N / e^), e^ = N + max(mean_j (e_j - N_j), 0) over its lit neighbours j
    (itself included), each projected on the texel's own exemplar (float64 einsums as the twin)."""
    H, labels, U, V, ce, var, noise, cand, alloc, c = _shrink_case(case, rng, kind)
    n, mm = len(H), H.shape[1] * H.shape[2]
    E = np.sum(H.astype(np.float64) ** 2, axis=(1, 2, 3))
    nb = neighbours.atlas_neighbours(_atlas(n, rng, rows=5), labels, 1)
    pooled = neighbours.pooled(rd.candidates(H, labels, U, V, ce, noise, 2.5, keep_signal=True), nb, U, V, ce)
    assert pooled.shape == cand.rel.shape
    got = coder.wiener(c, U, V, noise, mm, pooled[np.maximum(alloc.pair, 0)])
    Hd = H.astype(np.float64)

    def energies(j, a):
        S = np.einsum("xr,xyc,ys->rsc", U[a], Hd[j], V[a])
        return np.sum(S ** 2, -1).ravel(), _noise_twin(var, kind, U[a], V[a], j)

    pooled = 0
    for h in np.flatnonzero(c.count > 0):
        a = c.exemplar[h]
        _, N = energies(h, a)
        around = [energies(j, a) for j in nb[h] if j >= 0 and E[j] > 0]
        s2 = np.maximum(np.mean([e - Nj for e, Nj in around], axis=0), 0)
        sl = slice(c.offset[h], c.offset[h + 1])
        k = c.idx[sl].astype(int)
        g = np.clip(1 - N[k] / (N[k] + s2[k]), 0, 1)
        assert np.allclose(got.val[sl], c.val[sl] * g[:, None], rtol=1e-5, atol=1e-6 * np.abs(c.val[sl]).max())
        e = np.sum(c.val[sl] ** 2, axis=1)
        assert got.residual[h] == pytest.approx(c.residual[h] + np.sum((1 - g) ** 2 * e), rel=1e-5, abs=1e-9 * e.sum())
        pooled += len(around) > 1
    assert pooled > 10


@pytest.mark.parametrize("kind", ["cells", "white"])
def test_a_kept_value_shrinks_towards_its_neighbours_mean(case, rng, kind):
    """coder.local_wiener with neighbours.local_mean against a loop over every kept value (float64
    einsums as the twin): the texel's same-cluster atlas neighbours j (itself among them, black ones
    too) projected on its exemplar, weights w_j = 1 / max(N_j, their median N), the mean
    mu = sum w S / W, its noise n = sum w^2 N / W^2, mu shrunk by max(0, 1 - n / |mu|^2), the spread
    D = max(sum w |S|^2 / W - |mu|^2 - (sum w N / W - n), 0), the value mu' + D / (D + N) (y - mu');
    a texel with no neighbour: its own Wiener gain. The residual grows by |x - y|^2."""
    H, labels, U, V, ce, var, noise, cand, alloc, c = _shrink_case(case, rng, kind)
    n, mm = len(H), H.shape[1] * H.shape[2]
    nb = neighbours.atlas_neighbours(_atlas(n, rng, rows=5), labels, 1)
    assert neighbours.LOCAL_WEIGHT == "median"
    local = neighbours.local_mean(c, U, V, H, noise, nb, mm)
    got = coder.local_wiener(c, local)
    Hd = H.astype(np.float64)
    alone = together = moved = 0
    for h in np.flatnonzero(c.count > 0):
        a = c.exemplar[h]
        sl = slice(c.offset[h], c.offset[h + 1])
        k = c.idx[sl].astype(int)
        y = c.val[sl].astype(np.float64)
        N = _noise_twin(var, kind, U[a], V[a], h)[k]
        js = [j for j in nb[h] if j >= 0]
        if len(js) < 2:
            e = np.sum(y ** 2, axis=1)
            want = y * np.clip(1 - N / e, 0, 1)[:, None]
            alone += 1
        else:
            S = np.stack([np.einsum("xr,xyc,ys->rsc", U[a], Hd[j], V[a]).reshape(mm, -1)[k] for j in js])
            Nj = np.stack([_noise_twin(var, kind, U[a], V[a], j)[k] for j in js])
            w = 1.0 / np.maximum(Nj, np.median(Nj, axis=0))
            W = w.sum(axis=0)
            mu = np.einsum("jk,jkc->kc", w, S) / W[:, None]
            n_mu = np.sum(w * w * Nj, axis=0) / W ** 2
            D = np.maximum(np.sum(w * np.sum(S ** 2, axis=2), axis=0) / W - np.sum(mu ** 2, axis=1)
                           - (np.sum(w * Nj, axis=0) / W - n_mu), 0)
            mu = mu * np.clip(1 - n_mu / np.sum(mu ** 2, axis=1), 0, 1)[:, None]
            want = mu + (D / (D + N))[:, None] * (y - mu)
            together += 1
            moved += int(np.sum(np.abs(want - y) > 1e-3 * np.abs(y).max()))
        assert np.allclose(got.val[sl], want, rtol=1e-5, atol=1e-6 * np.abs(y).max()), h
        assert got.residual[h] == pytest.approx(c.residual[h] + np.sum((want - y) ** 2), rel=1e-5, abs=1e-9 * np.sum(y ** 2))
    assert together > 10 and moved > 10
    assert np.array_equal(got.idx, c.idx) and np.array_equal(got.offset, c.offset)


def _fireflies(rng, rows=23, cols=19, m=6, share=0.01):
    """A smooth clean SLF, and the same with Monte-Carlo-like noise: small Gaussian noise in every
    cell and, in ``share`` of the cells, a firefly (one sample of 40 times the mean radiance); each
    cell's variance as a sample variance would say (a firefly's own square counts in its cell's)."""
    from slfcl.synthetic import glossy_slf
    clean = glossy_slf(rows, cols, m, m, seed=int(rng.integers(1000)), black_fraction=0.0, roughness=(0.3, 0.5))
    C = clean.radiance.astype(np.float64)
    base = (0.05 * C + 0.01 * C.mean()) ** 2
    H = C + rng.normal(size=C.shape) * np.sqrt(base)
    fly = rng.random(C.shape[:3]) < share
    spike = 40.0 * C.mean()
    H[fly] += spike
    var = base.copy()
    var[fly] += spike ** 2 / 16
    slf = slfcl.SurfaceLightField(np.maximum(H, 0).astype(np.float32), atlas_shape=clean.atlas_shape,
                                  variance=var.astype(np.float32), name="fireflies")
    return clean, slf


def test_the_neighbours_mean_weighs_a_firefly_less(runtime, monkeypatch, rng):
    """On an object with fireflies (rare cells far brighter, their variance saying so), a kept value
    shrunk towards its neighbours' mean weighted by 1 / max(N_j, the median N) leaves a file nearer
    the clean SLF than the unweighted mean (which a neighbour's firefly moves) and than the shrink
    towards zero, in the domain coded."""
    from slfcl import metrics, transfer
    clean, slf = _fireflies(rng)
    m = clean.mask
    gamma = 1 / 3
    e = transfer.offset_for(clean.radiance[m])
    snr = {}
    for mode, weight in (("zero", "median"), ("none", "none"), ("median", "median")):
        monkeypatch.setattr(coder, "LOCAL_MEAN", mode != "zero")
        monkeypatch.setattr(neighbours, "LOCAL_WEIGHT", weight)
        c = slfcl.EOBCodec(n_clusters=1, n_exemplars=3, train_sparsity=6, max_iter=3, tolerance=1e-3, gamma=gamma)
        back = slfcl.decode(c.encode(slf, device=runtime, progress=False), device=runtime)
        snr[mode] = metrics.snr_db(transfer.forward(clean.radiance[m], gamma, e), transfer.forward(back.radiance[m], gamma, e))
    assert snr["median"] > max(snr["none"], snr["zero"]) + 0.1, snr


@pytest.mark.parametrize("gamma", [1 / 3, 1.0])
def test_pooling_the_neighbours_brings_a_noisy_object_nearer_the_truth(runtime, monkeypatch, gamma):
    """On a noisy object whose light changes smoothly over the atlas, the Wiener gain pooled over
    the 3 x 3 neighbours (the default) leaves a file nearer the clean SLF than each texel's own
    gain, in the domain coded."""
    import slfcl
    from slfcl import metrics, transfer
    from test_noise_aware import noisy_slf
    clean, slf = noisy_slf(0.2, rows=24, cols=24, m=8)
    m = clean.mask
    e = transfer.offset_for(clean.radiance[m])
    assert coder.WIENER_RADIUS == 1
    snr = {}
    for radius in (0, 1):
        monkeypatch.setattr(coder, "WIENER_RADIUS", radius)
        c = slfcl.EOBCodec(n_clusters=2, n_exemplars=3, train_sparsity=6, max_iter=3, tolerance=1e-3, gamma=gamma)
        back = slfcl.decode(c.encode(slf, device=runtime, progress=False), device=runtime)
        snr[radius] = metrics.snr_db(transfer.forward(clean.radiance[m], gamma, e), transfer.forward(back.radiance[m], gamma, e))
    assert snr[1] > snr[0] + 0.1, snr


def test_the_wiener_shrink_brings_a_noisy_object_nearer_the_truth(runtime, monkeypatch):
    """With a noise support, EOB's file with the shrink (the default) is nearer the clean SLF than
    the same allocation without it, in the domain it codes (the transfer's; linear at gamma 1)."""
    import slfcl
    from slfcl import metrics, transfer
    from test_noise_aware import noisy_slf
    clean, slf = noisy_slf(0.2, m=8)
    m = clean.mask
    e = transfer.offset_for(clean.radiance[m])
    for gamma in (1 / 3, 1.0):
        snr = {}
        for on in (False, True):
            monkeypatch.setattr(coder, "WIENER", on)
            c = slfcl.EOBCodec(n_clusters=2, n_exemplars=3, train_sparsity=6, max_iter=3, tolerance=1e-3, gamma=gamma)
            back = slfcl.decode(c.encode(slf, device=runtime, progress=False), device=runtime)
            snr[on] = metrics.snr_db(transfer.forward(clean.radiance[m], gamma, e), transfer.forward(back.radiance[m], gamma, e))
        assert snr[True] > snr[False] + 0.1, (gamma, snr)


@pytest.mark.parametrize("case", ["one met, then misses", "none met", "sizes rise twice"])
def test_the_cluster_walk_stops_where_more_clusters_cannot_pay(case):
    """encoder._counts, on a stand-in coder: after a count met the target, the walk stops at the
    second count in a row that makes no smaller file or cannot meet it (more clusters, fewer
    members per noise support: higher floors); while none met, it goes on looking for the least
    floor; the counts after the stop are neither trained nor coded."""
    from slfcl.eob import encoder
    # count -> (bytes, met): what the stand-in coder makes of each count
    made = {"one met, then misses": {1: (100, True), 2: (90, False), 4: (80, False), 8: (10, True), 16: (5, True)},
            "none met": {1: (100, False), 2: (90, False), 4: (80, False), 8: (70, False), 16: (60, False)},
            "sizes rise twice": {1: (100, True), 2: (90, True), 4: (95, True), 8: (91, True), 16: (10, True)}}[case]
    prepared = []

    class Coder:
        def floor(self, p):
            return 1.0 / p["k"]

        def encode_count(self, p, base):
            b, met = made[p["k"]]
            return b"x" * b, {"reached": met, "floor": 1.0 / p["k"]}

    def prepare(k):
        prepared.append(k)
        return {"k": k}
    out = encoder._counts(Coder(), (1, 2, 4, 8, 16), prepare)
    want = {"one met, then misses": [1, 2, 4], "none met": [1, 2, 4, 8, 16], "sizes rise twice": [1, 2, 4, 8]}[case]
    assert prepared == want and list(out) == want
    assert all(len(out[k][0]) == made[k][0] for k in want)


@pytest.mark.parametrize("kind", ["cells", "white"])
def test_near_leaves_out_the_neighbours_that_hold_other_light(rng, kind):
    """neighbours.near against a loop over every (texel, neighbour) of the window (float64): a
    neighbour stays where |H_i - H_j|^2 / (N_i + N_j) <= the limit (N: the HRDF's noise energy),
    else -1, but a texel far from every neighbour keeps them all; the texel itself (the centre)
    always stays; nothing else of the table changes."""
    for n, radius in ((83, 1), (61, 2)):
        H = rng.gamma(2.0, 1.0, (n, 5, 3, 2)).astype(np.float32)
        H[rng.random(n) < 0.3] *= 4.0                     # some texels hold other light
        var = rng.uniform(0.05, 0.5, H.shape)
        noise = ("cells", var) if kind == "cells" else ("white", var.sum(axis=(1, 2, 3)))
        Ntot = var.sum(axis=(1, 2, 3))
        table = neighbours.atlas_neighbours(_atlas(n, rng, rows=7), (rng.random(n) < 0.2).astype(int), radius)
        centre = table.shape[1] // 2
        d = {(i, q): np.sum((H[i].astype(np.float64) - H[j]) ** 2) / (Ntot[i] + Ntot[j])
             for i in range(n) for q, j in enumerate(table[i]) if q != centre and j >= 0}
        limit = float(np.quantile(list(d.values()), 0.7))   # about a third of the neighbours go
        got = neighbours.near(table, H, noise, limit)
        assert got.shape == table.shape
        alone = 0
        for i in range(n):
            mine = [d[i, q] for q in range(table.shape[1]) if (i, q) in d]
            keep_all = bool(mine) and min(mine) > limit
            alone += keep_all
            for q, j in enumerate(table[i]):
                want = j if (i, q) not in d or d[i, q] <= limit or keep_all else -1
                assert got[i, q] == want, (i, q, d.get((i, q)))
        assert np.sum(got < 0) > np.sum(table < 0) + 5 and np.sum((got >= 0) & (table >= 0)) > n + 5
        assert alone > 0


def test_a_mean_over_the_near_neighbours_keeps_other_light_out(runtime, monkeypatch, rng):
    """On a noisy object whose texels hold one of two HRDFs (a lobe and its turned copy), scattered over
    the atlas, in one cluster, the local mean over the neighbours near in units of their noise
    (neighbours.LOCAL_NEAR = 5) leaves a file nearer the clean SLF than the mean over the whole 3 x 3
    window (the default), which averages the other light in; a limit past every distance gives the
    window's bytes."""
    from slfcl import metrics, transfer
    from slfcl.synthetic import glossy_slf
    src = glossy_slf(20, 23, 8, 8, seed=int(rng.integers(1000)), black_fraction=0.0, roughness=(0.05, 0.1))
    # Two HRDFs of the same energy, one the other turned by 180 degrees: the texel whose lobe moves most.
    R = src.radiance.astype(np.float64)
    i = int(np.argmax(np.sum((R - R[:, ::-1, ::-1]) ** 2, axis=(1, 2, 3)) / np.sum(R ** 2, axis=(1, 2, 3))))
    pick = rng.random(src.n_texels) < 0.5
    C = np.where(pick[:, None, None, None], R[i, ::-1, ::-1], R[i])
    var = (0.2 * C) ** 2 + (0.01 * C.mean()) ** 2
    H = np.maximum(C + rng.normal(size=C.shape) * np.sqrt(var), 0)
    slf = slfcl.SurfaceLightField(H.astype(np.float32), atlas_shape=src.atlas_shape, variance=var.astype(np.float32),
                                  name="mixed")
    gamma, m = 1 / 3, src.mask
    e = transfer.offset_for(C[m])
    assert neighbours.LOCAL_NEAR == 0.0           # off by default (docs/eob.md)
    snr, files = {}, {}
    for limit in (0.0, 5.0, 1e30):
        monkeypatch.setattr(neighbours, "LOCAL_NEAR", limit)
        c = slfcl.EOBCodec(n_clusters=1, n_exemplars=3, train_sparsity=6, max_iter=3, tolerance=1e-3, gamma=gamma)
        files[limit] = c.encode(slf, device=runtime, progress=False)
        back = slfcl.decode(files[limit], device=runtime)
        snr[limit] = metrics.snr_db(transfer.forward(C[m], gamma, e), transfer.forward(back.radiance[m], gamma, e))
    assert files[1e30] == files[0.0]
    assert snr[5.0] > snr[0.0] + 1.0, snr
