"""``slfcl decode``: a .slfc file (or scene file) into an SLF file (.exr, .npz, .npy)."""
from __future__ import annotations


def cmd_decode(args) -> int:
    from .. import container, io
    from ..scene import decode_scene
    from .common import check_output
    from pathlib import Path
    suffix = Path(args.output).suffix
    if suffix.lower() not in (".exr", ".npz", ".npy"):
        raise ValueError(f"{args.output}: unknown SLF file type {suffix!r} (use .exr, .npz or .npy)")
    check_output(args.output, (".exr", ".npz", ".npy"), "decode output")     # before the decode
    slfs = decode_scene(container.load(args.input))
    io.save_slfs(args.output, slfs)
    for name, slf in slfs.items():
        print(f"{args.output}: {name}: {slf}")
    return 0


def register(sub) -> None:
    d = sub.add_parser("decode", help="decode a .slfc file into an SLF file (.exr, .npz, .npy)")
    d.add_argument("input")
    d.add_argument("-o", "--output", required=True)
    d.set_defaults(func=cmd_decode)
