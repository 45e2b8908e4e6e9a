"""``slfcl encode``: an SLF file into a .slfc file (a scene file when it holds several objects)."""
from __future__ import annotations

import time

from ..eob_codec import EOBCodec
from .common import load_slfs, one_slf
from .options import add_codec_options, codec_from_args


def cmd_encode(args) -> int:
    """One object: a .slfc file; several (and no --object): a scene file holding each."""
    from .. import container
    from ..scene import pack_scene
    slfs = {args.object: one_slf(args.input, args.object)} if args.object else load_slfs(args.input)
    codec = codec_from_args(EOBCodec, args)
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


def register(sub) -> None:
    e = sub.add_parser("encode", help="compress an SLF file (.exr, .npz, .npy) into a .slfc file "
                                      "(a scene file when it holds several objects)")
    e.add_argument("input")
    e.add_argument("-o", "--output", required=True)
    e.add_argument("--object", help="encode only this object of a multi-object SLF file")
    e.add_argument("-q", "--quiet", action="store_true", help="no progress bars")
    add_codec_options(e, EOBCodec)
    e.set_defaults(func=cmd_encode)
