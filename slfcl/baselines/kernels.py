"""Host side of the baselines' decode kernels (cl_kernels/cpca.cl, sh.cl, ksvd.cl).

Each function has a float64 twin of the same name in :mod:`slfcl.baselines.reference`. The
stored float16 mantissas go to the device as they are (read there with ``vload_half``, core
OpenCL 1.2, so devices without ``cl_khr_fp16`` work too); texels are streamed in batches of at
most ``MAX_BATCH_BYTES`` of output.
"""
from __future__ import annotations

import numpy as np

from ..cl import get_runtime
from ..kernels import _defines, _timed, batches


def cpca_decode(mean, mean_exp, comp, comp_off, cluster, weight, w_off, w_exp, m1, m2, nc,
                runtime=None, profile=None) -> np.ndarray:
    """(n, m1, m2, C) float32: HRDF i = 2^mean_exp[k] mean[k] + 2^w_exp[i] sum_j w_ij comp[comp_off[k] + j],
    k = cluster[i], its weights ``weight[w_off[i]:w_off[i+1]]``."""
    rt = get_runtime(runtime)
    n = len(cluster)
    D = m1 * m2 * nc
    out = np.empty((n, m1, m2, nc), np.float32)
    if n == 0:
        return out
    kern = rt.kernel(("cpca.cl",), "cpca_decode", _defines(m1, m2, nc))
    d_mean = rt.to_device(np.asarray(mean, np.float16))
    d_mexp = rt.to_device(np.asarray(mean_exp, np.int8))
    d_comp = rt.to_device(np.asarray(comp, np.float16))
    d_coff = rt.to_device(np.asarray(comp_off, np.int32))
    w_off = np.asarray(w_off, np.int64)
    for s, e in batches(n, D * 4, D):
        a, b = int(w_off[s]), int(w_off[e])
        d_out = rt.empty((e - s) * D * 4)
        g, l = rt.work_group(kern, (e - s) * D, preferred=64)
        _timed(kern(rt.queue, (g,), (l,), d_mean, d_mexp, d_comp, d_coff,
                    rt.to_device(np.asarray(cluster[s:e], np.int32)), rt.to_device(np.asarray(weight[a:b], np.float16)),
                    rt.to_device((w_off[s:e + 1] - a).astype(np.int32)), rt.to_device(np.asarray(w_exp[s:e], np.int8)),
                    np.int32(e - s), d_out), profile)
        out[s:e] = rt.to_host(d_out, (e - s, m1, m2, nc), np.float32)
    return out


def ksvd_decode(dictionary, offset, atom, value, expo, m1, m2, nc, runtime=None, profile=None) -> np.ndarray:
    """(n, m1, m2, C) float32: HRDF i = 2^expo[i] sum_t value_t dictionary[atom_t], t in offset[i]..offset[i+1]."""
    rt = get_runtime(runtime)
    offset = np.asarray(offset, np.int64)
    n = offset.size - 1
    D = m1 * m2 * nc
    out = np.empty((n, m1, m2, nc), np.float32)
    if n == 0:
        return out
    kern = rt.kernel(("ksvd.cl",), "ksvd_decode", _defines(m1, m2, nc))
    d_dict = rt.to_device(np.asarray(dictionary, np.float16))
    for s, e in batches(n, D * 4, D):
        a, b = int(offset[s]), int(offset[e])
        d_out = rt.empty((e - s) * D * 4)
        g, l = rt.work_group(kern, (e - s) * D, preferred=64)
        _timed(kern(rt.queue, (g,), (l,), d_dict, rt.to_device((offset[s:e + 1] - a).astype(np.int32)),
                    rt.to_device(np.asarray(atom[a:b], np.uint16)), rt.to_device(np.asarray(value[a:b], np.float16)),
                    rt.to_device(np.asarray(expo[s:e], np.int8)), np.int32(e - s), d_out), profile)
        out[s:e] = rt.to_host(d_out, (e - s, m1, m2, nc), np.float32)
    return out


def sh_decode(order, coef, expo, m1, m2, runtime=None, profile=None) -> np.ndarray:
    """(n, m1, m2, C) float32: HRDF i at each cell centre = 2^expo[i] sum_j Y_j(w) coef_ij, j < (order[i]+1)^2;
    ``coef`` (total, C) holds the texels' coefficients one after the other."""
    rt = get_runtime(runtime)
    order = np.asarray(order, np.uint8)
    n = order.size
    nc = np.asarray(coef).shape[1]
    mm = m1 * m2
    out = np.empty((n, m1, m2, nc), np.float32)
    if n == 0:
        return out
    offset = np.concatenate([[0], np.cumsum((order.astype(np.int64) + 1) ** 2)])
    kern = rt.kernel(("sh.cl",), "sh_decode", _defines(m1, m2, nc))
    for s, e in batches(n, mm * nc * 4, mm):
        a, b = int(offset[s]), int(offset[e])
        d_out = rt.empty((e - s) * mm * nc * 4)
        g, l = rt.work_group(kern, (e - s) * mm, preferred=64)
        _timed(kern(rt.queue, (g,), (l,), rt.to_device(order[s:e]), rt.to_device((offset[s:e + 1] - a).astype(np.int32)),
                    rt.to_device(np.asarray(coef[a:b], np.float16)), rt.to_device(np.asarray(expo[s:e], np.int8)),
                    np.int32(e - s), d_out), profile)
        out[s:e] = rt.to_host(d_out, (e - s, m1, m2, nc), np.float32)
    return out
