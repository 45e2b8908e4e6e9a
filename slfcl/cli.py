"""The ``slfcl`` command line: encode | decode | info | demo, and capture | gbuffer (slfcl.capture).

Bad input never ends in a traceback: the error is one line on stderr and the exit code is 2, and
no output file is left half-written (every file is written to a temporary name and renamed).
"""
from __future__ import annotations

import argparse
import json
import sys
import time


def _codec_from_args(args):
    from .eob_codec import EOBCodec
    return EOBCodec(n_clusters=args.clusters, n_exemplars=args.exemplars, train_sparsity=args.sparsity,
                    tolerance=args.tolerance, threshold=args.threshold, train_fraction=args.train_fraction,
                    max_iter=args.max_iter, random_state=args.seed)


def _add_codec_options(p):
    g = p.add_argument_group("EOB codec")
    g.add_argument("--clusters", type=int, default=16, help="K-means clusters (default 16)")
    g.add_argument("--exemplars", type=int, default=8, help="exemplar pairs per cluster (default 8)")
    g.add_argument("--sparsity", type=int, default=16, help="coefficients per HRDF in training (default 16)")
    g.add_argument("--tolerance", type=float, default=0.05, help="coding threshold (default 0.05)")
    g.add_argument("--threshold", choices=("relative", "absolute"), default="relative")
    g.add_argument("--train-fraction", type=float, default=0.3, help="share of HRDFs to train on (default 0.3)")
    g.add_argument("--max-iter", type=int, default=20, help="training iterations at most (default 20)")
    g.add_argument("--seed", type=int, default=0, help="random_state (default 0)")


def _load_slfs(path) -> dict:
    from .io import load_slfs
    try:
        return load_slfs(path)
    except ValueError as e:   # e.g. a .npy of the wrong dtype: say which file it was
        raise ValueError(e if str(path) in str(e) else f"{path}: {e}") from None


def _one_slf(path, name=None):
    slfs = _load_slfs(path)
    if name is not None:
        if name not in slfs:
            raise ValueError(f"{path}: no object {name!r}; it holds {', '.join(slfs)}")
        return slfs[name]
    if len(slfs) != 1:
        raise ValueError(f"{path} holds {len(slfs)} objects ({', '.join(slfs)}): choose one with --object")
    return next(iter(slfs.values()))


def cmd_encode(args) -> int:
    """One object: a .slfc file; several (and no --object): a scene file holding each."""
    from . import container
    from .scene import pack_scene
    slfs = {args.object: _one_slf(args.input, args.object)} if args.object else _load_slfs(args.input)
    codec = _codec_from_args(args)
    parts, raw = {}, 0
    t = time.perf_counter()
    for name, slf in slfs.items():
        parts[name] = codec.encode(slf, progress=not args.quiet)
        raw += slf.nbytes
        print(f"  {name}: {len(parts[name])} bytes, ratio {slf.nbytes / len(parts[name]):.1f}:1, "
              f"{codec.stats_['mean_count']:.2f} coefficients per texel")
    dt = time.perf_counter() - t
    data = next(iter(parts.values())) if len(parts) == 1 else pack_scene(parts)
    container.save(args.output, data)
    print(f"{args.output}: {len(parts)} object(s), {len(data)} bytes, ratio {raw / len(data):.1f}:1, "
          f"encoded in {dt:.2f} s")
    return 0


def cmd_decode(args) -> int:
    from . import container, io
    from .scene import decode_scene
    slfs = decode_scene(container.load(args.input))
    io.save_slfs(args.output, slfs)
    for name, slf in slfs.items():
        print(f"{args.output}: {name}: {slf}")
    return 0


def _object_info(data) -> dict:
    from . import container
    from .codecs import decode
    d = container.describe(data)
    h = d["header"]
    info = {"bytes": len(data), "format_version": d["version"], "codec": h.get("codec"), "texels": h.get("n_texels"),
            "hrdf": f"{h.get('m1')}x{h.get('m2')}x{h.get('channels')}", "atlas": h.get("atlas_shape"),
            "sections": [{k: s[k] for k in ("name", "dtype", "shape", "raw_bytes", "stored_bytes", "compression")}
                         for s in d["sections"]]}
    counts = container.unpack(data)[1].get("count")
    if counts is not None and counts.size:
        info["coefficients"] = {"total": int(counts.sum()), "mean": float(counts.mean()), "max": int(counts.max()),
                                "zero_texels": int((counts == 0).sum())}
    slf = decode(data)
    info["raw_bytes"] = slf.nbytes
    info["ratio"] = round(slf.nbytes / len(data), 2)
    return info, slf


def cmd_info(args) -> int:
    from . import container
    from .metrics import snr_db
    from .scene import unpack_scene
    data = container.load(args.input)
    objects = {}
    originals = _load_slfs(args.original) if args.original else {}
    if args.object and args.object not in originals:
        raise ValueError(f"{args.original}: no object {args.object!r}")
    for name, part in unpack_scene(data).items():
        info, slf = _object_info(part)
        orig = originals.get(args.object or name)
        if orig is None and len(originals) == 1:
            orig = next(iter(originals.values()))
        if orig is not None:
            if orig.radiance.shape != slf.radiance.shape:
                raise ValueError(f"{args.original}: {name} has shape {orig.radiance.shape}, the file {slf.radiance.shape}")
            info["snr_db"] = round(snr_db(orig.radiance[orig.mask], slf.radiance[slf.mask]), 3)
        objects[name] = info
    total = {"file": str(args.input), "bytes": len(data), "objects": objects,
             "ratio": round(sum(i["raw_bytes"] for i in objects.values()) / len(data), 2)}
    if args.json:
        print(json.dumps(total, indent=2))
        return 0
    print(f"{total['file']}: {total['bytes']} bytes, {len(objects)} object(s), ratio {total['ratio']}:1")
    for name, info in objects.items():
        print(f"{name}: {info['bytes']} bytes, codec {info['codec'].get('id') if info['codec'] else '?'}, "
              f"format v{info['format_version']}, {info['texels']} texels of {info['hrdf']}, ratio {info['ratio']}:1"
              + (f", SNR {info['snr_db']} dB" if "snr_db" in info else ""))
        for s in info["sections"]:
            print(f"  {s['name']:<18} {s['dtype']:<8} {str(tuple(s['shape'])):<16} {s['raw_bytes']:>10} raw "
                  f"{s['stored_bytes']:>10} stored ({s['compression']})")
        if "coefficients" in info:
            c = info["coefficients"]
            print(f"  coefficients: {c['total']} in all, {c['mean']:.2f} per texel, at most {c['max']}, "
                  f"{c['zero_texels']} texels with none")
    return 0


def cmd_demo(args) -> int:
    from .demo import run_demo
    return run_demo(args)


class _Parser(argparse.ArgumentParser):
    """argparse with usage errors as one line on stderr (exit code 2), like every other error."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    from ._version import __version__
    p = _Parser(prog="slfcl", description="Surface light fields: capture, compress (CEOB), render.")
    p.add_argument("--version", action="version", version=f"slfcl {__version__}")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

    e = sub.add_parser("encode", help="compress an SLF file (.exr, .npz, .npy) into a .slfc file "
                                      "(a scene file when it holds several objects)")
    e.add_argument("input")
    e.add_argument("-o", "--output", required=True)
    e.add_argument("--object", help="encode only this object of a multi-object SLF file")
    e.add_argument("-q", "--quiet", action="store_true", help="no progress bars")
    _add_codec_options(e)
    e.set_defaults(func=cmd_encode)

    d = sub.add_parser("decode", help="decode a .slfc file into an SLF file (.exr, .npz, .npy)")
    d.add_argument("input")
    d.add_argument("-o", "--output", required=True)
    d.set_defaults(func=cmd_decode)

    i = sub.add_parser("info", help="sizes by section, coefficient statistics, ratio; SNR with --original")
    i.add_argument("input")
    i.add_argument("--original", help="the uncompressed SLF, to report the SNR")
    i.add_argument("--object", help="object of the original file")
    i.add_argument("--json", action="store_true")
    i.set_defaults(func=cmd_info)

    m = sub.add_parser("demo", help="the whole chain on a built-in scene, with its figures")
    m.add_argument("-o", "--output", default="slfcl-out", help="output folder (default slfcl-out)")
    m.add_argument("--quick", action="store_true", help="a small run, for tests")
    m.add_argument("--synthetic", action="store_true", help="use the built-in synthetic SLF (no renderer needed)")
    m.add_argument("-q", "--quiet", action="store_true", help="no progress bars")
    m.set_defaults(func=cmd_demo)

    from .capture import cli as capture_cli
    from . import render, report
    capture_cli.register(sub)
    render.register(sub)
    report.register(sub)
    return p


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (ValueError, TypeError, OSError, RuntimeError, MemoryError) as e:   # FormatError is a ValueError
        msg = " ".join(str(e).split()) or type(e).__name__   # one line, whatever the message holds
        print(f"slfcl {args.command}: error: {msg}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"slfcl {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
