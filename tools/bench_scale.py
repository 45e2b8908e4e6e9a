#!/usr/bin/env python
"""Scaling beyond one process: capture on a Dask LocalCluster of 1 and of 2 workers.

Capture section: one scene captured by a LocalCluster of 1 worker and one of 2 (each worker runs
Dr.Jit on cpu_count / workers threads, so both use every core once), after a warm-up capture on
each cluster (worker start, scene load and kernel builds are not timed); also in this process.
Each setting runs --repeat times and the fastest run counts (the machine may be shared).
Both clusters must give the in-process SLF bit for bit (checked). Figures last as `name: value`:
capture seconds per setting and `capture_speedup_2_workers: <seconds on 1 worker / on 2>`.
Sections are functions in SECTIONS (run all, or --only NAME); each prints its own figures.
Usage: python tools/bench_scale.py [--only capture] [--scene builtin:spheres] [--texels 20]
       [--angular 16x16] [--spp 16] [--repeat 2]
"""
import argparse
import os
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


SECTIONS = {"capture": bench_capture}  # the encode-scaling section joins here


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--only", choices=sorted(SECTIONS), default=None)
    ap.add_argument("--scene", default="builtin:spheres")
    ap.add_argument("--texels", type=int, default=20)
    ap.add_argument("--angular", default="16x16")
    ap.add_argument("--spp", type=int, default=16)
    ap.add_argument("--repeat", type=int, default=2, help="timed runs per setting; the fastest counts (default 2)")
    a = ap.parse_args()
    from slfcl.capture.trace import _check_angular
    a.angular = _check_angular(a.angular)
    for name, fn in SECTIONS.items():
        if a.only in (None, name):
            fn(a)


if __name__ == "__main__":
    main()
