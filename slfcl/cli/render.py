"""``slfcl render``: shade compressed (or uncompressed) SLFs per pixel of G-buffers."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..render import Renderer


def _gbuffer_paths(path: Path, orbit):
    if orbit is None:
        return [path]
    if orbit < 1:
        raise ValueError(f"--orbit needs at least 1 view, got {orbit}")
    paths = [path.with_name(f"{path.stem}_{k:03d}{path.suffix}") for k in range(orbit)]
    for p in paths:
        if not p.is_file():
            raise ValueError(f"{p}: no such G-buffer (slfcl gbuffer --orbit {orbit} writes them)")
    return paths


def cmd_render(args) -> int:
    from .. import container, io
    from ..gbuffer import check_matches
    from ..scene import unpack_scene
    from .common import check_number, check_output
    # Arguments and the output first, then the inputs, all before the long work.
    out = check_output(args.output, (".exr", ".png"), "render output (.exr, with a .png beside it)")
    check_number("--exposure", args.exposure, 0, lo_open=True)
    check_number("--lod", args.lod, 1, 65536, integer=True)
    objects, atlases = {}, {}
    for f in args.input:
        for name, data in unpack_scene(container.load(f)).items():
            if name in objects:
                raise ValueError(f"{f}: object {name!r} is given twice")
            objects[name] = data
            atlases[name] = tuple(container.describe(data)["header"].get("atlas_shape") or ())
    views = _gbuffer_paths(Path(args.gbuffer), args.orbit)
    gbs = [io.load_gbuffer(p) for p in views]
    for p, gb in zip(views, gbs):
        check_matches(gb, atlases, str(p))
    renderer = Renderer(objects)
    if args.lod is not None:
        bound = renderer.lod_error_bound(args.lod)      # ValueError: nothing to cap, or the codec declares no bound
        print(f"lod {args.lod}: at most {args.lod} coefficients per texel; coded-HRDF error bound per texel "
              f"(Frobenius) mean {bound.mean() if bound.size else 0.0:.4g}, max {bound.max(initial=0.0):.4g}")
    frames, kernel_ms, wall_ms = [], [], []
    for k, gb in enumerate(gbs):
        renderer.render(gb, lod=args.lod)   # a first run per view size pays the driver's set-up
        img = renderer.render(gb, lod=args.lod)
        frames.append(img if img.shape[2] == 3 else np.repeat(img, 3, axis=2))
        kernel_ms.append(renderer.timing["kernel_ms"])
        wall_ms.append(renderer.timing["wall_ms"])
        print(f"frame {k}: {gb.shape[1]}x{gb.shape[0]}, kernel {kernel_ms[-1]:.2f} ms, "
              f"wall {wall_ms[-1]:.2f} ms (with transfers)")
    for k, img in enumerate(frames):
        p = out.with_suffix(".exr") if len(frames) == 1 else out.with_name(f"{out.stem}_{k:03d}.exr")
        io.save_frame(p, img, exposure=args.exposure)
    print(f"mean fps: {1e3 / np.mean(kernel_ms):.1f} (kernel), {1e3 / np.mean(wall_ms):.1f} (wall)")
    return 0


def register(sub) -> None:
    p = sub.add_parser("render", help="shade compressed SLFs per pixel of a G-buffer (OpenCL)")
    p.add_argument("input", nargs="+", help=".slfc files (one object each, or scene files)")
    p.add_argument("--gbuffer", required=True, help="G-buffer .exr of `slfcl gbuffer`")
    p.add_argument("--orbit", type=int, default=None, help="render GBUFFER_000.exr ... of `slfcl gbuffer --orbit N`")
    p.add_argument("-o", "--output", required=True, help="frame .exr (a tone-mapped .png is written beside it)")
    p.add_argument("--exposure", type=float, default=1.0, help="exposure of the .png, a number > 0 (default 1)")
    p.add_argument("--lod", type=int, default=None, metavar="N",
                   help="level of detail: shade at most N coefficients per texel, the most significant "
                        "(EOB files; default all)")
    p.set_defaults(func=cmd_render)
