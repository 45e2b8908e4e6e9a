#!/usr/bin/env python
"""Kernel throughput against numpy on the same data, measured in one run.

projection_vs_blas     numpy's fastest batched projection (the best of: two large float32 GEMMs
                       per exemplar, the stacked matmul, the stacked matmul over cache-sized
                       blocks; layout change included) time / project.cl time (which also
                       selects the top T and sums residuals); > 1 means the kernel is faster
reconstruct_vs_memcpy  time of the faster copy of the decoded output's size (numpy, or an OpenCL
                       float4 copy kernel on every core; the memory floor) / reconstruct.cl time;
                       1 would be decoding at memory speed

Kernel times are OpenCL profiling-event times; *_wall_ms include transfers. Best of --repeat.
Fair by construction: the same data and float32 work on both sides, builds and first calls
outside the timing, and every output written into memory that was written before (numpy's
buffers are allocated once; the decoder reuses its device output buffer).
Usage: python tools/bench_kernels.py [--n 16384] [--m 16] [--channels 3] [--exemplars 8] [--T 16]
"""
import argparse
import time

import numpy as np
from scipy.stats import ortho_group

from slfcl import kernels
from slfcl.cl import get_runtime
from slfcl.synthetic import glossy_slf


def best(f, repeat):
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        out = f()
        times.append(time.perf_counter() - t)
    return min(times), out


def best_kernel(f, repeat):
    """(best wall seconds, best kernel seconds, output) over ``repeat`` calls of f(profile)."""
    walls, kerns = [], []
    for _ in range(repeat):
        prof = {}
        t = time.perf_counter()
        out = f(prof)
        walls.append(time.perf_counter() - t)
        kerns.append(prof["kernel_s"])
    return min(walls), min(kerns), out


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=16384)
    ap.add_argument("--m", type=int, default=16)
    ap.add_argument("--channels", type=int, default=3)
    ap.add_argument("--exemplars", type=int, default=8)
    ap.add_argument("--T", type=int, default=16)
    ap.add_argument("--repeat", type=int, default=3)
    a = ap.parse_args()
    rt = get_runtime()
    m, C, K = a.m, a.channels, a.exemplars
    side = int(np.ceil(np.sqrt(a.n)))
    H = glossy_slf(side, side, m, m, C).radiance[:a.n].copy()
    n = len(H)
    rng = np.random.default_rng(0)
    U = np.stack([ortho_group.rvs(m, random_state=rng) for _ in range(K)]).astype(np.float32)
    V = np.stack([ortho_group.rvs(m, random_state=rng) for _ in range(K)]).astype(np.float32)
    ph, pe = np.repeat(np.arange(n), K), np.tile(np.arange(K), n)
    print(f"device: {rt.device.name}")
    print(f"data: {n} HRDFs of {m}x{m}x{C}, {K} exemplars, T = {a.T}: {n * K} projections")

    kernels.project(H[:64], U, V, ph[:64 * K] % 64, pe[:64 * K], kmax=a.T, runtime=rt)   # build outside timing
    t_wall, t_kern, _ = best_kernel(
        lambda prof: kernels.project(H, U, V, ph, pe, kmax=a.T, runtime=rt, profile=prof), a.repeat)

    # Every numpy output and intermediate is allocated (and written) once, outside the timing:
    # the timed calls pay for arithmetic and memory traffic, not for first-touch page faults.
    Ht = np.empty((m, n, C, m), np.float32)                                  # (i, n c j)
    Hc = np.empty((n, C, m, m), np.float32)                                  # (n, c, i, j)
    S_out = np.ones((K, n, C, m, m), np.float32)
    A_tmp = np.ones((m, n * C * m), np.float32)
    B_tmp = np.ones((n, C, m, m), np.float32)
    UT = np.ascontiguousarray(U.transpose(0, 2, 1))

    def numpy_gemm():   # S[a] = U_a^T H V_a for all HRDFs and channels: two GEMMs per exemplar
        np.copyto(Ht, H.transpose(1, 0, 3, 2))
        for k in range(K):
            np.matmul(UT[k], Ht.reshape(m, -1), out=A_tmp)                   # (p, n c j)
            np.matmul(A_tmp.reshape(-1, m), V[k], out=S_out[k].reshape(-1, m))
        return S_out

    def numpy_batched():  # the plain stacked form, for comparison
        np.copyto(Hc, H.transpose(0, 3, 1, 2))
        for k in range(K):
            np.matmul(np.matmul(UT[k], Hc, out=B_tmp), V[k], out=S_out[k])
        return S_out

    def numpy_chunked(chunk=256):  # the stacked form over cache-sized blocks of HRDFs
        np.copyto(Hc, H.transpose(0, 3, 1, 2))
        for s in range(0, n, chunk):
            blk = Hc[s:s + chunk]
            for k in range(K):
                np.matmul(np.matmul(UT[k], blk, out=B_tmp[:len(blk)]), V[k], out=S_out[k, s:s + chunk])
        return S_out
    t_gemm, S = best(numpy_gemm, a.repeat)
    t_batched, _ = best(numpy_batched, a.repeat)
    t_chunked, _ = best(numpy_chunked, a.repeat)
    t_blas = min(t_gemm, t_batched, t_chunked)
    # Same work: the top-T residuals of numpy's projections (chunked layout, run last) are the
    # kernel's, for the first HRDFs.
    few = 64
    e = (S_out[:, :few].astype(np.float64) ** 2).sum(axis=2).reshape(K, few, -1)      # (K, few, m*m)
    res_np = np.sort(e, axis=2)[:, :, :-a.T].sum(axis=2).T.ravel()                   # pairs h*K + k
    res_cl, _ = kernels.project(H[:few], U, V, ph[:few * K], pe[:few * K], kmax=a.T, runtime=rt)
    if not np.allclose(res_cl, res_np, rtol=1e-4, atol=1e-12):
        raise SystemExit("bench_kernels: numpy's projections disagree with project.cl's")
    flops = 2.0 * n * K * C * m * m * (m + m)

    # Reconstruction: codes with T coefficients per HRDF.
    cnt = np.full(n, a.T)
    offset = np.concatenate([[0], np.cumsum(cnt)])
    idx = np.concatenate([np.sort(rng.choice(m * m, a.T, replace=False)) for _ in range(n)]).astype(np.uint16)
    val = rng.normal(size=(offset[-1], C)).astype(np.float32)
    ex = rng.integers(0, K, n)
    kernels.reconstruct(U, V, ex[:8], offset[:9], idx, val, m, m, runtime=rt)
    t_rwall, t_rkern, out = best_kernel(
        lambda prof: kernels.reconstruct(U, V, ex, offset, idx, val, m, m, runtime=rt, profile=prof), a.repeat)
    src = np.ones_like(out)
    dst = np.empty_like(out)
    t_npcopy, _ = best(lambda: np.copyto(dst, src), a.repeat + 2)
    # The same copy as an OpenCL kernel on every core, between buffers already written once (as
    # the decoder's reused output buffer is): the memory floor on this device.
    cl = rt.cl
    copy = cl.Program(rt.context, "__kernel void copy4(__global const float4 *a, __global float4 *b, int n)"
                      "{ int i = get_global_id(0); if (i < n) b[i] = a[i]; }").build().copy4
    n4 = out.size // 4
    d_src = cl.Buffer(rt.context, cl.mem_flags.READ_ONLY | cl.mem_flags.COPY_HOST_PTR, hostbuf=src.ravel()[:n4 * 4])
    d_dst = rt.empty(n4 * 16)

    def cl_copy(prof):
        rt.launch(copy, n4, d_src, d_dst, np.int32(n4), profile=prof)
    cl_copy({})
    _, t_clcopy, _ = best_kernel(cl_copy, a.repeat + 2)
    t_copy = min(t_npcopy, t_clcopy)
    gbs = 2 * out.nbytes / t_copy / 1e9

    print(f"projection_kernel_ms: {t_kern * 1e3:.1f}")
    print(f"projection_wall_ms: {t_wall * 1e3:.1f}")
    print(f"projection_gflops: {flops / t_kern / 1e9:.1f}")
    print(f"numpy_gemm_ms: {t_gemm * 1e3:.1f}")
    print(f"numpy_batched_matmul_ms: {t_batched * 1e3:.1f}")
    print(f"numpy_chunked_matmul_ms: {t_chunked * 1e3:.1f}")
    print(f"reconstruct_kernel_ms: {t_rkern * 1e3:.1f}")
    print(f"reconstruct_wall_ms: {t_rwall * 1e3:.1f}")
    print(f"memcpy_ms: {t_copy * 1e3:.1f} ({out.nbytes / 1e6:.1f} MB, {gbs:.1f} GB/s read+write; "
          f"numpy {t_npcopy * 1e3:.1f}, OpenCL {t_clcopy * 1e3:.1f})")
    print(f"projection_vs_blas: {t_blas / t_kern:.2f}")
    print(f"reconstruct_vs_memcpy: {t_copy / t_rkern:.2f}")


if __name__ == "__main__":
    main()
