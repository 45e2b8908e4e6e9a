"""Host side of the OpenCL kernels: argument packing, batching, scaling back to real units.

Each function here has a float64 twin of the same name in :mod:`slfcl.reference`.
"""
from __future__ import annotations

import numpy as np

from . import cl
from .cl import get_runtime


def hrdf_shift(hrdf: np.ndarray) -> np.ndarray:
    """Per HRDF, the power-of-two exponent that brings max|H| into [0.5, 1): exact scaling that
    keeps the energies of radiance from 1e-40 to 1e38 inside float32's range."""
    m = np.abs(hrdf.reshape(len(hrdf), -1)).max(axis=1).astype(np.float64) if hrdf.size else np.zeros(0)
    _, e = np.frexp(m)
    return np.where(m > 0, -e, 0).astype(np.int32)


def defines(m1, m2, nc, **extra) -> dict:
    """The compile-time constants of an HRDF shape (and ``extra`` ones), as programs take them."""
    d = {"M1": int(m1), "M2": int(m2), "NC": int(nc)}
    d.update({k: int(v) for k, v in extra.items()})
    return d


def project(hrdf, U, V, pair_hrdf, pair_exemplar, thr2=None, kmax=None, coeffs=False, runtime=None, profile=None):
    """For each pair p, S = U_a^T H_h V_a (a = pair_exemplar[p], h = pair_hrdf[p]); keep the fewest
    largest coefficients (channel-summed energy) whose dropped energy is <= thr2[h] (default 0),
    at most ``kmax`` (default all).

    Returns ``(residual, count)``: dropped energy (float64, real units) and kept count per pair;
    with ``coeffs=True`` also ``idx`` (P, kmax) uint16 (r * m2 + c, increasing, valid up to count)
    and ``val`` (P, kmax, C) float64. ``profile``, a dict, gets the kernels' own seconds added
    under "kernel_s" (OpenCL profiling events).
    """
    rt = get_runtime(runtime)
    hrdf = np.ascontiguousarray(hrdf, dtype=np.float32)
    n, m1, m2, nc = hrdf.shape
    mm = m1 * m2
    kmax = mm if kmax is None else int(kmax)
    if not 0 <= kmax <= mm:
        raise ValueError(f"kmax = {kmax} must lie in [0, m1*m2 = {mm}]")
    pair_hrdf = np.asarray(pair_hrdf, np.int64)
    pair_exemplar = np.asarray(pair_exemplar, np.int64)
    P = pair_hrdf.size
    shift = hrdf_shift(hrdf)
    scale2 = np.ldexp(1.0, 2 * shift.astype(np.int64))          # energy factor of the scaling
    thr2 = np.zeros(n) if thr2 is None else np.broadcast_to(np.asarray(thr2, np.float64), (n,))
    thr2_s = np.minimum(thr2 * scale2, np.finfo(np.float32).max).astype(np.float32)

    residual = np.empty(P)
    count = np.empty(P, np.int32)
    if coeffs:
        idx = np.zeros((P, kmax), np.uint16)
        val = np.zeros((P, kmax, nc))
    if P == 0:
        return (residual, count, idx, val) if coeffs else (residual, count)

    kern = rt.kernel(("project.cl",), "project",
                     defines(m1, m2, nc, KW=vector_width(mm), **({"WRITE_COEFFS": 1} if coeffs else {})))
    d_U = rt.to_device(np.asarray(U, np.float32))
    d_V = rt.to_device(np.asarray(V, np.float32))
    order = np.argsort(pair_hrdf, kind="stable")
    per_pair = mm * nc * 4 + (kmax * (2 + 4 * nc) if coeffs else 0) + 16
    step = max(1, min(P, cl.MAX_BATCH_BYTES // per_pair, 1 << 20))
    for s in range(0, P, step):
        sel = order[s:s + step]
        ph = pair_hrdf[sel]
        lo, hi = int(ph.min()), int(ph.max()) + 1
        npair = sel.size
        d_res = rt.empty(npair * 4)
        d_cnt = rt.empty(npair * 4)
        args = [rt.to_device(hrdf[lo:hi]), rt.to_device(shift[lo:hi]), d_U, d_V,
                rt.to_device((ph - lo).astype(np.int32)), rt.to_device(pair_exemplar[sel].astype(np.int32)),
                rt.to_device(thr2_s[lo:hi]), np.int32(kmax), np.int32(npair), d_res, d_cnt]
        if coeffs:
            d_idx = rt.empty(npair * kmax * 2)
            d_val = rt.empty(npair * kmax * nc * 4)
            args += [d_idx, d_val]
        rt.launch(kern, npair, *args, preferred=16, profile=profile)
        res_s = rt.to_host(d_res, npair, np.float32)
        residual[sel] = res_s / scale2[ph]
        c = rt.to_host(d_cnt, npair, np.int32)
        count[sel] = c
        if coeffs:
            # Slots past each pair's count are not written by the kernel: make them zero.
            past = np.arange(kmax)[None, :] >= c[:, None]
            i = rt.to_host(d_idx, (npair, kmax), np.uint16)
            v = rt.to_host(d_val, (npair, kmax, nc), np.float32)
            i[past] = 0
            v[past] = 0.0
            idx[sel] = i
            val[sel] = np.ldexp(v.astype(np.float64), -shift[ph].astype(np.int64)[:, None, None])
    return (residual, count, idx, val) if coeffs else (residual, count)


def reconstruct(U, V, exemplar, offset, coef_idx, coef_val, m1, m2, runtime=None, profile=None):
    """Decode n HRDFs from sparse codes: H = sum_t U_a[:, r_t] s_t V_a[:, c_t]^T, (n, m1, m2, C)
    float32. ``offset`` (n + 1,) delimits each HRDF's coefficients in ``coef_idx``/``coef_val``."""
    rt = get_runtime(runtime)
    exemplar = np.asarray(exemplar, np.int64)
    offset = np.asarray(offset, np.int64)
    coef_val = np.asarray(coef_val, np.float32)
    nc = coef_val.shape[1]
    d_U = rt.to_device(np.asarray(U, np.float32))
    d_V = rt.to_device(np.asarray(V, np.float32).transpose(0, 2, 1))   # the kernel reads V^T

    def batch(s, e):
        a, b = int(offset[s]), int(offset[e])
        ex = np.where(offset[s + 1:e + 1] > offset[s:e], exemplar[s:e], 0)  # empty codes: any exemplar
        return (d_U, d_V, rt.to_device(ex.astype(np.int32)), rt.to_device((offset[s:e + 1] - a).astype(np.int32)),
                rt.to_device(np.asarray(coef_idx[a:b], np.uint16)), rt.to_device(coef_val[a:b]))
    # 256 work-items (16 HRDFs of 16 rows) per group: a row is little work, and PoCL pays per
    # group (docs/MEASUREMENTS.md).
    return rt.launch_batched((("reconstruct.cl",), "reconstruct", defines(m1, m2, nc, VW=vector_width(m2))),
                             exemplar.size, (m1, m2, nc), np.float32, batch, work_items=m1, preferred=256,
                             profile=profile)


def unblock(Z, P, runtime=None, profile=None):
    """The texels of blocks from their bands: Y[k, p] = sum_q P[p, q] Z[k, q] for ``Z`` (n * b^2, D)
    (block k's band q in row k b^2 + q) and ``P`` (b^2, b^2); (n * b^2, D) float32 in the same order."""
    rt = get_runtime(runtime)
    P = np.ascontiguousarray(P, np.float32)
    bb = P.shape[0]
    Z = np.ascontiguousarray(Z, np.float32).reshape(-1, bb, np.asarray(Z).shape[-1])
    n, _, d = Z.shape
    d_P = rt.to_device(P)
    out = rt.launch_batched((("blocks.cl",), "unblock", {"BB": bb, "D": d}), n, (bb, d), np.float32,
                            lambda s, e: (d_P, rt.to_device(Z[s:e])), work_items=d, profile=profile)
    return out.reshape(n * bb, d)


LIST_RUN = 64      # pixels.cl: the pixels of a row one work-item lists (one atomic a run)


def enqueue_list_pixels(rt, pix_object, shape, stride, count, out):
    """Enqueue pixels.cl's list_pixels: the object pixels of the (H, W) = ``shape`` slots in the
    device buffer ``pix_object`` on every ``stride``-th row and column, their numbers into ``out``,
    ``count`` (one int, zeroed by the caller) counting them -> the launch's event."""
    h, w = shape
    cols = -(-w // stride)
    runs = -(-h // stride) * -(-cols // LIST_RUN)
    return rt.launch(rt.kernel(("pixels.cl",), "list_pixels", {"RUN": LIST_RUN}), runs, pix_object, np.int32(w),
                     np.int32(h), np.int32(stride), count, out)


def list_pixels(obj, stride=1, runtime=None) -> np.ndarray:
    """The numbers of the object pixels (obj >= 0) of the (H, W) slots ``obj`` on every
    stride-th row and column, in the kernel's own order (its twin lists them ascending)."""
    rt = get_runtime(runtime)
    obj = np.ascontiguousarray(obj, np.int32)
    n = int(np.count_nonzero(obj[::stride, ::stride] >= 0))
    if n == 0:
        return np.zeros(0, np.int32)
    count, out = rt.to_device(np.zeros(1, np.int32)), rt.empty(4 * n)
    enqueue_list_pixels(rt, rt.to_device(obj), obj.shape, stride, count, out)
    got = rt.to_host(out, n, np.int32)
    if rt.to_host(count, 1, np.int32)[0] != n:
        raise RuntimeError("list_pixels listed another number of pixels than the host counted")
    return got


def vector_width(m: int) -> int:
    """The widest OpenCL vector (16, 8, 4, 2 or 1 floats) that divides a row of m floats."""
    return next(w for w in (16, 8, 4, 2, 1) if m % w == 0)
