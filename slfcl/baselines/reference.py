"""Float64 numpy twins of the baselines' decode kernels. Tests compare each kernel with its twin;
nothing in the data path calls these. The SH twin evaluates the basis with scipy's complex
``sph_harm_y`` (an implementation independent of the recurrence in sh.cl and sh.py). ``ksvd_plan``
is the first form of K-SVD's rate-distortion planner, the twin of the faster one the encoder runs."""
from __future__ import annotations

import numpy as np

from ..hemisphere import directions
from ..reference import direction_cells, footprint


def _f(a):
    return np.asarray(a, np.float64)


def cpca_decode(mean, mean_exp, comp, comp_off, cluster, weight, w_off, w_exp, m1, m2, nc):
    n = len(cluster)
    out = np.zeros((n, m1 * m2 * nc))
    for i in range(n):
        k = int(cluster[i])
        P = _f(comp[comp_off[k]:comp_off[k + 1]])
        w = _f(weight[w_off[i]:w_off[i + 1]])
        out[i] = np.ldexp(_f(mean[k]), int(mean_exp[k])) + np.ldexp(w @ P, int(w_exp[i]))
    return out.reshape(n, m1, m2, nc)


def ksvd_decode(dictionary, offset, atom, value, expo, m1, m2, nc):
    n = len(offset) - 1
    out = np.zeros((n, m1 * m2 * nc))
    for i in range(n):
        t = slice(int(offset[i]), int(offset[i + 1]))
        out[i] = np.ldexp(_f(value[t]) @ _f(dictionary)[np.asarray(atom[t], np.int64)], int(expo[i]))
    return out.reshape(n, m1, m2, nc)


def real_sh(w: np.ndarray, L: int) -> np.ndarray:
    """(..., (L+1)^2) real SH (no Condon-Shortley phase, j = l*l + l + m) of unit directions (..., 3)."""
    from scipy.special import sph_harm_y
    w = _f(w)
    theta = np.arccos(np.clip(w[..., 2], -1, 1))
    phi = np.arctan2(w[..., 1], w[..., 0])
    out = np.zeros(w.shape[:-1] + ((L + 1) ** 2,))
    for l in range(L + 1):
        for m in range(l + 1):
            y = sph_harm_y(l, m, theta, phi)          # includes the (-1)^m phase: cancel it
            if m == 0:
                out[..., l * l + l] = y.real
            else:
                s = np.sqrt(2.0) * (-1.0) ** m
                out[..., l * l + l + m] = s * y.real
                out[..., l * l + l - m] = s * y.imag
    return out


def sh_decode(order, coef, expo, m1, m2):
    order = np.asarray(order, np.int64)
    n = order.size
    nc = np.asarray(coef).shape[1]
    B = real_sh(directions(m1, m2).reshape(-1, 3), int(order.max()) if n else 0)
    offset = np.concatenate([[0], np.cumsum((order + 1) ** 2)])
    out = np.zeros((n, m1 * m2, nc))
    for i in range(n):
        nb = (order[i] + 1) ** 2
        out[i] = np.ldexp(B[:, :nb] @ _f(coef[offset[i]:offset[i + 1]]), int(expo[i]))
    return out.reshape(n, m1, m2, nc)


def shade_cpca(obj, uv, view_dir, objects, atlas, shape, records, weights, means, comps):
    """Twin of cpca_shade.cl's shade_cpca: (P, C) radiance. records (n, 4): cluster, first
    weight, q, first component row; means (K, m1 * m2 * C) and comps (R, m1 * m2 * C) in real units.
    The HRDF of each footprint texel at the four direction cells, clamped at 0 there (as the
    decoder clamps), then bilinear between the cells and over the texels (slfcl.reference)."""
    obj = np.asarray(obj)
    records = np.asarray(records, np.int64)
    m1, m2, nc = shape
    wts = _f(weights)
    mu = _f(means).reshape(-1, m1, m2, nc)
    C = _f(comps).reshape(-1, m1, m2, nc)
    out = np.zeros((len(obj), nc))
    tex, w = footprint(objects, atlas, obj, uv)
    (i0, i1, j0, j1), fa, fb = direction_cells(view_dir, m1, m2)
    for k in range(4):
        live = np.flatnonzero(tex[:, k] >= 0)
        rec = records[tex[live, k]]
        a, b = fa[live][:, None], fb[live][:, None]
        h = np.zeros((live.size, nc))
        for i, j, cw in ((i0, j0, (1 - a) * (1 - b)), (i0, j1, (1 - a) * b), (i1, j0, a * (1 - b)), (i1, j1, a * b)):
            ii, jj = i[live], j[live]
            cell = mu[rec[:, 0], ii, jj]
            for t in range(int(rec[:, 2].max()) if live.size else 0):
                m = t < rec[:, 2]
                cell[m] += wts[rec[m, 1] + t][:, None] * C[rec[m, 3] + t, ii[m], jj[m]]
            h += cw * np.maximum(cell, 0.0)
        out[live] += w[live, k][:, None] * h
    out[obj < 0] = 0
    return np.maximum(out, 0.0)


def ksvd_plan(R, order, A, D, step, prune=True, kappa=0.0, step_noise=None):
    """K-SVD's rate-distortion plan at ``step`` as first written (two table lookups per value,
    everything recomputed per step): the twin of :class:`slfcl.baselines.ksvd.Planner`.
    -> (modelled bits, modelled error, kept path steps (n, T), kept atoms (A,))."""
    from .quant import LAMBDA_PER_BIT, gauss_bits, gauss_noise, label_bits
    n, T1 = R.shape
    T = T1 - 1
    g = np.maximum(R[:, :-1] - R[:, 1:], 0.0)
    idx_bits = float(np.log2(max(A, 2)))
    valid = order >= 0
    if step_noise is not None and kappa > 0:
        valid &= np.cumprod(g > kappa * step_noise, axis=1).astype(bool)
    lam = LAMBDA_PER_BIT * step * step
    r = np.sqrt(g) / step
    b = np.where(valid, idx_bits + gauss_bits(r), np.inf)
    e = g * gauss_noise(r)
    J = np.concatenate([R[:, :1], R[:, 1:] + np.cumsum(e + lam * b, axis=1)], axis=1)
    stop = np.argmin(J, axis=1)
    take = np.arange(T)[None, :] < stop[:, None]
    a = order[take]
    U = np.bincount(a, weights=g[take], minlength=A)
    cgain = np.bincount(a, weights=(g - e - lam * np.where(valid, b, 0))[take], minlength=A)
    ra = np.sqrt(U / D) / step
    abits = D * gauss_bits(ra) + 32.0
    anoise = U * gauss_noise(ra)
    keep = (U > 0) & ((cgain - anoise > lam * abits) | (not prune))
    if step_noise is not None and kappa > 0:
        keep &= U > kappa * np.bincount(a, weights=step_noise[take], minlength=A)
    kt = take & keep[np.where(valid, order, 0)]
    counts = kt.sum(axis=1)
    bits = float(np.sum(np.where(kt, b, 0.0)) + np.sum(abits[keep]) + label_bits(counts, T + 1))
    err = float(np.sum(R[np.arange(n), stop]) + np.sum(np.where(take & ~kt, g, 0.0))
                + np.sum(np.where(kt, e, 0.0)) + np.sum(anoise[keep]))
    return bits, err, kt, keep
