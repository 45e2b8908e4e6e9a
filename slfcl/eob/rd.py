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
  and absolute thresholds), the exemplar needing the fewest (ties: least error) — as
  :func:`slfcl.coding.greedy_code` does with the project kernel.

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
out more of what is mostly noise. With a noise support the allocation counts distortion against the truth rather than against the
noisy input: a kept coefficient is worth e - 2N (the signal it saves, e - N, less the noise it
keeps, N), what is never kept costs its signal only, so an exemplar is not preferred for keeping
noise. What no allocation can keep (out of the support, or of no positive worth) is the object's
floor (:func:`support_floor`); the tolerance is the error allowed on top of it, so every
tolerance is reachable, the file shrinks steadily as the tolerance grows (before: a target under
a floor that moved with the bases' rounding step gave the largest file, and the size jumped by
up to 35 % between neighbouring tolerances, which the rate search could not land on), and 0
gives the largest denoised file instead of coding the noise. One HRDF cannot tell a noisy coefficient from a signal one;
the members of a cluster, which share their shape, can: the test is what a shared dictionary
(CPCA's components, K-SVD's atoms) does implicitly, and it leaves the format unchanged (the file
holds the coefficients kept; only the encoder knows why).

Exemplar pruning (:func:`prune`): an exemplar stays only while what it saves (the rise of its
members' costs if they moved to their next-best exemplar of the cluster) exceeds its own bytes.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import coding
from .coding import Codes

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

    def first(self, n):
        """(n,) index of each HRDF's first pair (HRDFs without candidates: -1)."""
        out = np.full(n, -1, np.int64)
        out[self.pair_hrdf[::-1]] = np.arange(self.pair_hrdf.size)[::-1]
        return out


SUPPORT_KAPPA = 4.0   # noise support: a position stays where the members' energy > kappa x their noise (4: measured with the cube-root transfer, README)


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


def candidates(H, labels, U, V, cluster_exemplars, noise=None, kappa=SUPPORT_KAPPA, support=None) -> Candidates:
    """Project every lit HRDF on every exemplar of its cluster; with ``noise`` ("cells", variance)
    or ("white", per-HRDF noise energy), restrict each (cluster, exemplar) to its noise support
    (see the module): the one ``support`` gives ((clusters * width, m1*m2) bool, from
    :func:`support_sums` over every HRDF of the object: a chunk of them, slfcl.stream), else
    the one these HRDFs make."""
    H = np.asarray(H)
    n, m1, m2, nc = H.shape
    mm = m1 * m2
    energy = np.sum(np.asarray(H, np.float64) ** 2, axis=(1, 2, 3))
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
    ph, pe, ps = ph[order], pe[order], ps[order]
    P = ph.size
    rel = np.empty((P, mm), np.float32)
    tail = np.empty((P, mm + 1), np.float32)
    step = max(1, CHUNK_BYTES // (mm * nc * 8 * 3))
    given, support, usable = support, None, None
    if noise is not None:
        # First pass: the members' energy and noise per (cluster, exemplar) and position.
        acc = np.zeros((len(cluster_exemplars) * width, mm))
        for s in range(0, P, step):
            sl = slice(s, min(P, s + step))
            S = _project(H, U, V, ph[sl], pe[sl])
            e = np.sum(S * S, axis=2)
            if given is None:
                np.add.at(acc, ps[sl], e - float(kappa) * _noise_energy(noise, U, V, ph[sl], pe[sl], mm))
            rel[sl] = e / energy[ph[sl]][:, None]
        support = acc > 0 if given is None else np.asarray(given, bool)
        usable = np.zeros(P, np.int64)
        kind, val = noise
        noise_total = np.asarray(val, np.float64) if kind == "white" else np.sum(np.asarray(val, np.float64), axis=(1, 2, 3))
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
            share = noise_total[ph[sl]] / energy[ph[sl]]
            e = rel[sl].astype(np.float64) - 2.0 * (share / mm)[:, None]
            e = np.where(~support[ps[sl]] | (e <= 0), 0.0, e)
            usable[sl] = np.sum(e > 0, axis=1)
            out = np.maximum(1.0 - share - np.sum(e, axis=1), 0.0)
        e = -np.sort(-e, axis=1)
        rel[sl] = e
        # Summed from the small end (all positive terms, no cancellation), in float64.
        t = np.cumsum(e[:, ::-1], axis=1)[:, ::-1] + np.asarray(out)[..., None]
        tail[sl, :mm] = t
        tail[sl, mm] = out
    return Candidates(ph, pe, rel, tail, energy, ps if support is not None else None, support, usable)


def support_sums(H, labels, U, V, cluster_exemplars, noise, kappa=SUPPORT_KAPPA) -> np.ndarray:
    """(clusters * width, m1*m2) float64: per (cluster, exemplar) and position, the members'
    energy less kappa times their noise, summed over these HRDFs (the noise support is where the
    object's sum is > 0; chunks' sums add up, slfcl.stream)."""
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


def _rd_counts(cand, t, weight, kcap):
    """Per pair, coefficients of weighted energy above t (at most kcap), their weighted dropped
    energy and the Lagrangian cost D + t * count (t = lambda * bytes per coefficient)."""
    a = (weight * cand.energy)[cand.pair_hrdf]
    with np.errstate(divide="ignore", invalid="ignore"):
        rt = np.where(a > 0, t / a, np.inf)
    k = np.minimum(np.sum(cand.rel > rt[:, None], axis=1), kcap)
    rows = np.arange(k.size)
    D = a * cand.tail[rows, k]
    return k, D, D + np.where(k > 0, t * np.maximum(k, 1), 0.0)   # no inf * 0


def _threshold_for(cand, best, weight, kcap, target):
    """For a fixed choice of pairs, the weighted energy threshold t whose dropped total meets
    ``target``: every eligible coefficient (rank < kcap) sorted, the smallest dropped first."""
    ok = best >= 0
    b = best[ok]
    a = (weight * cand.energy)[ok]
    forced = float(np.sum(a * cand.tail[b, kcap[b]]))
    if target - forced <= 0:
        return 0.0                                    # keep every eligible coefficient
    rank = np.arange(cand.rel.shape[1])[None, :]
    vals = (cand.rel[b].astype(np.float64) * a[:, None])[rank < kcap[b][:, None]]
    vals.sort()
    csum = np.cumsum(vals)
    i = int(np.searchsorted(csum, target - forced, side="right"))   # the i smallest can go
    if i >= vals.size:
        return np.inf
    return float(vals[i - 1]) if i > 0 else 0.0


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


def rate_distortion(cand: Candidates, target, weight=None, floor2=None, live=None, rounds=4) -> Allocation:
    """Global Lagrangian allocation meeting sum_i w_i dropped_i <= ``target`` (weighted energy)."""
    n = cand.energy.size
    weight = np.ones(n) if weight is None else np.asarray(weight, np.float64)
    mm = cand.rel.shape[1]
    rows = np.arange(cand.pair_hrdf.size)
    kcap = _kcap(cand, floor2)
    dead = np.zeros(rows.size) if live is None else np.where(live[cand.pair_ex], 0.0, np.inf)
    # Start from the exemplar that compacts each HRDF best at a quarter of its coefficients.
    q = max(1, mm // 16)
    best = _pick(cand, -(1.0 - cand.tail[:, q]) + dead, rows, n)
    t = 0.0
    seen = set()
    # The threshold meets the target as if there were no floors; the floors then only cap counts,
    # so a noise floor never makes the file larger (nor spends the bytes it saves elsewhere).
    free = _kcap(cand, None)
    for _ in range(rounds):
        t = _threshold_for(cand, best, weight, free, target)
        k, D, J = _rd_counts(cand, t, weight, kcap)
        new = _pick(cand, J + dead, D, n)
        key = new.tobytes()
        if np.array_equal(new, best) or key in seen:
            best = new
            break
        seen.add(key)
        best = new
    t = _threshold_for(cand, best, weight, free, target)
    k, _, _ = _rd_counts(cand, t, weight, kcap)
    return _finish(cand, best, k, t, floor2, n)


def pair_costs(cand: Candidates, alloc_kind, *, thr2=None, t=None, weight=None, floor2=None):
    """Each pair's cost in the currency its mode compares: per-HRDF: coefficients; rd: D + t k."""
    n = cand.energy.size
    if alloc_kind == "per-hrdf":
        e = np.maximum(cand.energy[cand.pair_hrdf], 1e-300)
        budget = np.asarray(thr2, np.float64) if floor2 is None else np.maximum(thr2, floor2)
        return _count_within(cand.tail, budget[cand.pair_hrdf] / e, cand.usable).astype(np.float64)
    weight = np.ones(n) if weight is None else weight
    return _rd_counts(cand, t, weight, _kcap(cand, floor2))[2]


def prune(cand: Candidates, cost, price, n_exemplars, keep=()):
    """Exemplars worth their bytes. ``cost`` (P,) each pair's cost, ``price`` (E,) each exemplar's
    own cost in the same currency; ``keep`` exemplars are never removed (the shared DCT pair, which
    the file does not store). Greedy: remove the exemplar whose saving falls shortest of its price
    while one does, each removal moving its HRDFs to their next-best live exemplar.
    -> (E,) bool live."""
    live = np.ones(n_exemplars, bool)
    keep = np.asarray(list(keep), np.int64)
    price = np.asarray(price, np.float64)
    n = cand.energy.size
    hs, ex = cand.pair_hrdf, cand.pair_ex
    while True:
        c = np.where(live[ex], cost, np.inf)
        order = np.lexsort((np.arange(c.size), c, hs))
        first = np.ones(order.size, bool)
        first[1:] = hs[order][1:] != hs[order][:-1]
        second = np.zeros(order.size, bool)
        second[1:] = (~first[1:]) & first[:-1]
        best_cost = np.full(n, np.inf)
        best_ex = np.full(n, -1)
        next_cost = np.full(n, np.inf)
        best_cost[hs[order][first]] = c[order][first]
        best_ex[hs[order][first]] = ex[order][first]
        next_cost[hs[order][second]] = c[order][second]
        has = best_ex >= 0
        saving = np.zeros(n_exemplars)
        np.add.at(saving, best_ex[has], next_cost[has] - best_cost[has])   # inf: no alternative
        net = saving - price
        net[~live] = np.inf
        net[keep] = np.inf
        used = np.zeros(n_exemplars, bool)
        used[best_ex[has]] = True
        # An exemplar nobody uses costs its price and saves nothing: gone first.
        net[live & ~used & ~np.isin(np.arange(n_exemplars), keep)] = -np.inf
        a = int(np.argmin(net))
        if not net[a] < 0:
            return live
        live[a] = False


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


# One object, end to end: bases at their precision, candidates, allocation, pruning, values ------

QUANT_SHARE = coding.QUANT_SHARE   # share of the error budget for the values' quantisation noise
BASIS_SHARE = 0.05   # share for the bases' rounding (quantised bases only)
ALLOCATIONS = ("rd", "relative", "absolute")


def prepare_bases(Us, Vs, shared, m1, m2, basis_dtype, tolerance, allocation, max_energy):
    """The exemplar pairs at the precision the file stores them (the coder projects with exactly
    these values): "auto" integers at the step BASIS_SHARE of the error budget allows ("absolute":
    relative to the largest HRDF energy ``max_energy``), or float16/float32; the shared DCT pair
    in float32, as the decoder computes it. -> (U, V float32, step exponents or None, the
    budget share the rounding takes)."""
    from .train import dct_basis
    E = len(Us)
    if basis_dtype == "auto":
        rel2 = BASIS_SHARE * float(tolerance) ** 2
        if allocation == "absolute":
            rel2 /= max(max_energy, 1e-300)
        basis_exp = np.full(E, coding.basis_exponent(rel2, m1, m2), np.int16)
        U = coding.dequantise_bases(coding.quantise_bases(np.array(Us), basis_exp), basis_exp)
        V = coding.dequantise_bases(coding.quantise_bases(np.array(Vs), basis_exp), basis_exp)
        share = BASIS_SHARE
    else:
        store = np.float16 if basis_dtype == "float16" else np.float32
        U = np.array(Us).astype(store).astype(np.float32)
        V = np.array(Vs).astype(store).astype(np.float32)
        basis_exp, share = None, 0.0
    # The shared DCT pair is not stored: the decoder computes it, in float32 as here.
    U[shared] = dct_basis(m1).astype(np.float32)
    V[shared] = dct_basis(m2).astype(np.float32)
    return U, V, basis_exp, share


class ObjectCoder:
    """Codes one object's HRDFs with its trained exemplars (``Us``, ``Vs``: lists of float64
    orthonormal matrices; ``cluster_exemplars[c]`` their indices for cluster c, the last entry of
    every cluster the shared DCT pair ``shared``, which the file need not store).

    ``allocation``: "rd" (tolerance = the object's relative error |H - H^| / |H| over all its
    HRDFs, weighted by ``weight``), "relative" or "absolute" (per HRDF, see coding.thresholds2).
    ``floor2``: per HRDF noise energy (times the user's scale) below which nothing is coded.
    ``noise``, ``kappa``: the noise support, when the noise is known before the candidates
    (else :meth:`restrict` after them).
    """

    def __init__(self, H, labels, Us, Vs, cluster_exemplars, shared, allocation, tolerance,
                 basis_dtype="auto", floor2=None, weight=None, noise=None, kappa=SUPPORT_KAPPA):
        self.H = np.ascontiguousarray(H, np.float32)
        n, m1, m2, nc = self.H.shape
        self.labels, self.shared, self.allocation = labels, int(shared), allocation
        self.tolerance, self.basis_dtype = float(tolerance), basis_dtype
        self.energy = np.sum(self.H.astype(np.float64) ** 2, axis=(1, 2, 3))
        self.weight = np.ones(n) if weight is None else np.asarray(weight, np.float64)
        self.cluster_exemplars = cluster_exemplars
        U, V, self.basis_exp, self.basis_share = prepare_bases(
            Us, Vs, self.shared, m1, m2, basis_dtype, self.tolerance, allocation, float(self.energy.max(initial=0.0)))
        self.U, self.V = U, V
        self.cand = candidates(self.H, labels, U, V, cluster_exemplars, noise, kappa)
        # The floor "rd" meets the tolerance on top of: None, this coder's own (support_floor);
        # a number, one shared by coders that compete at the same error (EOB's cluster counts).
        self.base_floor = None
        drop = 1.0 - QUANT_SHARE - self.basis_share
        self.set_floor(floor2)
        if allocation == "rd":
            self.target = self.tolerance ** 2 * float(np.sum(self.weight * self.energy))
            self.drop_target = drop * self.target
        else:
            from .coding import thresholds2
            thr2 = thresholds2(self.H, self.tolerance, allocation)
            self.thr2 = thr2
            # An HRDF the empty code already fits stores nothing (an infinite drop budget).
            self.drop2 = np.where(self.energy <= thr2, np.inf, drop * thr2)

    def set_floor(self, floor2):
        """Per HRDF noise energy never coded below (None: no floor); dropped coefficients take
        (1 - QUANT_SHARE) of it, the values' rounding the rest."""
        self.floor2 = None if floor2 is None else np.asarray(floor2, np.float64)
        self.drop_floor = None if self.floor2 is None else (1.0 - QUANT_SHARE) * self.floor2

    def restrict(self, noise, kappa=SUPPORT_KAPPA):
        """Candidates again, each (cluster, exemplar) within its noise support (see the module):
        ``noise`` ("cells", per-cell variance of the valid HRDFs) or ("white", noise energy per HRDF)."""
        self.cand = candidates(self.H, self.labels, self.U, self.V, self.cluster_exemplars, noise, kappa)

    def allocate(self, live=None) -> Allocation:
        if self.allocation == "rd":
            if self.drop_target >= float(np.sum(self.weight * self.energy)):
                live = None   # the empty code fits: nothing stored
                a = rate_distortion(self.cand, np.inf, self.weight, self.drop_floor, live)
            else:   # the tolerance on top of what the noise support leaves out (see the module)
                base = support_floor(self.cand, self.weight, live) if self.base_floor is None else self.base_floor
                a = rate_distortion(self.cand, self.drop_target + base, self.weight, self.drop_floor, live)
        else:
            a = per_hrdf(self.cand, self.drop2, self.drop_floor, live)
        return a

    def costs(self, alloc):
        if self.allocation == "rd":
            return pair_costs(self.cand, "rd", t=alloc.threshold, weight=self.weight, floor2=self.drop_floor)
        return pair_costs(self.cand, "per-hrdf", thr2=self.drop2, floor2=self.drop_floor)

    def exemplar_bytes(self):
        """Each exemplar's bytes as the file would hold it alone (zstd of its integers or floats)."""
        import zstandard
        z = zstandard.ZstdCompressor(level=9)
        out = np.zeros(len(self.U))
        for a in range(len(self.U)):
            if a == self.shared:
                continue
            if self.basis_exp is not None:
                from . import coding
                e = self.basis_exp[a:a + 1]
                parts = [coding.zigzag(coding.quantise_bases(B[a:a + 1].astype(np.float64), e)) for B in (self.U, self.V)]
            else:
                parts = [B[a].astype(np.float16 if self.basis_dtype == "float16" else np.float32) for B in (self.U, self.V)]
            # Byte planes, as the container's zstd-shuffle stores them.
            out[a] = sum(len(z.compress(np.ascontiguousarray(p).view(np.uint8).reshape(-1, p.itemsize).T.tobytes()))
                         for p in parts)
        return out

    def _least_kept_worth(self, alloc) -> float:
        """The smallest weighted worth among the coefficients the allocation keeps (0 if none)."""
        ok = (alloc.pair >= 0) & (alloc.count > 0)
        if not ok.any():
            return 0.0
        last = self.cand.rel[alloc.pair[ok], alloc.count[ok] - 1].astype(np.float64)
        return float(np.min(last * (self.weight * self.energy)[ok]))

    def prune(self, alloc, bytes_per_coef):
        """Live exemplars after pruning those whose bytes exceed the coefficient bytes they save."""
        price_bytes = self.exemplar_bytes()
        cost = self.costs(alloc)
        if self.allocation == "rd":
            t = alloc.threshold
            if t <= 0:
                # The target is out of reach (every coefficient of positive worth kept, as with a
                # noise support below its limit): lambda = 0 would make bytes free and keep every
                # exemplar. Price them at the least worth a kept coefficient has: an exemplar
                # must save what the cheapest coefficient it costs would save (measured: a
                # 256-texel plane at tolerance 1e-4 kept 23 exemplars, 27.6 kB; priced, 8, 13.5 kB).
                t = self._least_kept_worth(alloc)
            price = t * price_bytes / bytes_per_coef if np.isfinite(t) else price_bytes
        else:
            price = price_bytes / bytes_per_coef
        return prune(self.cand, cost, price, len(self.U), keep=(self.shared,))

    def finish(self, alloc):
        """-> (Codes, quantised values int16, step exponents int16)."""
        from . import coding
        c = codes(self.H, self.U, self.V, self.cand, alloc)
        n = self.energy.size
        count = c.count
        if self.allocation == "rd":
            total = max(int(count.sum()), 1)
            with np.errstate(divide="ignore", invalid="ignore"):
                noise2 = np.where(self.weight > 0, QUANT_SHARE * self.target * count / (total * self.weight), np.inf)
        else:
            noise2 = (1.0 - self.basis_share) * self.thr2 - c.residual
        if self.floor2 is not None:
            noise2 = np.maximum(noise2, self.floor2 - c.residual)
        # A budget beyond the HRDF's energy rounds every value to zero anyway.
        noise2 = np.minimum(np.where(np.isnan(noise2), np.inf, np.maximum(noise2, 0.0)), self.energy)
        qval, step = coding.quantise(c.val, c.offset, noise2[:n])
        return c, qval, step


def used_columns(c: Codes, n_exemplars: int, m1: int, m2: int) -> tuple[np.ndarray, np.ndarray]:
    """(E, m1), (E, m2) bool: the columns of each exemplar's U and V some coefficient uses."""
    owner = np.repeat(c.exemplar, c.count)
    r, col = np.divmod(np.asarray(c.idx, np.int64), m2)
    used_u, used_v = np.zeros((n_exemplars, m1), bool), np.zeros((n_exemplars, m2), bool)
    used_u[owner, r] = True
    used_v[owner, col] = True
    return used_u, used_v


def file_sections(coder: ObjectCoder, c: Codes, qval, step, n_clusters: int, coefficients: bool = True,
                  columns=None) -> dict:
    """The EOB sections of a coded object: stored exemplars renumbered in order, bases as int16
    with ``basis_step`` (then the shared DCT pair, when used, is not stored: the optional section
    ``shared_dct`` says that exemplar index E, one past the stored ones, names it) or as floats.
    Quantised bases store 0 in the columns no coefficient uses (:func:`used_columns`, or
    ``columns`` where the caller has them): the decoder never reads them, and zstd packs zeros.
    ``coefficients=False``: the position-major sections are None, for a caller that assembles
    them (slfcl.stream)."""
    from . import coding
    count = c.count
    used = np.unique(c.exemplar[count > 0])
    # Quantised bases (the new layout) leave the DCT pair to the decoder; float bases keep the
    # version-1 layout, where it is stored like any exemplar.
    implicit = coder.basis_exp is not None
    stored = used[used != coder.shared] if implicit else used
    dct_used = implicit and bool(np.any(used == coder.shared))
    remap = np.zeros(len(coder.U), np.int64)
    remap[stored] = np.arange(stored.size)
    if dct_used:
        remap[coder.shared] = stored.size
    if coder.basis_exp is not None:
        e = coder.basis_exp[stored]
        m1, m2 = coder.U.shape[1], coder.V.shape[1]
        used_u, used_v = used_columns(c, len(coder.U), m1, m2) if columns is None else columns
        # Measured (tools/bench_codec.py --snr 38): a third of the columns unused, U + V 65 -> 50 kB.
        U = coding.zigzag(np.where(used_u[stored][:, None, :], coding.quantise_bases(coder.U[stored].astype(np.float64), e), 0))
        V = coding.zigzag(np.where(used_v[stored][:, None, :], coding.quantise_bases(coder.V[stored].astype(np.float64), e), 0))
    else:
        dt = np.float16 if coder.basis_dtype == "float16" else np.float32
        U, V = coder.U[stored].astype(dt), coder.V[stored].astype(dt)
    out = {"U": U, "V": V}
    if coder.basis_exp is not None:
        out["basis_step"] = coder.basis_exp[stored].astype(np.int16)
    if dct_used:
        out["shared_dct"] = np.ones(1, np.uint8)
    exemplar = np.where(count > 0, remap[c.exemplar], 0).astype(np.uint16)
    out.update({"exemplar": exemplar, "count": count.astype(np.uint32), "step": step})
    if implicit:   # the new layout: position-major bit-planes and run deltas (coding.pack_coefficients)
        m1, m2 = coder.U.shape[1], coder.V.shape[1]
        out["coef_map"], out["coef_delta"], out["coef_dz"] = \
            coding.pack_coefficients(c.idx, qval, count, exemplar, m1 * m2) if coefficients else (None, None, None)
    else:
        out["coef_idx"] = c.idx.astype(np.uint16)
        out["coef_val"] = qval
    return out


def read_bases(sections: dict, m1: int, m2: int, section, FormatError):
    """float32 U (E', m1, m1), V (E', m2, m2) of an EOB file: float16/float32 sections (format v1)
    or zigzag-coded integers (uint16) with ``basis_step``, plus the DCT pair at index E when
    ``shared_dct`` is present."""
    from . import coding
    from .train import dct_basis
    a = sections.get("U")
    if "shared_dct" in sections and "basis_step" not in sections:
        raise FormatError("section 'shared_dct' belongs to the quantised-basis layout, which has 'basis_step'")
    dt = a.dtype if a is not None else np.dtype(np.float16)
    if dt not in (np.float16, np.float32, np.uint16):
        raise FormatError(f"section 'U' has dtype {dt}")
    U = section(sections, "U", dt, (-1, m1, m1))
    E = U.shape[0]
    V = section(sections, "V", dt, (E, m2, m2))
    if dt == np.uint16:
        e = section(sections, "basis_step", np.int16, (E,))
        if np.any(e > 0) or np.any(e < coding.BASIS_E_MIN):
            raise FormatError(f"section 'basis_step' holds an exponent outside [{coding.BASIS_E_MIN}, 0]")
        U = coding.dequantise_bases(coding.unzigzag(U), e)
        V = coding.dequantise_bases(coding.unzigzag(V), e)
    elif "basis_step" in sections:
        raise FormatError("section 'basis_step' given for float bases")
    U, V = U.astype(np.float32), V.astype(np.float32)
    if "shared_dct" in sections:
        flag = section(sections, "shared_dct", np.uint8, (1,))
        if int(flag[0]) != 1:
            raise FormatError(f"section 'shared_dct' is {int(flag[0])}, expected 1")
        U = np.concatenate([U, dct_basis(m1).astype(np.float32)[None]])
        V = np.concatenate([V, dct_basis(m2).astype(np.float32)[None]])
    return U, V


def read_coefficients(sections: dict, count, exemplar, mm: int, c: int, section, FormatError):
    """Texel-major (uint16 packed indices (total,), int16 values (total, C)) of an EOB file, in any
    of its layouts: ``coef_idx`` with ``coef_val`` (format v1, interleaved) or ``coef_zz`` (uint16
    zigzag, planar (C, total)); or ``coef_map``, ``coef_delta`` and ``coef_dz`` (position-major, see
    :func:`slfcl.coding.pack_coefficients`), whose bit-planes must agree with ``count``."""
    from . import coding
    total = int(np.sum(count, dtype=np.int64))
    if "coef_map" in sections:
        extra = [k for k in ("coef_idx", "coef_val", "coef_zz") if k in sections]
        if extra:
            raise FormatError(f"section 'coef_map' together with {extra}: a file holds one coefficient layout")
        nv = len(count)
        bitmap = section(sections, "coef_map", np.uint8, (mm, (nv + 7) // 8))
        if nv % 8 and np.any(bitmap[:, -1] & np.uint8((1 << (8 - nv % 8)) - 1)):
            raise FormatError(f"section 'coef_map' has bits set past the {nv} valid texels")
        pos, texel = coding.map_positions(bitmap, exemplar)
        got = np.bincount(texel, minlength=nv)
        bad = np.flatnonzero(got != count)
        if bad.size:
            i = int(bad[0])
            raise FormatError(f"section 'coef_map' holds {int(got[i])} coefficients of valid texel {i}, "
                              f"section 'count' {int(count[i])}")
        flags = section(sections, "coef_delta", np.uint8, (c, mm))
        if np.any(flags > 1):
            raise FormatError("section 'coef_delta' holds a value other than 0 and 1")
        dz = section(sections, "coef_dz", np.uint16, (c, total))
        return coding.unpack_values(pos, texel, flags, dz, exemplar)
    for k in ("coef_dz", "coef_delta"):
        if k in sections:
            raise FormatError(f"section {k!r} without 'coef_map'")
    idx = section(sections, "coef_idx", np.uint16, (total,))
    if "coef_zz" in sections:
        if "coef_val" in sections:
            raise FormatError("sections 'coef_val' and 'coef_zz' both present")
        return idx, coding.unzigzag(section(sections, "coef_zz", np.uint16, (c, total))).T
    return idx, section(sections, "coef_val", np.int16, (total, c))


WEIGHTS = ("none", "tonemap")


def tonemap_weight(H: np.ndarray) -> np.ndarray:
    """Per HRDF, how much a unit of radiance error shows in a tone-mapped image
    (:func:`slfcl.metrics.tonemap`, sRGB of clip(x, 0, 1)): the squared slope of the sRGB curve at
    the HRDF's mean value (clamped to [0.0031308, 1], the curve's linear toe and its clip), so an
    error in a dark texel, which sRGB brightens, weighs more than the same error in a bright one."""
    x = np.clip(np.asarray(H, np.float64).mean(axis=(1, 2, 3)), 0.0031308, 1.0)
    return (1.055 / 2.4 * x ** (1.0 / 2.4 - 1.0)) ** 2
