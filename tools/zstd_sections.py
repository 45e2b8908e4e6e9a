"""Does zstd pay on the sections an EOB file holds? Measures it on the synthetic glossy SLF.

Encodes :func:`slfcl.synthetic.glossy_slf` (``--rows`` x ``--cols`` texels, 16x16 directions,
RGB) with the default :class:`slfcl.EOBCodec` at ``--tolerance`` and takes the sections of the
file it writes (the current layout: float16 bases, uint16 exemplars, uint32 counts, int16 step
exponents, uint16 packed indices, int16 quantised values). For each it prints raw bytes and the
zstd size at several levels, with and without byte shuffling (the bytes of each element split
into planes), then the whole file as ``auto`` picks per section (the smaller of plain and
shuffled, raw if neither is smaller) and the time to compress the whole file at each level.
Figures last as ``name: value``.

    python tools/zstd_sections.py [--rows 64] [--cols 64] [--tolerance 0.05] [--seed 0]
"""
from __future__ import annotations

import argparse
import time

import numpy as np
import zstandard

import slfcl
from slfcl import container
from slfcl.synthetic import glossy_slf

LEVELS = (3, 9, 19)
TIMED_LEVELS = (6, 9, 12, 15, 17, 19)


def shuffle(a: np.ndarray) -> bytes:
    return np.ascontiguousarray(a.reshape(-1).view(np.uint8).reshape(-1, a.itemsize).T).tobytes()


def compressed(a: np.ndarray, level: int, shuffled: bool) -> int:
    cctx = zstandard.ZstdCompressor(level=level, write_checksum=False, write_dict_id=False)
    return len(cctx.compress(shuffle(a) if shuffled else a.tobytes()))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--rows", type=int, default=64)
    ap.add_argument("--cols", type=int, default=64)
    ap.add_argument("--tolerance", type=float, default=0.05)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    slf = glossy_slf(rows=args.rows, cols=args.cols, m1=16, m2=16, seed=args.seed)
    data = slfcl.EOBCodec(tolerance=args.tolerance).encode(slf, progress=False)
    _, sections = container.unpack(data)
    n = slf.n_valid
    print(f"scene: {n} texels, 16x16x3, tolerance {args.tolerance}, "
          f"{len(sections['coef_idx']) / n:.1f} coefficients per HRDF, file {len(data)} bytes "
          f"(zstandard {zstandard.__version__}, libzstd {zstandard.ZSTD_VERSION})")
    figures = {}
    tot_raw, tot, auto = 0, {}, {}
    for name, a in sections.items():
        a = np.ascontiguousarray(a)
        raw = a.nbytes
        tot_raw += raw
        line = [f"{name:10s} {a.dtype} raw {raw:9d}"]
        for lvl in LEVELS:
            sizes = {}
            for sh in (False, True):
                key = f"L{lvl}{'s' if sh else ''}"
                sizes[sh] = compressed(a, lvl, sh)
                tot[key] = tot.get(key, 0) + min(sizes[sh], raw)
                line.append(f"{key} {sizes[sh] / raw:.3f}")
                figures[f"{name}_{key}_ratio"] = sizes[sh] / raw
            auto[f"L{lvl}"] = auto.get(f"L{lvl}", 0) + min(sizes[False], sizes[True], raw)
        print("  ".join(line))
    print(f"{'total':10s} raw {tot_raw:9d}  " + "  ".join(f"{k} {v / tot_raw:.3f}" for k, v in tot.items()))
    print(f"{'auto':10s} raw {tot_raw:9d}  " + "  ".join(f"{k} {v / tot_raw:.3f}" for k, v in auto.items()))
    for lvl in TIMED_LEVELS:
        t = time.perf_counter()
        size = sum(min(compressed(np.ascontiguousarray(a), lvl, False), compressed(np.ascontiguousarray(a), lvl, True))
                   for a in sections.values())
        figures[f"whole_L{lvl}_seconds"] = time.perf_counter() - t
        figures[f"whole_L{lvl}_ratio"] = size / tot_raw
    for k, v in figures.items():
        print(f"{k}: {v:.3f}")
    for k, v in {**tot, **{f"auto_{k}": v for k, v in auto.items()}}.items():
        print(f"total_{k}_ratio: {v / tot_raw:.3f}")


if __name__ == "__main__":
    main()
