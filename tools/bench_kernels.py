#!/usr/bin/env python
"""Kernel throughput against numpy doing the same work with the same output, measured in one run.

projection_vs_numpy_same_output  numpy's wall time / project.cl's wall time (> 1: the kernel is
                       faster) for the same output from the same input: per (HRDF, exemplar) pair
                       the projection S = U^T H V, the channel-summed energies, the top T of them
                       (np.partition) and the residual (the energy of the rest) and count kept. The
                       kernel's wall time includes its uploads (H, bases, pairs) and read-backs;
                       numpy works over cache-sized blocks of HRDFs into buffers allocated once
                       (the best of two forms: two GEMMs per exemplar and block, or the stacked
                       matmul), its full S never written. Both sides' residuals are compared.
reconstruct_vs_memcpy  time of the faster copy of the decoded output's size (numpy, or an OpenCL
                       float4 copy kernel on every core; the memory floor) / reconstruct.cl time;
                       1 would be decoding at memory speed
blas               numpy's BLAS library, version, threads and the architecture it runs kernels for
                   (threadpoolctl). OPENBLAS_CORETYPE and OPENBLAS_L2_SIZE are removed from this
                   tool's environment (it starts itself again without them, printed): they pick
                   another kernel set or blocking than the BLAS build's own detection, which
                   decides which numpy form is fastest (measured: 2.0-2.3x slower GEMMs).

Best of --repeat calls each, builds and first calls outside the timing.
Usage: python tools/bench_kernels.py [--n 16384] [--m 16] [--channels 3] [--exemplars 8] [--T 16]
"""
import argparse
import os
import sys
import time

import numpy as np
from scipy.stats import ortho_group

from slfcl import kernels
from slfcl.cl import get_runtime
from slfcl.synthetic import glossy_slf

BLAS_ENV = ("OPENBLAS_CORETYPE", "OPENBLAS_L2_SIZE")


def without_blas_env():
    """Start this tool again without BLAS_ENV (read once, when the BLAS library loads) if set."""
    found = {k: os.environ[k] for k in BLAS_ENV if k in os.environ}
    if found and not os.environ.get("SLFCL_BENCH_BLAS_ENV_REMOVED"):
        env = {k: v for k, v in os.environ.items() if k not in BLAS_ENV}
        env["SLFCL_BENCH_BLAS_ENV_REMOVED"] = " ".join(f"{k}={v}" for k, v in found.items())
        sys.stdout.flush()
        os.execve(sys.executable, [sys.executable, *sys.argv], env)


def blas_info() -> str:
    from threadpoolctl import threadpool_info
    libs = [f"{d.get('internal_api')} {d.get('version')} ({d.get('filepath', '').rsplit('/', 1)[-1]}), "
            f"{d.get('num_threads')} threads, architecture {d.get('architecture', '?')}"
            for d in threadpool_info() if d.get("user_api") == "blas"]
    return "; ".join(libs) or "none found"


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
    without_blas_env()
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
    removed = os.environ.get("SLFCL_BENCH_BLAS_ENV_REMOVED")
    print(f"blas: {blas_info()}" + (f" (removed from the environment: {removed})" if removed else ""))
    print(f"data: {n} HRDFs of {m}x{m}x{C}, {K} exemplars, T = {a.T}: {n * K} projections")

    kernels.project(H[:64], U, V, ph[:64 * K] % 64, pe[:64 * K], kmax=a.T, runtime=rt)   # build outside timing
    t_wall, t_kern, (res_cl, cnt_cl) = best_kernel(
        lambda prof: kernels.project(H, U, V, ph, pe, kmax=a.T, runtime=rt, profile=prof), a.repeat)

    # numpy: the same output (residual and count per pair h * K + k) by blocks of HRDFs; every
    # buffer allocated (and written) once, outside the timing.
    blk = 256
    mm, drop = m * m, m * m - a.T
    UT = np.ascontiguousarray(U.transpose(0, 2, 1))
    Hc = np.empty((blk, C, m, m), np.float32)                 # a block as (h, c, i, j)
    Ht = np.empty((m, blk, C, m), np.float32)                 # a block as (i, h c j)
    A = np.empty((m, blk * C * m), np.float32)
    B = np.empty((blk, C, m, m), np.float32)
    S = np.empty((blk, C, m, m), np.float32)
    E = np.empty((K, blk, mm), np.float32)
    Eg = np.empty((m, blk, m), np.float32)
    res_np = np.empty((n, K))
    cnt_np = np.empty((n, K), np.int32)

    def select(s, b):         # energies -> top T kept (np.partition), the rest's sum, count kept
        e = E[:, :b]
        part = np.partition(e, drop - 1, axis=2) if 0 < drop < mm else e
        res_np[s:s + b] = part[:, :, :drop].sum(axis=2, dtype=np.float64).T
        cnt_np[s:s + b] = np.minimum(np.count_nonzero(e, axis=2), a.T).T

    def numpy_gemm():         # per block and exemplar two GEMMs: S = U^T (H V)
        for s in range(0, n, blk):
            b = min(blk, n - s)
            np.copyto(Ht[:, :b], H[s:s + b].transpose(1, 0, 3, 2))
            for k in range(K):
                np.matmul(UT[k], Ht[:, :b].reshape(m, -1), out=A[:, :b * C * m])                  # (p, h c j)
                np.matmul(A[:, :b * C * m].reshape(-1, m), V[k], out=S[:b].reshape(-1, m))        # (p h c, q)
                Sv = S[:b].reshape(m, b, C, m)                                                   # (p, h, c, q)
                np.einsum("ihcj,ihcj->ihj", Sv, Sv, out=Eg[:, :b])           # in S's order (a transposed write is slow)
                np.copyto(E[k, :b].reshape(b, m, m), Eg[:, :b].transpose(1, 0, 2))
            select(s, b)
        return res_np

    def numpy_stacked():      # per block and exemplar the stacked matmul (U^T H) V
        for s in range(0, n, blk):
            b = min(blk, n - s)
            np.copyto(Hc[:b], H[s:s + b].transpose(0, 3, 1, 2))
            for k in range(K):
                np.matmul(np.matmul(UT[k], Hc[:b], out=B[:b]), V[k], out=S[:b])
                np.einsum("hcij,hcij->hij", S[:b], S[:b], out=E[k, :b].reshape(b, m, m))
            select(s, b)
        return res_np
    forms = {}
    for name, f in (("gemm", numpy_gemm), ("stacked", numpy_stacked)):
        f()                                                   # first call outside the timing
        forms[name], _ = best(f, a.repeat)
        if not (np.allclose(res_np.ravel(), res_cl, rtol=1e-4, atol=1e-9 * float(np.max(res_cl, initial=1.0)))
                and np.array_equal(cnt_np.ravel(), cnt_cl)):
            raise SystemExit(f"bench_kernels: numpy's {name} form disagrees with project.cl "
                             f"(residuals {np.max(np.abs(res_np.ravel() - res_cl)):.3g} apart)")
    t_numpy = min(forms.values())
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
    print(f"projection_wall_ms: {t_wall * 1e3:.1f} (uploads and read-backs included)")
    print(f"projection_gflops: {flops / t_kern / 1e9:.1f} (kernel time)")
    for k, v in forms.items():
        print(f"numpy_{k}_ms: {v * 1e3:.1f} (projection, top {a.T} by np.partition, residuals)")
    print(f"reconstruct_kernel_ms: {t_rkern * 1e3:.1f}")
    print(f"reconstruct_wall_ms: {t_rwall * 1e3:.1f}")
    print(f"memcpy_ms: {t_copy * 1e3:.1f} ({out.nbytes / 1e6:.1f} MB, {gbs:.1f} GB/s read+write; "
          f"numpy {t_npcopy * 1e3:.1f}, OpenCL {t_clcopy * 1e3:.1f})")
    print(f"projection_vs_numpy_same_output: {t_numpy / t_wall:.2f}")
    print(f"reconstruct_vs_memcpy: {t_copy / t_rkern:.2f}")


if __name__ == "__main__":
    main()
