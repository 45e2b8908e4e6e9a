"""Host side of the baselines' decode kernels (cl_kernels/cpca.cl, sh.cl, ksvd.cl).

Each function has a float64 twin of the same name in :mod:`slfcl.baselines.reference`. The
stored float16 mantissas go to the device as they are (read there with ``vload_half``, core
OpenCL 1.2, so devices without ``cl_khr_fp16`` work too); texels are streamed in batches of at
most ``slfcl.cl.MAX_BATCH_BYTES`` of output (:meth:`slfcl.cl.Runtime.launch_batched`).
"""
from __future__ import annotations

import numpy as np

from ..cl import get_runtime
from ..kernels import defines


def cpca_decode(mean, mean_exp, comp, comp_off, cluster, weight, w_off, w_exp, m1, m2, nc,
                runtime=None, profile=None) -> np.ndarray:
    """(n, m1, m2, C) float32: HRDF i = 2^mean_exp[k] mean[k] + 2^w_exp[i] sum_j w_ij comp[comp_off[k] + j],
    k = cluster[i], its weights ``weight[w_off[i]:w_off[i+1]]``."""
    rt = get_runtime(runtime)
    D = m1 * m2 * nc
    shared = (rt.to_device(np.asarray(mean, np.float16)), rt.to_device(np.asarray(mean_exp, np.int8)),
              rt.to_device(np.asarray(comp, np.float16)), rt.to_device(np.asarray(comp_off, np.int32)))
    w_off = np.asarray(w_off, np.int64)

    def batch(s, e):
        a, b = int(w_off[s]), int(w_off[e])
        return (*shared, rt.to_device(np.asarray(cluster[s:e], np.int32)), rt.to_device(np.asarray(weight[a:b], np.float16)),
                rt.to_device((w_off[s:e + 1] - a).astype(np.int32)), rt.to_device(np.asarray(w_exp[s:e], np.int8)))
    return rt.launch_batched((("cpca.cl",), "cpca_decode", defines(m1, m2, nc)), len(cluster), (m1, m2, nc),
                             np.float32, batch, work_items=D, profile=profile)


def ksvd_decode(dictionary, offset, atom, value, expo, m1, m2, nc, runtime=None, profile=None) -> np.ndarray:
    """(n, m1, m2, C) float32: HRDF i = 2^expo[i] sum_t value_t dictionary[atom_t], t in offset[i]..offset[i+1]."""
    rt = get_runtime(runtime)
    offset = np.asarray(offset, np.int64)
    d_dict = rt.to_device(np.asarray(dictionary, np.float16))

    def batch(s, e):
        a, b = int(offset[s]), int(offset[e])
        return (d_dict, rt.to_device((offset[s:e + 1] - a).astype(np.int32)), rt.to_device(np.asarray(atom[a:b], np.uint16)),
                rt.to_device(np.asarray(value[a:b], np.float16)), rt.to_device(np.asarray(expo[s:e], np.int8)))
    return rt.launch_batched((("ksvd.cl",), "ksvd_decode", defines(m1, m2, nc)), offset.size - 1, (m1, m2, nc),
                             np.float32, batch, work_items=m1 * m2 * nc, profile=profile)


def sh_decode(order, coef, expo, m1, m2, runtime=None, profile=None) -> np.ndarray:
    """(n, m1, m2, C) float32: HRDF i at each cell centre = 2^expo[i] sum_j Y_j(w) coef_ij, j < (order[i]+1)^2;
    ``coef`` (total, C) holds the texels' coefficients one after the other."""
    rt = get_runtime(runtime)
    order = np.asarray(order, np.uint8)
    nc = np.asarray(coef).shape[1]
    offset = np.concatenate([[0], np.cumsum((order.astype(np.int64) + 1) ** 2)])

    def batch(s, e):
        a, b = int(offset[s]), int(offset[e])
        return (rt.to_device(order[s:e]), rt.to_device((offset[s:e + 1] - a).astype(np.int32)),
                rt.to_device(np.asarray(coef[a:b], np.float16)), rt.to_device(np.asarray(expo[s:e], np.int8)))
    return rt.launch_batched((("sh.cl",), "sh_decode", defines(m1, m2, nc)), order.size, (m1, m2, nc),
                             np.float32, batch, work_items=m1 * m2, profile=profile)
