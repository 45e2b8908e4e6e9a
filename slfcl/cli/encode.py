"""``slfcl encode``: an SLF file into a .slfc file (a scene file when it holds several objects)."""
from __future__ import annotations

import time

from ..eob import EOBCodec
from .common import load_slfs, one_slf
from .options import add_codec_options, codec_from_args


MAX_ITER = 10000     # training iterations the command line allows (each is a pass over the training HRDFs)


def _streaming(args) -> bool:
    """The streaming driver (slfcl.eob.encode_chunked) for a chunked SLF folder, or when asked for."""
    import os
    return os.path.isdir(args.input) or any(getattr(args, k) is not None
                                            for k in ("chunk_texels", "workers", "scheduler"))


def _encode_streaming(args, codec) -> dict:
    """{name: (bytes, the encode's stats)} through chunked SLFs: the input's own folder, or a chunked copy
    of each object in a temporary folder beside the output (where cluster workers sharing that
    file system read it), removed afterwards."""
    import os
    import tempfile

    from ..chunked import CHUNK_TEXELS, ChunkedSLF, write_chunked
    from ..eob import encode_chunked
    from ..tasks import check_target
    kw = dict(chunk_texels=CHUNK_TEXELS if args.chunk_texels is None else args.chunk_texels, workers=args.workers,
              scheduler=args.scheduler, progress=not args.quiet)
    check_target(args.workers, args.scheduler, None)   # before any file is written
    if os.path.isdir(args.input):
        src = ChunkedSLF(args.input)
        data = encode_chunked(src, codec, **kw)
        return {src.name or "object": (data, codec.stats_)}
    slfs = {args.object: one_slf(args.input, args.object)} if args.object else load_slfs(args.input)
    out = {}
    with tempfile.TemporaryDirectory(prefix=".slfcl-chunks-", dir=os.path.dirname(os.path.abspath(args.output))) as d:
        for i, (name, slf) in enumerate(slfs.items()):
            path = write_chunked(os.path.join(d, f"{i}.slfd"), slf)
            out[name] = (encode_chunked(path, codec, **kw), codec.stats_)
    return out


def cmd_encode(args) -> int:
    """One object: a .slfc file; several (and no --object): a scene file holding each."""
    from .. import container
    from ..scene import pack_scene
    from .common import check_number, check_output
    check_output(args.output, (".slfc",), "encode output")
    check_number("--max-iter", args.max_iter, 0, MAX_ITER, integer=True)
    codec = codec_from_args(EOBCodec, args)
    parts, raw = {}, 0
    t = time.perf_counter()
    if _streaming(args):
        done = _encode_streaming(args, codec)
        slfs = {}
    else:
        done = {}
        slfs = {args.object: one_slf(args.input, args.object)} if args.object else load_slfs(args.input)
    for name, (data, st) in done.items():
        parts[name] = data
        raw += st["raw_bytes"]
        print(f"  {name}: {len(data)} bytes, ratio {st['raw_bytes'] / len(data):.1f}:1, "
              f"{st['mean_count']:.2f} coefficients per texel (streaming, {st['chunks']} chunks), noise {st['noise']}")
    for name, slf in slfs.items():
        parts[name] = codec.encode(slf, progress=not args.quiet)
        raw += slf.nbytes
        print(f"  {name}: {len(parts[name])} bytes, ratio {slf.nbytes / len(parts[name]):.1f}:1, "
              f"{codec.stats_['mean_count']:.2f} coefficients per texel, noise {codec.stats_.get('noise')}")
    dt = time.perf_counter() - t
    data = next(iter(parts.values())) if len(parts) == 1 else pack_scene(parts)
    container.save(args.output, data)
    print(f"{args.output}: {len(parts)} object(s), {len(data)} bytes, ratio {raw / len(data):.1f}:1, "
          f"encoded in {dt:.2f} s")
    return 0


def register(sub) -> None:
    e = sub.add_parser("encode", help="compress an SLF file (.exr, .npz, .npy) or a chunked SLF folder "
                                      "(slfcl.eob.encode_chunked) into a .slfc file (a scene file when it holds several objects)")
    e.add_argument("input")
    e.add_argument("-o", "--output", required=True)
    e.add_argument("--object", help="encode only this object of a multi-object SLF file")
    e.add_argument("-q", "--quiet", action="store_true", help="no progress bars (a flag: give it, no value)")
    s = e.add_argument_group("streaming encode (slfcl.eob.encode_chunked; always for a chunked SLF folder)")
    s.add_argument("--chunk-texels", type=int, default=None,
                   help="texels read and coded per task: memory follows it, not the SLF (default 8192)")
    s.add_argument("--workers", type=int, default=None, help="run the tasks on a local Dask cluster of N processes")
    s.add_argument("--scheduler", default=None, help="run the tasks on the Dask cluster at ADDRESS (tcp://host:8786); "
                   "its workers must read the input at the same path")
    add_codec_options(e, EOBCodec)
    e.set_defaults(func=cmd_encode)
