"""Rate–distortion coding of HRDFs with their cluster's exemplars: which exemplar each HRDF uses,
how many coefficients it keeps, and which exemplars are worth storing at all.

Every (HRDF i, candidate exemplar a) pair is projected once, S = U_a^T H_i V_a (float64), and its
channel-summed coefficient energies are sorted; from those alone every mode below is a count:

- ``"rd"`` (one Lagrangian criterion for the whole object): a coefficient is kept when the
  distortion it saves, w_i e_ij, exceeds the price of its bytes, lambda * b; lambda is the one
  value that meets the object's distortion target sum_i w_i |H_i - H^_i|^2 <= D. Each HRDF takes
  the exemplar of least D_ia + lambda R_ia. Keeping the largest weighted energies first is what
  minimises the total distortion at a given number of coefficients (reverse water-filling with
  equal cost per coefficient), instead of one threshold per HRDF that spends bytes where little
  is seen (a dim texel at relative tolerance) or starves an HRDF of many mid-sized coefficients.
- ``"per-hrdf"``: the fewest largest coefficients whose dropped energy is <= thr2_i (the relative
  and absolute thresholds), the exemplar needing the fewest (ties: least error).

A noise floor (``floor2_i``, the noise energy of HRDF i, see :mod:`slfcl.noise`) caps every HRDF's
count at the fewest coefficients whose dropped energy is within its floor: coefficients beyond are
what the noise explains (the discrepancy principle), and coding them would code noise.

A noise support (``noise`` given to :func:`candidates`) is the denoising half: per cluster and
candidate exemplar, a coefficient position stays available only where the cluster's members
together hold more energy there than ``kappa`` times the noise they hold there,
sum_i (e_ij - kappa N_ij) > 0 (N_ij: the Monte-Carlo noise energy of coefficient j of HRDF i, the
per-cell variance projected on the squared basis pair; or white noise of the HRDF's noise
energy). Keeping a position for every member saves its signal, sum (e - N), and keeps its noise,
sum N: worth it where sum (e - 2N) > 0, so kappa = 2 is the break-even and larger kappa leaves
out more of what is mostly noise. One HRDF cannot tell a noisy coefficient from a signal one; the
members of a cluster, which share their shape, can (what a shared dictionary, CPCA's components or
K-SVD's atoms, does implicitly); the format is unchanged. With a noise support the allocation
counts distortion against the truth: a kept coefficient is worth e - 2N (the signal it saves,
e - N, less the noise it keeps), what is never kept costs its signal only. What no allocation can
keep (out of the support, or of no positive worth) is the object's floor (:func:`support_floor`);
the tolerance is the error allowed on top of it, so every tolerance is reachable, the file shrinks
steadily as the tolerance grows, and 0 gives the largest denoised file. The values kept are then
shrunk by their Wiener gain, its signal pooled over the texel's atlas neighbours
(:func:`slfcl.eob.coder.wiener`, :mod:`slfcl.eob.neighbours`).

Exemplar pruning (:func:`prune`): an exemplar stays only while what it saves (the rise of its
members' costs if they moved to their next-best exemplar of the cluster) exceeds its own bytes.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import noise as noise_mod
from .format import Codes

CHUNK_BYTES = 32 << 20      # float64 coefficients projected at a time


def _project(H, U, V, ph, pe):
    """S (P, m1*m2, C) float64 of pairs (ph, pe)."""
    Ht = np.asarray(H[ph], np.float64).transpose(0, 3, 1, 2)                    # (P, C, m1, m2)
    Ua = np.asarray(U, np.float64)[pe].transpose(0, 2, 1)[:, None]
    Va = np.asarray(V, np.float64)[pe][:, None]
    S = Ua @ Ht @ Va                                                             # (P, C, m1, m2)
    P, C, m1, m2 = S.shape
    return S.reshape(P, C, m1 * m2).transpose(0, 2, 1)


@dataclass
class Candidates:
    """Sorted coefficient energies of every (HRDF, candidate exemplar) pair."""
    pair_hrdf: np.ndarray    # (P,) int64, grouped by HRDF
    pair_ex: np.ndarray      # (P,) int64 global exemplar index
    rel: np.ndarray          # (P, mm) float32: energies / |H_i|^2, descending
    tail: np.ndarray         # (P, mm + 1) float32: tail[k] = sum_{j >= k} rel[j] (dropped if k kept)
    energy: np.ndarray       # (n,) float64 |H_i|^2
    pair_slot: np.ndarray | None = None   # (P,) row of ``support`` the pair codes within
    support: np.ndarray | None = None     # (slots, mm) bool: positions a pair may keep (None: all)
    usable: np.ndarray | None = None      # (P,) nonzero in-support energies (None: mm)
    signal: np.ndarray | None = None      # (P, mm) float32 energies less noise (keep_signal)
    pooled: np.ndarray | None = None      # (P, mm) float32 the neighbours' (slfcl.eob.neighbours.pooled)

    def first(self, n):
        """(n,) index of each HRDF's first pair (HRDFs without candidates: -1)."""
        out = np.full(n, -1, np.int64)
        out[self.pair_hrdf[::-1]] = np.arange(self.pair_hrdf.size)[::-1]
        return out


SUPPORT_KAPPA = 4.0   # noise support: a position stays where the members' energy > kappa x their noise (docs/eob.md)


def _noise_energy(noise, U, V, ph, pe, mm):
    """(P, mm) float64 channel-summed noise energy of every coefficient of pairs (ph, pe):
    ``noise`` ("cells", (n, m1, m2, C) variance): the variance projected on the squared basis
    pair (independent cells); ("white", (n,) noise energies): spread evenly (orthonormal bases
    keep white noise white)."""
    kind, val = noise
    if kind == "white":
        return np.repeat((np.asarray(val, np.float64)[ph] / mm)[:, None], mm, axis=1)
    N = _project(val, np.asarray(U, np.float64) ** 2, np.asarray(V, np.float64) ** 2, ph, pe)
    return N.sum(axis=2)


def pairs(labels, energy, cluster_exemplars):
    """(HRDF, exemplar, support slot) of every lit HRDF with each exemplar of its cluster, by HRDF."""
    ph, pe, ps = [], [], []
    width = max((len(ex) for ex in cluster_exemplars), default=0)
    for c, ex in enumerate(cluster_exemplars):
        members = np.flatnonzero((labels == c) & (energy > 0))
        if members.size == 0:
            continue
        if len(ex) == 0:
            raise RuntimeError(f"cluster {c} has light but no exemplars")  # training guarantees one
        ph.append(np.repeat(members, len(ex)))
        pe.append(np.tile(np.asarray(ex, np.int64), members.size))
        ps.append(np.tile(c * width + np.arange(len(ex), dtype=np.int64), members.size))
    ph, pe, ps = (np.concatenate(a) if a else np.zeros(0, np.int64) for a in (ph, pe, ps))
    order = np.argsort(ph, kind="stable")
    return ph[order], pe[order], ps[order]


def candidates(H, labels, U, V, cluster_exemplars, noise=None, kappa=SUPPORT_KAPPA, support=None,
               keep_signal=False) -> Candidates:
    """Project every lit HRDF on every exemplar of its cluster; with ``noise`` ("cells", variance or
    "white", noise energies) within its noise support: ``support`` ((clusters * width, m1*m2) bool,
    :func:`support_sums` over the object), else these HRDFs'; ``keep_signal``: keep ``signal``."""
    H = np.asarray(H)
    n, m1, m2, nc = H.shape
    mm = m1 * m2
    energy = np.sum(np.asarray(H, np.float64) ** 2, axis=(1, 2, 3))
    width = max((len(ex) for ex in cluster_exemplars), default=0)
    ph, pe, ps = pairs(labels, energy, cluster_exemplars)
    P = ph.size
    rel = np.empty((P, mm), np.float32)
    tail = np.empty((P, mm + 1), np.float32)
    step = max(1, CHUNK_BYTES // (mm * nc * 8 * 3))
    given, support, usable, signal = support, None, None, None
    if noise is not None:
        # First pass: the members' energy and noise per (cluster, exemplar) and position.
        acc = np.zeros((len(cluster_exemplars) * width, mm))
        signal = np.empty((P, mm), np.float32) if keep_signal else None
        for s in range(0, P, step):
            sl = slice(s, min(P, s + step))
            S = _project(H, U, V, ph[sl], pe[sl])
            e = np.sum(S * S, axis=2)
            N = _noise_energy(noise, U, V, ph[sl], pe[sl], mm) if given is None or signal is not None else None
            if given is None:
                np.add.at(acc, ps[sl], e - float(kappa) * N)
            if signal is not None:
                signal[sl] = e - N
            rel[sl] = e / energy[ph[sl]][:, None]
        support = acc > 0 if given is None else np.asarray(given, bool)
        usable = np.zeros(P, np.int64)
        noise_total = noise_mod.spec_energy(noise)
    for s in range(0, P, step):
        sl = slice(s, min(P, s + step))
        if support is None:
            S = _project(H, U, V, ph[sl], pe[sl])
            e = np.sum(S * S, axis=2) / energy[ph[sl]][:, None]
            out = 0.0
        else:
            # Against the truth, not the noisy input: keeping a coefficient saves its signal
            # (e - N) and keeps its noise N, so it is worth e - 2N (N: the HRDF's noise per
            # coefficient, N_i / mm, as good as white in the coded domain); the dropped share
            # is what the signal loses, 1 - N_i/|H_i|^2 - the kept worth.
            # A kappa under 2 (slfcl.rate's second stage: a budget beyond what kappa 2 allows)
            # counts the noise as min(kappa, 2) / 2 of what it is, so the file grows continuously
            # to the one without a support (kappa 0: every coefficient at its energy).
            f = min(float(kappa), 2.0)
            share = noise_total[ph[sl]] / energy[ph[sl]]
            e = rel[sl].astype(np.float64) - f * (share / mm)[:, None]
            e = np.where(~support[ps[sl]] | (e <= 0), 0.0, e)
            usable[sl] = np.sum(e > 0, axis=1)
            out = np.maximum(1.0 - 0.5 * f * share - np.sum(e, axis=1), 0.0)
        e = -np.sort(-e, axis=1)
        rel[sl] = e
        # Summed from the small end (all positive terms, no cancellation), in float64.
        t = np.cumsum(e[:, ::-1], axis=1)[:, ::-1] + np.asarray(out)[..., None]
        tail[sl, :mm] = t
        tail[sl, mm] = out
    return Candidates(ph, pe, rel, tail, energy, ps if support is not None else None, support, usable, signal)


def support_sums(H, labels, U, V, cluster_exemplars, noise, kappa=SUPPORT_KAPPA) -> np.ndarray:
    """(clusters * width, m1*m2) float64: per (cluster, exemplar) and position, the members'
    energy less kappa times their noise, summed over these HRDFs (the noise support is where the
    object's sum is > 0; chunks' sums add up)."""
    H = np.asarray(H)
    n, m1, m2, nc = H.shape
    mm = m1 * m2
    energy = np.sum(np.asarray(H, np.float64) ** 2, axis=(1, 2, 3))
    width = max((len(ex) for ex in cluster_exemplars), default=0)
    acc = np.zeros((len(cluster_exemplars) * width, mm))
    step = max(1, CHUNK_BYTES // (mm * nc * 8 * 3))
    for c, ex in enumerate(cluster_exemplars):
        members = np.flatnonzero((labels == c) & (energy > 0))
        for k, a in enumerate(ex):
            for s in range(0, members.size, step):
                ph = members[s:s + step]
                pe = np.full(ph.size, a, np.int64)
                S = _project(H, U, V, ph, pe)
                acc[c * width + k] += np.sum(np.sum(S * S, axis=2) - float(kappa) * _noise_energy(noise, U, V, ph, pe, mm),
                                             axis=0)
    return acc


def _count_within(tail, frac, usable=None):
    """Per pair, the fewest coefficients whose dropped share is <= frac (per pair); at most the
    pair's usable ones (beyond, a noise support's floor: more would store zeros)."""
    k = np.sum(tail[:, :-1] > frac[:, None], axis=1)
    return k if usable is None else np.minimum(k, usable)


def _pick(cand, cost, tiebreak, n):
    """Per HRDF, the pair of least cost (then least tiebreak, then first) -> (n,) pair index, -1
    for HRDFs without pairs."""
    order = np.lexsort((np.arange(cost.size), tiebreak, cost, cand.pair_hrdf))
    first = np.ones(order.size, bool)
    first[1:] = cand.pair_hrdf[order][1:] != cand.pair_hrdf[order][:-1]
    best = np.full(n, -1, np.int64)
    best[cand.pair_hrdf[order][first]] = order[first]
    return best


@dataclass
class Allocation:
    pair: np.ndarray         # (n,) chosen pair per HRDF (-1: nothing to code)
    count: np.ndarray        # (n,) coefficients kept
    dropped: np.ndarray      # (n,) dropped energy |H_i|^2 * tail (unweighted)
    threshold: float         # rd: the weighted energy a kept coefficient exceeds (lambda * b)
    noise_limited: np.ndarray   # (n,) bool: the noise floor, not the rate, set the count


def per_hrdf(cand: Candidates, thr2, floor2=None, live=None) -> Allocation:
    """Fewest coefficients meeting each HRDF's own budget thr2 (and no more than its noise floor
    needs); the exemplar needing the fewest, ties: least error."""
    n = cand.energy.size
    e = np.maximum(cand.energy[cand.pair_hrdf], 1e-300)
    budget = np.asarray(thr2, np.float64)
    if floor2 is not None:
        budget = np.maximum(budget, floor2)
    k = _count_within(cand.tail, budget[cand.pair_hrdf] / e, cand.usable)
    rows = np.arange(cand.pair_hrdf.size)
    res = cand.tail[rows, k].astype(np.float64)
    cost = k.astype(np.float64) + (0 if live is None else np.where(live[cand.pair_ex], 0, np.inf))
    best = _pick(cand, cost, res, n)
    return _finish(cand, best, k, np.inf, floor2, n)


def _finish(cand, best, k, threshold, floor2, n):
    ok = best >= 0
    count = np.zeros(n, np.int64)
    dropped = cand.energy.copy()
    count[ok] = k[best[ok]]
    dropped[ok] = cand.energy[ok] * cand.tail[best[ok], count[ok]]
    limited = np.zeros(n, bool)
    if floor2 is not None:
        kf = _count_within(cand.tail[best[ok]], floor2[ok] / np.maximum(cand.energy[ok], 1e-300),
                           None if cand.usable is None else cand.usable[best[ok]])
        limited[ok] = count[ok] >= kf
    return Allocation(best, count, dropped, threshold, limited)


def _kcap(cand, floor2):
    """Per pair, the most coefficients it may keep: its usable ones, and no more than its noise
    floor needs."""
    if floor2 is None:
        return np.full(cand.pair_hrdf.size, cand.rel.shape[1]) if cand.usable is None else cand.usable
    return _count_within(cand.tail, floor2[cand.pair_hrdf] / np.maximum(cand.energy[cand.pair_hrdf], 1e-300),
                         cand.usable)


def count_above(rel, a, t) -> np.ndarray:
    """Per row i, how many of rel[i] (descending) have rel[i, j] * a[i] > t, the product in
    float64: a binary search per row (log2(mm) + 1 columns read instead of mm; the products are
    non-increasing along a row, so the count is the same as counting them all)."""
    n, mm = rel.shape
    a = np.asarray(a, np.float64)
    lo, hi = np.zeros(n, np.int64), np.full(n, mm, np.int64)
    rows = np.arange(n)
    while True:
        open_ = lo < hi
        if not open_.any():
            return lo
        mid = (lo + hi) // 2
        above = open_ & (rel[rows, np.minimum(mid, mm - 1)].astype(np.float64) * a > t)
        lo = np.where(above, mid + 1, lo)
        hi = np.where(open_ & ~above, mid, hi)


def _rd_counts(cand, t, weight, kcap):
    """Per pair, coefficients of weighted energy above t (at most kcap), their weighted dropped
    energy and the Lagrangian cost D + t * count (t = lambda * bytes per coefficient). The
    weighted energies are the products :func:`eligible` ranks, so counts and threshold agree."""
    a = (weight * cand.energy)[cand.pair_hrdf]
    k = np.minimum(count_above(cand.rel, a, t), kcap)
    rows = np.arange(k.size)
    D = a * cand.tail[rows, k]
    return k, D, D + np.where(k > 0, t * np.maximum(k, 1), 0.0)   # no inf * 0


def eligible(cand, best, weight, kcap):
    """For a fixed choice of pairs: every coefficient they may keep (rank < kcap), as weighted
    energy (float64), and the weighted energy forced out (beyond kcap)."""
    ok = best >= 0
    b = best[ok]
    a = (weight * cand.energy)[ok]
    forced = float(np.sum(a * cand.tail[b, kcap[b]]))
    rank = np.arange(cand.rel.shape[1])[None, :]
    return (cand.rel[b].astype(np.float64) * a[:, None])[rank < kcap[b][:, None]], forced


# The threshold from a histogram of weighted energies (summable over chunks in a fixed order),
# made exact by the values inside the one bin where the dropped total crosses the target.
BINS_PER_OCTAVE = 64
_LOG2_LO, _LOG2_HI = -1100, 1100   # float64 energies of float32 data live well inside
N_BINS = (_LOG2_HI - _LOG2_LO) * BINS_PER_OCTAVE


def value_bins(v):
    """Histogram bin of each weighted energy (-1: zero, never kept nor counted)."""
    v = np.asarray(v, np.float64)
    with np.errstate(divide="ignore"):
        b = np.floor(np.log2(v) * BINS_PER_OCTAVE) - _LOG2_LO * BINS_PER_OCTAVE
    return np.clip(np.where(v > 0, b, -1), -1, N_BINS - 1).astype(np.int64)


def histogram(v) -> dict:
    """Sparse histogram of positive weighted energies: occupied bins, their sums and counts."""
    bins = value_bins(v)
    keep = bins >= 0
    bins, v = bins[keep], np.asarray(v, np.float64)[keep]
    sums = np.bincount(bins, weights=v, minlength=N_BINS)
    counts = np.bincount(bins, minlength=N_BINS)
    nz = np.flatnonzero(counts)
    return {"bins": nz, "sums": sums[nz], "counts": counts[nz]}


def in_bin(v, b) -> tuple[np.ndarray, float]:
    """(the values of bin b, sorted; the largest value below bin b, 0 if none)."""
    v = np.asarray(v, np.float64)
    bins = value_bins(v)
    below = v[(bins >= 0) & (bins < b)]
    return np.sort(v[bins == b]), float(below.max()) if below.size else 0.0


def threshold(hists, room, values_in_bin) -> tuple[float, int]:
    """(t, coefficients above t): the weighted energy t such that every eligible coefficient of
    at most t, dropped, stays within ``room`` (the target less what is forced out), and as many
    as can go, go (the smallest first). ``hists``: chunk histograms, summed in order;
    ``values_in_bin(b)``: (values of bin b over every chunk, sorted; the largest below bin b)."""
    sums, counts = np.zeros(N_BINS), np.zeros(N_BINS, np.int64)
    for h in hists:
        sums[h["bins"]] += h["sums"]
        counts[h["bins"]] += h["counts"]
    if room <= 0:
        return 0.0, int(counts.sum())                      # keep every eligible coefficient
    csum = np.cumsum(sums)
    b = int(np.searchsorted(csum, room, side="right"))     # the first bin that does not fit whole
    if b >= N_BINS:
        return np.inf, 0
    vals, below = values_in_bin(b)
    inside = (csum[b - 1] if b > 0 else 0.0) + np.cumsum(vals)
    j = int(np.searchsorted(inside, room, side="right"))   # the j smallest of bin b can go too
    t = float(vals[j - 1]) if j > 0 else below
    return t, int(counts[b + 1:].sum()) + int(np.sum(vals > t))


def _threshold_for(cand, best, weight, kcap, target):
    """The threshold of :func:`threshold` for one set of candidates."""
    vals, forced = eligible(cand, best, weight, kcap)
    return threshold([histogram(vals)], target - forced, lambda b: in_bin(vals, b))


def support_floor(cand: Candidates, weight=None, live=None) -> float:
    """The weighted energy no allocation can keep: per HRDF, over its (live) pairs, the least of
    what lies out of the noise support or has no positive worth; 0 without a support."""
    if cand.support is None or cand.pair_hrdf.size == 0:
        return 0.0
    n = cand.energy.size
    weight = np.ones(n) if weight is None else np.asarray(weight, np.float64)
    rows = np.arange(cand.pair_hrdf.size)
    f = (weight * cand.energy)[cand.pair_hrdf] * cand.tail[rows, _kcap(cand, None)].astype(np.float64)
    if live is not None:
        f = np.where(live[cand.pair_ex], f, np.inf)
    least = np.full(n, np.inf)
    np.minimum.at(least, cand.pair_hrdf, f)
    return float(np.sum(least[np.isfinite(least)]))


def rd_start(cand, dead, n):
    """The first pick: per HRDF, the exemplar that compacts it best at a sixteenth of its
    coefficients (``dead``: inf for pairs of pruned exemplars)."""
    q = max(1, cand.rel.shape[1] // 16)
    return _pick(cand, -(1.0 - cand.tail[:, q]) + dead, np.arange(cand.pair_hrdf.size), n)


def rd_picks(cand, ts, weight, kcap, dead, n, made=()) -> list:
    """Every round's pick: the first, then per threshold of ``ts`` the pair of least D + t k;
    ``made``: the picks of a prefix of ``ts`` already made (extended, not made again)."""
    picks = list(made) or [rd_start(cand, dead, n)]
    for t in ts[len(picks) - 1:]:
        _, D, J = _rd_counts(cand, t, weight, kcap)
        picks.append(_pick(cand, J + dead, D, n))
    return picks


def converged(same) -> bool:
    """Whether the rounds stop at this pick: ``same[i]`` says it equals round i's; it stops where
    it repeats the previous pick or any later than the first (a cycle)."""
    j = len(same)
    return j >= 1 and any(same[min(1, j - 1):j])


def dead_pairs(cand, live):
    return np.zeros(cand.pair_hrdf.size) if live is None else np.where(live[cand.pair_ex], 0.0, np.inf)


def rate_distortion(cand: Candidates, target, weight=None, floor2=None, live=None, rounds=4) -> Allocation:
    """Global Lagrangian allocation meeting sum_i w_i dropped_i <= ``target`` (weighted energy):
    alternately the threshold for the picks and the picks at that threshold, ``rounds`` times at
    most. The threshold meets the target as if there were no floors; the floors then only cap
    counts, so a noise floor never makes the file larger."""
    n = cand.energy.size
    weight = np.ones(n) if weight is None else np.asarray(weight, np.float64)
    kcap, free, dead = _kcap(cand, floor2), _kcap(cand, None), dead_pairs(cand, live)
    ts = []
    picks = []
    while True:
        picks = rd_picks(cand, ts, weight, kcap, dead, n, picks)
        t, _ = _threshold_for(cand, picks[-1], weight, free, target)
        if len(ts) == rounds or converged([np.array_equal(picks[-1], p) for p in picks[:-1]]):
            break
        ts.append(t)
    k, _, _ = _rd_counts(cand, t, weight, kcap)
    return _finish(cand, picks[-1], k, t, floor2, n)


def pair_costs(cand: Candidates, alloc_kind, *, thr2=None, t=None, weight=None, floor2=None):
    """Each pair's cost in the currency its mode compares: per-HRDF: coefficients; rd: D + t k."""
    n = cand.energy.size
    if alloc_kind == "per-hrdf":
        e = np.maximum(cand.energy[cand.pair_hrdf], 1e-300)
        budget = np.asarray(thr2, np.float64) if floor2 is None else np.maximum(thr2, floor2)
        return _count_within(cand.tail, budget[cand.pair_hrdf] / e, cand.usable).astype(np.float64)
    weight = np.ones(n) if weight is None else weight
    return _rd_counts(cand, t, weight, _kcap(cand, floor2))[2]


def prune_savings(cand: Candidates, cost, live, n_exemplars):
    """(E,) what each live exemplar saves (the rise of its HRDFs' costs if they moved to their
    next-best live pair; inf: no alternative), and (E,) whether some HRDF uses it."""
    n = cand.energy.size
    hs, ex = cand.pair_hrdf, cand.pair_ex
    c = np.where(live[ex], cost, np.inf)
    order = np.lexsort((np.arange(c.size), c, hs))
    first = np.ones(order.size, bool)
    first[1:] = hs[order][1:] != hs[order][:-1]
    second = np.zeros(order.size, bool)
    second[1:] = (~first[1:]) & first[:-1]
    best_cost, best_ex, next_cost = np.full(n, np.inf), np.full(n, -1), np.full(n, np.inf)
    best_cost[hs[order][first]] = c[order][first]
    best_ex[hs[order][first]] = ex[order][first]
    next_cost[hs[order][second]] = c[order][second]
    has = best_ex >= 0
    saving = np.zeros(n_exemplars)
    np.add.at(saving, best_ex[has], next_cost[has] - best_cost[has])
    used = np.zeros(n_exemplars, bool)
    used[best_ex[has]] = True
    return saving, used


def prune_step(saving, used, price, live, keep=(), groups=None) -> list:
    """The exemplars one greedy round removes: the one whose saving falls shortest of its price
    (an unused one first: it saves nothing), while one does; with ``groups`` (exemplar lists no
    HRDF shares across: the clusters), one per group, which gives the global greedy's live set
    (a removal changes only its own group's savings)."""
    keep = np.asarray(list(keep), np.int64)
    net = np.asarray(saving, np.float64) - np.asarray(price, np.float64)
    net[~live] = np.inf
    net[keep] = np.inf
    kept = np.zeros(live.size, bool)
    kept[keep] = True
    net[live & ~used & ~kept] = -np.inf
    out = []
    for g in ([np.arange(live.size)] if groups is None else [np.asarray(g, np.int64) for g in groups if len(g)]):
        a = int(g[np.argmin(net[g])])
        if net[a] < 0:
            out.append(a)
    return out


def prune(cand: Candidates, cost, price, n_exemplars, keep=(), groups=None):
    """Exemplars worth their bytes. ``cost`` (P,) each pair's cost, ``price`` (E,) each exemplar's
    own cost in the same currency; ``keep`` exemplars are never removed (the shared DCT pair, which
    the file does not store). Greedy rounds of :func:`prune_step`, each removal moving its HRDFs
    to their next-best live exemplar. -> (E,) bool live."""
    live = np.ones(n_exemplars, bool)
    while True:
        gone = prune_step(*prune_savings(cand, cost, live, n_exemplars), price, live, keep, groups)
        if not gone:
            return live
        live[gone] = False


def codes(H, U, V, cand: Candidates, alloc: Allocation) -> Codes:
    """The coefficients the allocation keeps: per HRDF the ``count`` largest of its chosen pair,
    indices increasing (float64 values, residual the dropped energy)."""
    H = np.asarray(H)
    n, m1, m2, nc = H.shape
    ok = np.flatnonzero(alloc.pair >= 0)
    exemplar = np.zeros(n, np.int64)
    count = np.where(alloc.pair >= 0, alloc.count, 0)
    exemplar[ok] = cand.pair_ex[alloc.pair[ok]]
    exemplar[count == 0] = 0
    offset = np.concatenate([[0], np.cumsum(count, dtype=np.int64)])
    idx = np.zeros(offset[-1], np.uint16)
    val = np.zeros((offset[-1], nc))
    residual = cand.energy.copy()
    mm = m1 * m2
    step = max(1, CHUNK_BYTES // (mm * nc * 8 * 3))
    live = ok[count[ok] > 0]
    for s in range(0, live.size, step):
        hs = live[s:s + step]
        S = _project(H, U, V, hs, exemplar[hs])
        e = np.sum(S * S, axis=2)
        if cand.support is not None:      # outside its noise support a pair keeps nothing
            e_pick = np.where(cand.support[cand.pair_slot[alloc.pair[hs]]], e, -1.0)
        else:
            e_pick = e
        order = np.lexsort((np.broadcast_to(np.arange(mm), e.shape), -e_pick), axis=1)
        for r, h in enumerate(hs):
            k = count[h]
            sel = np.sort(order[r, :k])
            idx[offset[h]:offset[h + 1]] = sel
            val[offset[h]:offset[h + 1]] = S[r, sel]
            residual[h] = float(np.sum(np.delete(e[r], sel)))
    return Codes(exemplar, offset, idx, val, residual)


ALLOCATIONS = ("rd", "relative", "absolute")


WEIGHTS = ("none", "tonemap")


def tonemap_weight(H: np.ndarray) -> np.ndarray:
    """Per HRDF, how much a unit of radiance error shows in a tone-mapped image
    (:func:`slfcl.metrics.tonemap`, sRGB of clip(x, 0, 1)): the squared slope of the sRGB curve at
    the HRDF's mean value (clamped to [0.0031308, 1], the curve's linear toe and its clip), so an
    error in a dark texel, which sRGB brightens, weighs more than the same error in a bright one."""
    x = np.clip(np.asarray(H, np.float64).mean(axis=(1, 2, 3)), 0.0031308, 1.0)
    return (1.055 / 2.4 * x ** (1.0 / 2.4 - 1.0)) ** 2
