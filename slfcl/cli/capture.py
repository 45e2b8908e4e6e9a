"""``slfcl capture`` and ``slfcl gbuffer`` (:mod:`slfcl.capture`). ``register(subparsers)`` adds
both; each handler returns an exit code and raises ValueError on bad input (the main prints it as
one line, exit 2). Outputs are written atomically, only after everything has been computed."""
from __future__ import annotations

from pathlib import Path


MAX_SIDE, MAX_PIXELS = 16384, 1 << 25      # a G-buffer of 32 M pixels holds 0.8 GB of planes
MAX_TEXELS = 4096                           # texels along an atlas side


def _size(text):
    try:
        w, h = (int(x) for x in text.lower().split("x"))
    except ValueError:
        raise ValueError(f"--size must look like 320x240, got {text!r}") from None
    if w < 1 or h < 1:
        raise ValueError(f"--size must be at least 1x1, got {text!r}")
    if w > MAX_SIDE or h > MAX_SIDE or w * h > MAX_PIXELS:
        raise ValueError(f"--size {w}x{h} exceeds {MAX_SIDE} pixels a side or {MAX_PIXELS} pixels in all")
    return w, h


def _texels(text):
    if text is None:
        return None
    t = str(text).lower()
    try:
        if "x" in t:
            r, c = (int(x) for x in t.split("x"))
            out = (r, c)
        else:
            out = int(t)
    except ValueError:
        raise ValueError(f"--texels must be N or ROWSxCOLS, got {text!r}") from None
    if any(v < 1 or v > MAX_TEXELS for v in (out if isinstance(out, tuple) else (out,))):
        raise ValueError(f"--texels must lie in [1, {MAX_TEXELS}], got {text!r}")
    return out


def _check_run(args):
    from .common import check_number
    check_number("--spp", getattr(args, "spp", None), 1, 1 << 20, integer=True)
    check_number("--workers", getattr(args, "workers", None), 1, 1024, integer=True)
    check_number("--orbit", getattr(args, "orbit", None), 1, 1000, integer=True)
    check_number("--reference-spp", getattr(args, "reference_spp", None), 0, 1 << 20, integer=True)


def cmd_capture(args) -> int:
    from ..capture import capture_slf, load_scene
    from ..capture.scenes import DEFAULT_TEXELS
    from ..capture.trace import _check_angular
    from ..io import save_slfs
    from .common import check_output
    out = check_output(args.output, (".exr", ".npz"), "capture output")
    _check_run(args)
    angular = _check_angular(args.angular)
    texels = _texels(args.texels)
    scene = load_scene(args.scene, texels=DEFAULT_TEXELS if texels is None else texels, objects=args.objects)
    slfs = capture_slf(scene, objects=args.objects, angular=angular, spp=args.spp, seed=args.seed,
                       progress=not args.quiet, workers=getattr(args, "workers", None),
                       scheduler=getattr(args, "scheduler", None))
    save_slfs(out, slfs)
    for k, s in slfs.items():
        print(f"{k}: {s.n_valid} texels of a {s.atlas_shape[0]}x{s.atlas_shape[1]} atlas, "
              f"{s.angular_shape[0]}x{s.angular_shape[1]} directions")
    print(f"wrote {out}")
    return 0


def cmd_gbuffer(args) -> int:
    from ..capture import Camera, capture_gbuffer, load_scene, orbit_cameras, render_reference
    from ..capture.scenes import DEFAULT_TEXELS
    from ..io import save_frame, save_gbuffer
    from .common import check_output
    out = check_output(args.output, (".exr",), "gbuffer output")
    _check_run(args)
    size = _size(args.size) if args.size else None
    texels = _texels(args.texels)
    if args.camera and args.orbit is not None:
        raise ValueError("give --camera or --orbit, not both")
    if args.orbit is not None and args.orbit < 1:
        raise ValueError(f"--orbit needs at least 1 view, got {args.orbit}")
    if args.reference_spp is not None and args.reference_spp < 0:
        raise ValueError(f"--reference-spp must be >= 0, got {args.reference_spp}")
    cam_values = None
    if args.camera:
        try:
            cam_values = [float(x) for x in args.camera.split(",")]
        except ValueError:
            raise ValueError(f"--camera must be ox,oy,oz,tx,ty,tz,fov; got {args.camera!r}") from None
        if len(cam_values) != 7:
            raise ValueError(f"--camera needs 7 numbers ox,oy,oz,tx,ty,tz,fov; got {len(cam_values)}")
    scene = load_scene(args.scene, texels=DEFAULT_TEXELS if texels is None else texels, objects=args.objects)
    w, h = size or (320, 240)
    if cam_values:
        cams = [Camera(tuple(cam_values[:3]), tuple(cam_values[3:6]), scene.up, cam_values[6], w, h)]
    elif args.orbit is not None:
        cams = orbit_cameras(scene, n=args.orbit, width=w, height=h)
    else:
        cams = [Camera.from_scene(scene)]
        if size:
            c = cams[0]
            cams = [Camera(c.origin, c.target, c.up, c.fov, w, h)]
    results = []
    for k, cam in enumerate(cams):  # compute everything first, then write
        gb = capture_gbuffer(scene, cam, objects=args.objects)
        ref = render_reference(scene, cam, spp=args.reference_spp) if args.reference_spp else None
        results.append((gb, ref))
    for k, (gb, ref) in enumerate(results):
        p = out if len(results) == 1 else out.with_name(f"{out.stem}_{k:03d}{out.suffix}")
        save_gbuffer(p, gb)
        msg = f"wrote {p} ({gb.coverage * 100:.0f} % covered)"
        if ref is not None:
            fp = p.with_name(p.stem + "_reference.exr")
            save_frame(fp, ref)
            msg += f", {fp} and its .png"
        print(msg)
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser("capture", help="path-trace surface light fields of a Mitsuba scene")
    p.add_argument("scene", help="builtin:teapot | builtin:teapot-glossy | builtin:spheres | scene.xml")
    p.add_argument("-o", "--output", required=True, help="output .exr (one part per object) or .npz")
    p.add_argument("--objects", nargs="+", default=None,
                   help="Mitsuba ids (default: every shape that is not an emitter; an analytic sphere, rectangle, "
                        "disk or cylinder is tessellated on its own uv chart)")
    p.add_argument("--texels", default=None, help="texels along each object's longest side, or ROWSxCOLS")
    p.add_argument("--angular", default="16x16", help="directions per HRDF, M1xM2 (default 16x16)")
    p.add_argument("--spp", type=int, default=64, help="samples per direction cell and texel (default 64)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--quiet", action="store_true", help="no progress bar (a flag: give it, no value)")
    p.add_argument("--workers", type=int, default=None, help="run on a local Dask cluster of N processes")
    p.add_argument("--scheduler", default=None, help="run on the Dask cluster at ADDRESS (tcp://host:8786)")
    p.set_defaults(func=cmd_capture)
    g = subparsers.add_parser("gbuffer", help="G-buffer (and path-traced reference) of a view")
    g.add_argument("scene")
    g.add_argument("-o", "--output", required=True, help="output .exr (with --orbit: NAME_000.exr, ...)")
    g.add_argument("--objects", nargs="+", default=None, help="ids, in the order of the SLF file's parts")
    g.add_argument("--texels", default=None, help="the capture's --texels (the atlas the uv refer to)")
    g.add_argument("--camera", default=None, help="ox,oy,oz,tx,ty,tz,fov (horizontal fov in degrees)")
    g.add_argument("--orbit", type=int, default=None, help="N views around the scene's objects")
    g.add_argument("--reference-spp", type=int, default=None, help="also path-trace a reference frame")
    g.add_argument("--size", default=None, help="WxH (default: the scene camera's, or 320x240)")
    g.set_defaults(func=cmd_gbuffer)
