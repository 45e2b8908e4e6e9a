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


def unblock(Z, P):
    """Twin of ``blocks.cl``: (n * b^2, D) float64, Y[k, p] = sum_q P[p, q] Z[k, q] per block k."""
    P = np.asarray(P, np.float64)
    bb = len(P)
    Z = np.asarray(Z, np.float64).reshape(-1, bb, np.shape(Z)[-1])
    out = np.zeros_like(Z)
    for k in range(len(Z)):
        for p in range(bb):
            for q in range(bb):
                out[k, p] += P[p, q] * Z[k, q]
    return out.reshape(-1, Z.shape[-1])


# Shading (shade.cl) ------------------------------------------------------------------------

def list_pixels(obj, stride=1):
    """Twin of pixels.cl's list_pixels: the numbers y * W + x of the object pixels (obj >= 0) of
    the (H, W) slots ``obj`` on every stride-th row and column, ascending (the kernel's list holds
    the same numbers in an order of its own)."""
    obj = np.asarray(obj)
    ys, xs = np.nonzero(obj[::stride, ::stride] >= 0)
    return ys * stride * obj.shape[1] + xs * stride


def footprint(objects, atlas, obj, uv):
    """Twin of footprint.cl's texel_k over k = 0..3: (P, 4) texel records (-1 unused) and weights summing to 1
    over the valid texels of each pixel's 2 x 2 neighbourhood (zero where none is valid)."""
    objects = np.asarray(objects)
    P = len(obj)
    tex = np.full((P, 4), -1, np.int64)
    w = np.zeros((P, 4))
    fg = obj >= 0
    ob = objects[np.where(fg, obj, 0)]
    rows, cols, base = ob[:, 0], ob[:, 1], ob[:, 2]
    tx = uv[:, 0].astype(np.float64) * cols - 0.5
    ty = uv[:, 1].astype(np.float64) * rows - 0.5
    x0, y0 = np.floor(tx), np.floor(ty)
    fx, fy = tx - x0, ty - y0
    for k in range(4):
        dx, dy = k & 1, k >> 1
        x, y = x0.astype(np.int64) + dx, y0.astype(np.int64) + dy
        wk = (fx if dx else 1 - fx) * (fy if dy else 1 - fy)
        ok = fg & (wk > 0) & (x >= 0) & (y >= 0) & (x < cols) & (y < rows)
        rec = np.full(P, -1, np.int64)
        rec[ok] = atlas[(base + y * cols + x)[ok]]
        ok &= rec >= 0
        tex[ok, k] = rec[ok]
        w[ok, k] = wk[ok]
    s = w.sum(axis=1, keepdims=True)
    return tex, np.divide(w, s, out=np.zeros_like(w), where=s > 0)


def direction_cells(d, m1, m2):
    """Twin of footprint.cl's direction_cells: clamped cell indices (i0, i1, j0, j1) and fractions."""
    from .hemisphere import hemisphere_to_square
    sq = hemisphere_to_square(np.asarray(d, np.float64))
    a, b = sq[:, 0] * m1 - 0.5, sq[:, 1] * m2 - 0.5
    i, j = np.floor(a), np.floor(b)
    fa, fb = a - i, b - j
    i, j = i.astype(np.int64), j.astype(np.int64)
    return (np.clip(i, 0, m1 - 1), np.clip(i + 1, 0, m1 - 1), np.clip(j, 0, m2 - 1), np.clip(j + 1, 0, m2 - 1)), fa, fb


def shade_eob(obj, uv, view_dir, objects, atlas, shape, records, coefs, U, V, transfer=None, cap=None, segments=None):
    """Twin of shade.cl's shade_eob: (P, C) radiance. records (n, 4): exemplar, first, count, -;
    coefs (total, 4): values, then the index r | c << 16 as the bits of the last lane; transfer
    (n_objects, 4): 1/g, e^g, e, g per object (None: linear). A linear texel interpolates U and V
    rows (separable); a texel with g < 1 takes its coded value y at the four direction cells back
    to radiance, then interpolates (the bilinear interpolation of the decoded HRDF). ``cap``: only
    the first min(count, cap) coefficients of each texel (the level of detail). With ``segments``
    (eob_shade.cl's SEGMENTS: records (first segment, segments, -, -); segments (exemplar, first,
    count, weight bits)) a texel's y is the weighted sum of its segments', each capped alike."""
    from .transfer import inverse
    m1, m2, C = shape
    obj = np.asarray(obj)
    U = np.asarray(U, np.float64)
    V = np.asarray(V, np.float64)
    coefs = np.ascontiguousarray(coefs, np.float32)
    val = coefs[:, :C].astype(np.float64)
    rc = coefs[:, 3].view(np.uint32).astype(np.int64)
    rows, cols = rc & 0xFFFF, rc >> 16
    t = None if transfer is None else np.asarray(transfer, np.float64)
    out = np.zeros((len(obj), C))
    tex, w = footprint(objects, atlas, obj, uv)
    (i0, i1, j0, j1), fa, fb = direction_cells(view_dir, m1, m2)
    for k in range(4):
        live = np.flatnonzero(tex[:, k] >= 0)
        rec = np.asarray(records)[tex[live, k]]
        if segments is None:            # one segment per texel, weight 1
            at, a, first, count, ws = np.arange(live.size), rec[:, 0], rec[:, 1], rec[:, 2], np.ones(live.size)
        else:
            seg = np.ascontiguousarray(segments, np.int32)
            at = np.repeat(np.arange(live.size), rec[:, 1])
            si = np.repeat(rec[:, 0] - np.cumsum(rec[:, 1]) + rec[:, 1], rec[:, 1]) + np.arange(at.size)
            a, first, count = seg[si, 0], seg[si, 1], seg[si, 2]
            ws = seg[si, 3].view(np.float32).astype(np.float64)
        if cap is not None:
            count = np.minimum(count, cap)
        y = np.zeros((live.size, 4, C))          # coded value at cells (i0 j0), (i0 j1), (i1 j0), (i1 j1)
        for n in range(int(count.max()) if count.size else 0):
            m = n < count
            px, aa, ct = live[at[m]], a[m], first[m] + n
            r, c = rows[ct], cols[ct]
            for q, (ii, jj) in enumerate(((i0, j0), (i0, j1), (i1, j0), (i1, j1))):
                np.add.at(y[:, q], at[m], (ws[m] * U[aa, ii[px], r] * V[aa, jj[px], c])[:, None] * val[ct])
        g = np.ones(live.size) if t is None else np.float32(t[obj[live], 3]).astype(np.float64)
        curved = g != 1.0
        for o in np.unique(obj[live][curved]):
            sel = curved & (obj[live] == o)
            y[sel] = inverse(y[sel], 1.0 / float(np.float32(t[o, 0])), float(t[o, 2]))   # g from 1/g, as the kernel
        A, B = fa[live][:, None], fb[live][:, None]
        h = (1 - A) * ((1 - B) * y[:, 0] + B * y[:, 1]) + A * ((1 - B) * y[:, 2] + B * y[:, 3])
        out[live] += w[live, k][:, None] * h
    out[obj < 0] = 0
    return np.maximum(out, 0.0)


def shade_raw(obj, uv, view_dir, objects, atlas, shape, radiance):
    """Twin of shade.cl's shade_raw: the same interpolation on uncompressed HRDFs, each texel's
    channels as planes (n, C, m1, m2), as the shader reads them."""
    obj = np.asarray(obj)
    m1, m2, C = shape
    R = np.asarray(radiance, np.float64).reshape(-1, C, m1, m2).transpose(0, 2, 3, 1)
    out = np.zeros((len(obj), C))
    tex, w = footprint(objects, atlas, obj, uv)
    (i0, i1, j0, j1), fa, fb = direction_cells(view_dir, m1, m2)
    for k in range(4):
        live = np.flatnonzero(tex[:, k] >= 0)
        t = tex[live, k]
        a, b = fa[live][:, None], fb[live][:, None]
        h = ((1 - a) * (1 - b) * R[t, i0[live], j0[live]] + (1 - a) * b * R[t, i0[live], j1[live]]
             + a * (1 - b) * R[t, i1[live], j0[live]] + a * b * R[t, i1[live], j1[live]])
        out[live] += w[live, k][:, None] * h
    out[obj < 0] = 0
    return np.maximum(out, 0.0)
