"""Neighbours of a texel on the atlas, and what they tell of its signal.

Neighbouring texels see nearly the same light, so a coefficient's signal energy is better estimated
from the texel's neighbourhood than from the texel alone, whose own energy holds its noise: the
Wiener gain of a kept value (:func:`slfcl.eob.coder.wiener`) divides by the pooled estimate. The
neighbours are those of a chunk of texels (the encoder's unit of work), so a texel at a chunk's
edge pools fewer of them.
"""
from __future__ import annotations

import numpy as np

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
