"""``slfcl info``: sizes by section, coefficient statistics, ratio; SNR against the original."""
from __future__ import annotations

import json

import numpy as np

from .common import load_slfs


def _object_info(data) -> dict:
    from .. import container
    from ..codecs import decode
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
    info["texels"] = slf.n_valid            # the valid ones, as every other step counts them
    info["atlas_texels"] = slf.n_texels
    info["raw_bytes"] = slf.nbytes
    info["ratio"] = round(slf.nbytes / len(data), 2)
    return info, slf


def cmd_info(args) -> int:
    from .. import container
    from ..metrics import snr_db
    from ..scene import unpack_scene
    data = container.load(args.input)
    objects = {}
    originals = load_slfs(args.original) if args.original else {}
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
            if not np.array_equal(orig.mask, slf.mask) or not np.array_equal(orig.texels[orig.mask], slf.texels[slf.mask]):
                diff = np.flatnonzero(orig.mask != slf.mask)
                at = f" (first at texel {int(diff[0])})" if diff.size else ""
                raise ValueError(f"{args.original}: the valid texels of {name} are not the file's: "
                                 f"{orig.n_valid} vs {slf.n_valid} valid{at}, or at other atlas positions")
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
              f"format v{info['format_version']}, {info['texels']} valid texels (of {info['atlas_texels']}) of "
              f"{info['hrdf']}, ratio {info['ratio']}:1"
              + (f", SNR {info['snr_db']} dB" if "snr_db" in info else ""))
        for s in info["sections"]:
            print(f"  {s['name']:<18} {s['dtype']:<8} {str(tuple(s['shape'])):<16} {s['raw_bytes']:>10} raw "
                  f"{s['stored_bytes']:>10} stored ({s['compression']})")
        if "coefficients" in info:
            c = info["coefficients"]
            print(f"  coefficients: {c['total']} in all, {c['mean']:.2f} per texel, at most {c['max']}, "
                  f"{c['zero_texels']} texels with none")
    return 0


def register(sub) -> None:
    i = sub.add_parser("info", help="sizes by section, coefficient statistics, ratio; SNR with --original")
    i.add_argument("input")
    i.add_argument("--original", help="the uncompressed SLF, to report the SNR")
    i.add_argument("--object", help="object of the original file")
    i.add_argument("--json", action="store_true", help="print the figures as JSON (a flag, no value)")
    i.set_defaults(func=cmd_info)
