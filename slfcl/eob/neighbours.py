"""Neighbours of a texel on the atlas, and what they tell of its signal.

Neighbouring texels see nearly the same light, so a coefficient is better estimated from the
texel's neighbourhood than from the texel alone, whose own value holds its noise: a kept value
moves towards its neighbours' mean as far as they agree (:func:`local_mean`,
:func:`slfcl.eob.coder.local_wiener`), or, with ``LOCAL_MEAN`` off, its Wiener gain divides by the
neighbours' pooled signal energy (:func:`pooled`, :func:`slfcl.eob.coder.wiener`). The
neighbours are those of a chunk of texels (the encoder's unit of work), so a texel at a chunk's
edge pools fewer of them.
"""
from __future__ import annotations

import numpy as np

from .. import noise as noise_mod
from . import rd


def atlas_neighbours(texels, labels, radius: int) -> np.ndarray:
    """(n, (2 radius + 1)^2) int64: per HRDF of the chunk, the HRDFs of the chunk at atlas offsets
    (dr, dc), |dr|, |dc| <= radius, of its own cluster, -1 where there is none (offset (0, 0),
    column (2 radius + 1)^2 // 2, is the HRDF itself). Charts that touch in the atlas but not on
    the surface hold other shapes, which K-means puts in other clusters."""
    t = np.asarray(texels, np.int64).reshape(-1, 2)
    labels = np.asarray(labels, np.int64)
    n, r = len(t), int(radius)
    if n == 0:
        return np.zeros((0, (2 * r + 1) ** 2), np.int64)
    rows, cols = t[:, 0] - t[:, 0].min() + r, t[:, 1] - t[:, 1].min() + r
    width = int(cols.max()) + r + 1
    key = rows * width + cols
    order = np.argsort(key, kind="stable")
    sk = key[order]
    out = []
    for dr in range(-r, r + 1):
        for dc in range(-r, r + 1):
            k = (rows + dr) * width + cols + dc
            at = np.minimum(np.searchsorted(sk, k), n - 1)
            j = order[at]
            out.append(np.where((sk[at] == k) & (labels[j] == labels), j, -1))
    return np.stack(out, axis=1)


def pooled(cand, neighbours, U, V, cluster_exemplars, halo=None) -> np.ndarray:
    """(P, mm) float32: per pair of ``cand`` (HRDF i, its cluster's k-th exemplar; candidates kept
    with their ``signal``), max(mean_j signal_jk, 0) over i's neighbours j (:func:`atlas_neighbours`:
    i among them, all of its cluster, so j's k-th pair codes with the same exemplar), indices past
    the chunk's HRDFs naming the ``halo`` (its HRDFs, labels and noise: the neighbours outside the
    chunk, projected here). Black neighbours have no pairs and are left out."""
    n, P = len(neighbours), cand.pair_hrdf.size
    ph, signal = cand.pair_hrdf, cand.signal
    if halo is not None and len(halo[0]):
        Hh, lh, noise = halo
        mm = signal.shape[1]
        hp, he, _ = rd.pairs(lh, np.sum(np.asarray(Hh, np.float64) ** 2, axis=(1, 2, 3)), cluster_exemplars)
        extra = np.empty((hp.size, mm), np.float32)
        step = max(1, rd.CHUNK_BYTES // (mm * Hh.shape[3] * 8 * 3))
        for s in range(0, hp.size, step):
            sl = slice(s, s + step)
            S = rd._project(Hh, U, V, hp[sl], he[sl])
            extra[sl] = np.sum(S * S, axis=2) - rd._noise_energy(noise, U, V, hp[sl], he[sl], mm)
        ph, signal = np.concatenate([ph, n + hp]), np.concatenate([signal, extra])
    first = np.full(n + (0 if halo is None else len(halo[0])), -1, np.int64)
    first[ph[::-1]] = np.arange(ph.size)[::-1]
    own = ph[:P]
    k = np.arange(P) - first[own]
    total, seen = np.zeros((P, signal.shape[1])), np.zeros(P)
    for q in range(neighbours.shape[1]):
        j = neighbours[own, q]
        ok = np.flatnonzero(j >= 0)
        ok = ok[first[j[ok]] >= 0]
        total[ok] += signal[first[j[ok]] + k[ok]]
        seen[ok] += 1
    return np.maximum(total / seen[:, None], 0.0).astype(np.float32)


# local_mean's neighbours: with LOCAL_NEAR > 0 those of the window whose HRDF lies within LOCAL_NEAR
# of the texel's in units of their noise (near: about 1 for the same light); 0 (the default): the
# whole window. At 5 the teapots' SLFs come nearer the converged capture (up to +0.96 dB) but their
# images do not: what moves is the bright part, which an image clips (docs/eob.md).
LOCAL_NEAR = 0.0


def near(table, H, noise, limit: float) -> np.ndarray:
    """``table`` (a window of neighbours per HRDF, the HRDF itself at the centre column) with -1
    for the neighbours j whose HRDF lies further from the texel's than ``limit`` in units of their
    noise, |H_i - H_j|^2 / (N_i + N_j) (N: the HRDF's noise energy; about 1 where both hold the same
    light). A texel far from every neighbour keeps them all: it is the one that is off (a firefly
    larger than its variance says), and the local mean's spread still tells an edge."""
    table = np.asarray(table, np.int64)
    Q = table.shape[1]
    Ntot = noise_mod.spec_energy(noise)
    Hf = np.asarray(H, np.float64).reshape(len(H), -1)
    far = np.zeros(table.shape, bool)
    for q in range(Q):
        if q == Q // 2:
            continue
        ok = np.flatnonzero(table[:, q] >= 0)
        j = table[ok, q]
        d = np.sum((Hf[ok] - Hf[j]) ** 2, axis=1) / np.maximum(Ntot[ok] + Ntot[j], NOISE_TINY)
        far[ok[d > limit], q] = True
    others = np.sum(table >= 0, axis=1) - 1
    drop = far & (np.sum(far, axis=1) < others)[:, None]
    return np.where(drop, -1, table)


# local_mean's weights: "median" 1 / max(N_j, the median N of the neighbourhood); "noise" 1 / N_j;
# "none" equal (docs/eob.md has all three measured).
LOCAL_WEIGHT = "median"
NOISE_TINY = 1e-30     # a noise energy counted as at least this, so that weights 1/N stay finite


def local_mean(c, U, V, H, noise, neighbours, mm: int):
    """What its atlas neighbours say of each kept coefficient of codes ``c`` (the unshrunk
    projections): the neighbours j of :func:`atlas_neighbours` (the texel among them), each
    projected on the texel's own exemplar, S_j with noise energy N_j (``H`` and ``noise``: the
    chunk's HRDFs and, past them, the halo's). Weights w_j = 1 / max(N_j, the neighbourhood's
    median N): a neighbour with a firefly counts less, while noise that grows with the signal
    does not pull the mean towards the darker neighbours. Returns over the kept rows K:

      mu (K, C)   the weighted mean sum w S / W, shrunk towards zero by its own Wiener gain
                  (its noise: n = sum w^2 N / W^2)
      D (K,)      the signal by which the neighbours differ: their weighted spread about the
                  mean less what noise spreads them, max(sum w |S - mu|^2 / W - (sum w N / W - n), 0)
      seen (K,)   how many neighbours there were (1: the texel alone)
      N (K,)      the texel's own noise energy (the centre of the neighbourhood)
    """
    count = c.count
    K, C = c.val.shape
    mu, D, seen, own = np.zeros((K, C)), np.zeros(K), np.zeros(K), np.zeros(K)
    live = np.flatnonzero(count > 0)
    Q = neighbours.shape[1]
    step = max(1, rd.CHUNK_BYTES // (mm * C * 8 * Q))
    for s in range(0, live.size, step):
        hs = live[s:s + step]
        owner = np.repeat(np.arange(len(hs)), count[hs])
        rows = slice(c.offset[hs[0]], c.offset[hs[-1] + 1])    # the HRDFs between keep nothing
        pos = c.idx[rows].astype(np.int64)
        ex = c.exemplar[hs]
        vals, Ns = np.zeros((Q, len(pos), C)), np.full((Q, len(pos)), np.nan)
        for q in range(Q):
            j = neighbours[hs, q]
            ok = np.flatnonzero(j >= 0)
            if ok.size == 0:
                continue
            S = rd._project(H, U, V, j[ok], ex[ok])                            # (ok, mm, C)
            N = rd._noise_energy(noise, U, V, j[ok], ex[ok], mm)
            at = np.full(len(hs), -1, np.int64)
            at[ok] = np.arange(ok.size)
            k = at[owner]
            has = k >= 0
            vals[q, has] = S[k[has], pos[has]]
            Ns[q, has] = N[k[has], pos[has]]
        present = ~np.isnan(Ns)
        cnt = present.sum(axis=0).astype(np.float64)
        med = np.nanmedian(Ns, axis=0) if len(pos) else np.zeros(0)   # every row has itself
        Ns = np.nan_to_num(Ns)
        if LOCAL_WEIGHT == "median":
            Nw = np.maximum(Ns, med)
        else:
            Nw = Ns if LOCAL_WEIGHT == "noise" else np.ones_like(Ns)
        w = np.where(present, 1.0 / np.maximum(Nw, NOISE_TINY), 0.0)
        W = w.sum(axis=0)
        tot = np.einsum("qk,qkc->kc", w, vals)
        tot2 = np.einsum("qk,qk->k", w, np.sum(vals * vals, axis=2))
        # The noise in the weighted spread: sum_j w_j N_j / W less the mean's, sum w_j^2 N_j / W^2.
        wn = np.einsum("qk,qk->k", w, Ns)
        wn2 = np.einsum("qk,qk->k", w * w, Ns)
        Ws = np.maximum(W, NOISE_TINY)
        m = tot / Ws[:, None]
        n_mean = wn2 / Ws ** 2
        spread = tot2 / Ws - np.sum(m * m, axis=1)
        d = np.maximum(spread - (wn / Ws - n_mean), 0.0)
        g_mean = noise_mod.wiener_gain(np.sum(m * m, axis=1), n_mean)
        mu[rows], D[rows], seen[rows], own[rows] = m * g_mean[:, None], d, cnt, Ns[Q // 2]
    return mu, D, seen, own
