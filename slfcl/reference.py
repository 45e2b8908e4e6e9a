"""Float64 numpy twins of the OpenCL kernels. Tests compare every kernel with its twin here;
nothing in the data path calls these (they are slow by design: clear, not fast)."""
from __future__ import annotations

import numpy as np


def select(energy: np.ndarray, budget: float, kmax: int) -> np.ndarray:
    """Indices (increasing) of the kept coefficients: the fewest largest ``energy`` values whose
    dropped sum is <= ``budget``, at most ``kmax``; ties broken by lowest index first."""
    e = np.asarray(energy, dtype=np.float64)
    order = np.lexsort((np.arange(e.size), -e))          # descending energy, then index
    tail = np.concatenate([np.cumsum(e[order][::-1])[::-1], [0.0]])  # tail[k]: dropped if k kept
    k = int(np.argmax(tail <= budget))                    # first k that fits (tail[-1] = 0 fits)
    if budget <= 0:
        k = int(np.count_nonzero(e))                      # only exact zeros may be dropped
    k = min(k, kmax)
    return np.sort(order[:k])


def project(hrdf, U, V, pair_hrdf, pair_exemplar, thr2, kmax):
    """Twin of ``project.cl`` in real (unscaled) units.

    Returns (residual (P,), count (P,), idx list of (k,) arrays, val list of (k, C) arrays):
    S = U_a^T H V_a per channel, channel-summed energies, selection as in :func:`select`,
    residual = sum of the dropped energies."""
    H = np.asarray(hrdf, np.float64)
    n, m1, m2, nc = H.shape
    res, cnt, idxs, vals = [], [], [], []
    for h, a in zip(np.asarray(pair_hrdf), np.asarray(pair_exemplar)):
        S = np.einsum("ip,ijc,jq->pqc", np.asarray(U[a], np.float64), H[h], np.asarray(V[a], np.float64))
        S = S.reshape(m1 * m2, nc)
        e = np.sum(S * S, axis=1)
        keep = select(e, float(thr2[h]), kmax)
        dropped = np.ones(e.size, bool)
        dropped[keep] = False
        res.append(e[dropped].sum())
        cnt.append(keep.size)
        idxs.append(keep)
        vals.append(S[keep])
    return np.array(res), np.array(cnt), idxs, vals


def reconstruct(U, V, exemplar, offset, coef_idx, coef_val, m1, m2):
    """Twin of ``reconstruct.cl``: (n, m1, m2, C) float64 decode of sparse codes."""
    n = len(exemplar)
    nc = np.asarray(coef_val).shape[1]
    out = np.zeros((n, m1, m2, nc))
    for h in range(n):
        a = exemplar[h]
        for t in range(offset[h], offset[h + 1]):
            r, c = divmod(int(coef_idx[t]), m2)
            out[h] += np.asarray(U[a][:, r], np.float64)[:, None, None] \
                * np.asarray(V[a][:, c], np.float64)[None, :, None] * np.asarray(coef_val[t], np.float64)
    return out
