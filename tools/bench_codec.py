#!/usr/bin/env python
"""The EOB codec on a fixed synthetic glossy scene: compression ratio, SNR, encode and decode time.

Scene: slfcl.synthetic.glossy_slf(128, 128, 16, 16, seed=0): 16 384 HRDFs of 16x16x3 (float32,
48 MiB raw). Figures last as `name: value`. Codec options as on the command line of `slfcl encode`
(--clusters/--exemplars: a number or "auto"). With --snr DB the tolerance is searched
(slfcl.rate.encode_to_snr) for the smallest file at that SNR: the goal is >= 100:1 at 38 dB.
With --entropy, where the bits go: per section its bytes, and the empirical order-0 entropy
(bytes if each symbol cost -log2 of its frequency, no model cost) of the quantised values per
channel (0: luminance, 1-2: the opponent axes) and per coefficient rank within a texel, alone and
given the position (and the exemplar), of the index deltas, the counts and the exemplar numbers;
what zstd makes of the texel-major layout and of the file's own sections beside them.
Usage: python tools/bench_codec.py [--snr 38] [--tolerance 0.05] [--threshold rd] [--clusters auto] [--entropy] ...
"""
import argparse
import time

import numpy as np

import slfcl
from slfcl import container, rate
from slfcl.eob import format as fmt
from slfcl.eob import quant, rd
from slfcl.layout import section
from slfcl.metrics import snr_db
from slfcl.synthetic import glossy_slf


def _auto_int(v):
    return v if v == "auto" else int(v)


def _h0_bytes(x, ctx=None):
    """Order-0 entropy of x in bytes (given ctx: the sum over contexts)."""
    x = np.asarray(x, np.int64)
    key = x if ctx is None else np.asarray(ctx, np.int64) * (1 << 20) + (x - x.min(initial=0))
    _, cnt = np.unique(key, return_counts=True)
    if ctx is None:
        return float(np.sum(cnt * np.log2(x.size / cnt))) / 8 if x.size else 0.0
    ctx_of = np.unique(key) >> 20
    size = np.bincount(ctx_of - ctx_of.min(), cnt)[ctx_of - ctx_of.min()]
    return float(np.sum(cnt * np.log2(size / cnt))) / 8


def _zstd_bytes(a):
    return container.describe(container.pack({}, {"a": np.ascontiguousarray(a)}))["sections"][0]["stored_bytes"]


def entropy_report(data):
    """Print where the bytes of an EOB file go (see the module)."""
    header, sec = container.unpack(data)
    t = slfcl.EOBCodec.read_codes(header, sec)
    n, m1, m2, nc = t["geometry"]["shape"]
    count = np.diff(t["offset"])
    _, q = fmt.read_coefficients(sec, sec["count"], sec["exemplar"], m1 * m2, nc, section, slfcl.FormatError)
    idx = t["idx"].astype(np.int64)
    owner = np.repeat(np.arange(count.size), count)
    rank = np.arange(idx.size) - t["offset"][owner]
    ex = sec["exemplar"].astype(np.int64)[owner]
    print(f"entropy_coefficients: {idx.size} ({idx.size / max(count.size, 1):.2f} per texel)")
    for ch in range(nc):
        x = q[:, ch]
        print(f"entropy_values_ch{ch}: H0 {_h0_bytes(x):.0f} B, given rank {_h0_bytes(x, np.minimum(rank, 63)):.0f}, "
              f"given position {_h0_bytes(x, idx):.0f}, given position and exemplar {_h0_bytes(x, idx * 65536 + ex):.0f}; "
              f"zstd texel-major {_zstd_bytes(fmt.zigzag(x))} B; zeros {np.mean(x == 0):.3f}, mean |q| {np.abs(x).mean():.2f}")
    for r0, r1 in ((0, 1), (1, 4), (4, 16), (16, 64), (64, 1 << 30)):
        sel = (rank >= r0) & (rank < r1)
        if sel.any():
            print(f"entropy_values_rank_{r0}-{min(r1, m1 * m2) - 1}: {sel.sum()} coefficients, H0 "
                  + ", ".join(f"ch{ch} {8 * _h0_bytes(q[sel, ch]) / sel.sum():.2f}" for ch in range(nc)) + " bits each")
    first = rank == 0
    d = idx.copy()
    d[~first] -= idx[np.flatnonzero(~first) - 1]
    print(f"entropy_index: H0 {_h0_bytes(idx):.0f} B, deltas H0 {_h0_bytes(d):.0f} B; zstd texel-major "
          f"{_zstd_bytes(t['idx'])} B, deltas {_zstd_bytes(np.minimum(d, 255).astype(np.uint8))} B")
    print(f"entropy_count: H0 {_h0_bytes(count):.0f} B; exemplar: H0 {_h0_bytes(sec['exemplar']):.0f} B; "
          f"step: H0 {_h0_bytes(sec['step']):.0f} B")
    for k in ("U", "V"):
        if sec[k].dtype == np.uint16:
            print(f"entropy_basis_{k}: H0 {_h0_bytes(fmt.unzigzag(sec[k])):.0f} B, zstd {_zstd_bytes(sec[k])} B")


def main(argv=None):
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
    ap.add_argument("--entropy", action="store_true", help="print where the bits go (see above)")
    a = ap.parse_args(argv)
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
    if a.entropy:
        entropy_report(data)


if __name__ == "__main__":
    main()
