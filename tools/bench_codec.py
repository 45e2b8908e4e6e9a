#!/usr/bin/env python
"""The EOB codec on a fixed synthetic glossy scene: compression ratio, SNR, encode and decode time.

Scene: slfcl.synthetic.glossy_slf(128, 128, 16, 16, seed=0): 16 384 HRDFs of 16x16x3 (float32,
48 MiB raw). Figures last as `name: value`. Codec options as on the command line of `slfcl encode`
(--clusters/--exemplars: a number or "auto"). With --snr DB the tolerance is searched
(slfcl.rate.encode_to_snr) for the smallest file at that SNR: the goal is >= 100:1 at 38 dB.
Usage: python tools/bench_codec.py [--snr 38] [--tolerance 0.05] [--threshold rd] [--clusters auto] ...
"""
import argparse
import time

import slfcl
from slfcl import container, rate
from slfcl.metrics import snr_db
from slfcl.synthetic import glossy_slf


def _auto_int(v):
    return v if v == "auto" else int(v)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--side", type=int, default=128, help="atlas side: side^2 HRDFs (default 128)")
    ap.add_argument("--m", type=int, default=16)
    ap.add_argument("--tolerance", type=float, default=0.05)
    ap.add_argument("--snr", type=float, default=None, help="search the tolerance for this SNR (dB)")
    ap.add_argument("--threshold", default="rd")
    ap.add_argument("--clusters", type=_auto_int, default="auto")
    ap.add_argument("--exemplars", type=_auto_int, default="auto")
    ap.add_argument("--no-prune", action="store_true")
    ap.add_argument("--sparsity", type=int, default=16)
    ap.add_argument("--train-fraction", type=float, default=0.3)
    ap.add_argument("--max-iter", type=int, default=20)
    ap.add_argument("--feature", default="shape")
    ap.add_argument("--basis-dtype", default="auto")
    a = ap.parse_args()
    slf = glossy_slf(a.side, a.side, a.m, a.m, seed=0)
    codec = slfcl.EOBCodec(n_clusters=a.clusters, n_exemplars=a.exemplars, train_sparsity=a.sparsity,
                           tolerance=a.tolerance, threshold=a.threshold, train_fraction=a.train_fraction,
                           max_iter=a.max_iter, feature=a.feature, basis_dtype=a.basis_dtype, prune=not a.no_prune)
    print(f"scene: {slf}, {slf.nbytes / 2**20:.1f} MiB raw")
    print(f"codec: {codec}")
    slfcl.decode(slfcl.EOBCodec(n_clusters=2, n_exemplars=2, max_iter=1).encode(glossy_slf(8, 8, a.m, a.m), progress=False))  # build the kernels outside the timing
    t = time.perf_counter()
    data = codec.encode(slf, progress=False)
    t_enc = time.perf_counter() - t
    if a.snr is not None:
        data, codec, trials = rate.encode_to_snr(codec, slf, a.snr, tol_db=0.1)
        codec.encode(slf, progress=False)          # its stats_ (training cached)
        print(f"tolerance: {codec.tolerance:.5g} after {len(trials)} trials")
    t = time.perf_counter()
    back = slfcl.decode(data)
    t_dec = time.perf_counter() - t
    for s in container.describe(data)["sections"]:
        print(f"section {s['name']:<17} {s['stored_bytes']:>9} bytes ({s['compression']})")
    for k, v in codec.stats_["seconds"].items():
        print(f"encode_{k}_s: {v:.2f}")
    print(f"coefficients_per_texel: {codec.stats_['mean_count']:.2f}")
    print(f"exemplars_stored: {codec.stats_['exemplars_stored']} of {codec.stats_['exemplars_trained']} trained "
          f"(pruned: {codec.stats_['pruned']})")
    print(f"bytes: {len(data)}")
    print(f"ratio: {slf.nbytes / len(data):.1f}")
    print(f"snr_db: {snr_db(slf.radiance[slf.mask], back.radiance[slf.mask]):.2f}")
    print(f"encode_s: {t_enc:.2f}")
    print(f"decode_s: {t_dec:.3f}")


if __name__ == "__main__":
    main()
