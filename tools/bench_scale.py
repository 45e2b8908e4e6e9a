#!/usr/bin/env python
"""Scaling beyond one process: capture on a Dask LocalCluster of 1 and of 2 workers; streaming
encode at N, 4N and 16N texels.

Capture section: one scene captured by a LocalCluster of 1 worker and one of 2 (each worker runs
Dr.Jit on cpu_count / workers threads, so both use every core once), after a warm-up capture on
each cluster (worker start, scene load and kernel builds are not timed); also in this process.
Each setting runs --repeat times and the fastest run counts (the machine may be shared).
Both clusters must give the in-process SLF bit for bit (checked). Figures last as `name: value`:
capture seconds per setting and `capture_speedup_2_workers: <seconds on 1 worker / on 2>`.
Encode section: synthetic glossy SLFs (slfcl.synthetic tiles of 64x64 texels, 16x16x3, each its
own seed) of N, 4N and 16N texels written tile by tile straight to chunked SLFs on disk (never whole
in memory), each encoded by slfcl.eob.encode_chunked in a fresh child process (in-process tasks);
the child reports the encode's seconds and its peak resident memory (getrusage ru_maxrss, imports
and OpenCL included). Figures: `encode_s@N`, `peak_rss_mb@N`, ..., then
`time_growth_16x: <seconds at 16N / at N>` (goal <= 19.2) and `memory_growth_16x: <peak at 16N / at N>`
(goal <= 1.5), with `met` or `NOT met` after each.
Sections are functions in SECTIONS (run all, or --only NAME); each prints its own figures.
Usage: python tools/bench_scale.py [--only capture|encode] [--scene builtin:spheres] [--texels 20]
       [--angular 16x16] [--spp 16] [--repeat 2] [--n 65536] [--chunk-texels 8192]
       [--clusters 16] [--exemplars 8] [--workdir DIR]
"""
import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

import numpy as np


def _capture_on(workers, a, scene, reference):
    import distributed

    from slfcl.capture import capture_slf
    threads = max(1, (os.cpu_count() or 1) // workers)

    def set_threads(k):
        import drjit as dr
        dr.set_thread_count(k)
        return k

    with distributed.LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cl, distributed.Client(cl, set_as_default=False) as c:
        c.run(set_threads, threads)
        # Warm-up: enough small tasks that every worker loads the scene and builds its kernels.
        capture_slf(scene, angular=a.angular, spp=1, progress=False, client=c, block_texels=256)
        times = []
        for _ in range(a.repeat):
            t = time.perf_counter()
            slfs = capture_slf(scene, angular=a.angular, spp=a.spp, progress=False, client=c)
            times.append(time.perf_counter() - t)
        dt = min(times)
    for k, s in reference.items():
        if not (np.array_equal(s.radiance, slfs[k].radiance) and np.array_equal(s.variance, slfs[k].variance)):
            raise SystemExit(f"{workers} worker(s) gave another capture of {k!r} than this process")
    return dt


def bench_capture(a):
    from slfcl.capture import capture_slf, load_scene
    scene = load_scene(a.scene, texels=a.texels)
    capture_slf(scene, angular=a.angular, spp=1, progress=False)  # kernels built outside the timing
    times = []
    for _ in range(a.repeat):
        t = time.perf_counter()
        ref = capture_slf(scene, angular=a.angular, spp=a.spp, progress=False)
        times.append(time.perf_counter() - t)
    t_in = min(times)
    rays = sum(s.n_valid for s in ref.values()) * a.angular[0] * a.angular[1] * a.spp
    print(f"capture: {a.scene}, texels {a.texels}, {sum(s.n_valid for s in ref.values())} valid texels, "
          f"{a.angular[0]}x{a.angular[1]} directions, {a.spp} spp ({rays / 1e6:.1f} M rays), {os.cpu_count()} cores")
    t1 = _capture_on(1, a, scene, ref)
    t2 = _capture_on(2, a, scene, ref)
    print(f"capture_in_process_s: {t_in:.2f}")
    print(f"capture_1_worker_s: {t1:.2f}")
    print(f"capture_2_workers_s: {t2:.2f}")
    print(f"capture_speedup_2_workers: {t1 / t2:.2f}")


TILE = 64   # synthetic tiles of TILE x TILE texels


def _write_sources(workdir, sizes):
    """Chunked SLFs of each size (texels, multiples of TILE^2), tile by tile: tile k goes to every
    source that holds it, so each tile is made once."""
    from slfcl.chunked import ChunkedWriter
    from slfcl.synthetic import glossy_slf
    writers = {n: ChunkedWriter(os.path.join(workdir, f"synthetic_{n}.slfd"), n, (16, 16), 3,
                                (n // TILE, TILE), name="synthetic") for n in sizes}
    try:
        for k in range(max(sizes) // TILE ** 2):
            tile = glossy_slf(TILE, TILE, 16, 16, seed=k, supersample=1, invalid_fraction=0.05)
            for n, w in writers.items():
                if k < n // TILE ** 2:
                    w.write(tile.radiance, tile.mask)
    except BaseException:
        for w in writers.values():
            w.abort()
        raise
    return {n: w.close() for n, w in writers.items()}


def _encode_child(path, chunk, clusters, exemplars):
    """In a fresh process: encode one source, print seconds, peak RSS and the file's size."""
    import resource

    from slfcl.eob import EOBCodec, encode_chunked
    codec = EOBCodec(n_clusters=clusters, n_exemplars=exemplars)
    t = time.perf_counter()
    data = encode_chunked(path, codec, chunk_texels=chunk, progress=False)
    dt = time.perf_counter() - t
    print(json.dumps({"seconds": dt, "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
                      "bytes": len(data), "mean_count": codec.stats_["mean_count"], "stages": codec.stats_["seconds"]}))


def bench_encode(a):
    n0 = a.n
    if n0 % TILE ** 2:
        raise SystemExit(f"--n must be a multiple of {TILE ** 2}")
    sizes = [n0, 4 * n0, 16 * n0]
    with tempfile.TemporaryDirectory(dir=a.workdir) as work:
        t = time.perf_counter()
        paths = _write_sources(work, sizes)
        print(f"encode: synthetic glossy SLFs of {', '.join(map(str, sizes))} texels, 16x16x3, written in "
              f"{time.perf_counter() - t:.0f} s; EOB {a.clusters} clusters x {a.exemplars} exemplars, "
              f"chunks of {a.chunk_texels} texels, in-process tasks, {os.cpu_count()} cores")
        res = {}
        for n in sizes:
            r = subprocess.run([sys.executable, __file__, "--encode-child", str(paths[n]), str(a.chunk_texels),
                                str(a.clusters), str(a.exemplars)], capture_output=True, text=True)
            if r.returncode:
                raise SystemExit(f"encode of {n} texels failed:\n{r.stderr[-3000:]}")
            res[n] = json.loads(r.stdout.strip().splitlines()[-1])
            st = ", ".join(f"{k} {v:.1f}" for k, v in res[n]["stages"].items())
            print(f"  {n} texels: {res[n]['bytes']} bytes, {res[n]['mean_count']:.2f} coefficients per texel; {st} s")
    for k, n in zip(("N", "4N", "16N"), sizes):
        print(f"encode_s@{k}: {res[n]['seconds']:.1f}")
        print(f"peak_rss_mb@{k}: {res[n]['peak_rss_mb']:.0f}")
    tg = res[sizes[2]]["seconds"] / res[sizes[0]]["seconds"]
    mg = res[sizes[2]]["peak_rss_mb"] / res[sizes[0]]["peak_rss_mb"]
    print(f"time_growth_16x: {tg:.2f} ({'met' if tg <= 19.2 else 'NOT met'}: goal <= 19.2)")
    print(f"memory_growth_16x: {mg:.2f} ({'met' if mg <= 1.5 else 'NOT met'}: goal <= 1.5)")


SECTIONS = {"capture": bench_capture, "encode": bench_encode}


def main():
    if len(sys.argv) == 6 and sys.argv[1] == "--encode-child":
        _encode_child(sys.argv[2], int(sys.argv[3]), int(sys.argv[4]), int(sys.argv[5]))
        return
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--only", choices=sorted(SECTIONS), default=None)
    ap.add_argument("--scene", default="builtin:spheres")
    ap.add_argument("--texels", type=int, default=20)
    ap.add_argument("--angular", default="16x16")
    ap.add_argument("--spp", type=int, default=16)
    ap.add_argument("--repeat", type=int, default=2, help="timed runs per setting; the fastest counts (default 2)")
    ap.add_argument("--n", type=int, default=65536, help="encode: the smallest size N, texels (default 65536: 16N >= 10^6)")
    ap.add_argument("--chunk-texels", type=int, default=8192, help="encode: texels per chunk (default 8192)")
    ap.add_argument("--clusters", type=int, default=16, help="encode: EOB clusters (default 16)")
    ap.add_argument("--exemplars", type=int, default=8, help="encode: exemplars per cluster (default 8)")
    ap.add_argument("--workdir", default=None, help="encode: folder for the synthetic sources (default: the system's)")
    a = ap.parse_args()
    from slfcl.capture.trace import _check_angular
    a.angular = _check_angular(a.angular)
    for name, fn in SECTIONS.items():
        if a.only in (None, name):
            fn(a)


if __name__ == "__main__":
    main()
