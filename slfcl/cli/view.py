"""``slfcl view``: a .slfc shaded per pixel in the browser (WebGL2), served on 127.0.0.1 or
written to a folder any static server serves (slfcl.view)."""
from __future__ import annotations

import sys


def _camera(text):
    if text is None:
        return None
    try:
        v = [float(x) for x in text.split(",")]
    except ValueError:
        raise ValueError(f"--camera must be ox,oy,oz,tx,ty,tz,fov; got {text!r}") from None
    if len(v) != 7:
        raise ValueError(f"--camera needs 7 numbers ox,oy,oz,tx,ty,tz,fov; got {len(v)}")
    if not 0 < v[6] < 180:
        raise ValueError(f"--camera fov must be in (0, 180) degrees, got {v[6]}")
    return {"origin": v[:3], "target": v[3:6], "up": [0.0, 0.0, 1.0], "fov": v[6]}


def _texels(text):
    if text is None:
        return None
    try:
        if "x" in text.lower():
            r, c = (int(x) for x in text.lower().split("x"))
            return (r, c)
        return int(text)
    except ValueError:
        raise ValueError(f"--texels must be N or ROWSxCOLS, got {text!r}") from None


def cmd_view(args) -> int:
    from ..view import export
    from ..view.server import ViewServer
    files = export.view_files(args.input, scene=args.scene, texels=_texels(args.texels), gbuffer=args.gbuffer,
                              camera=_camera(args.camera))
    if args.export:
        out = export.write_folder(args.export, files)
        print(f"wrote {out}/ ({len(files)} files, {sum(len(b) for b in files.values()) / 1e6:.1f} MB): serve it "
              f"with `python -m http.server -d {out}` and open http://127.0.0.1:8000/index.html (?hud=0: the canvas only)")
        return 0
    srv = ViewServer(files, port=args.port).start()
    url = srv.url + "index.html"
    print(f"slfcl view: serving on {url} (Ctrl-C stops)", flush=True)
    if args.open:
        import webbrowser
        webbrowser.open(url)
    try:
        srv.thread.join()
    except KeyboardInterrupt:
        print("slfcl view: stopped", file=sys.stderr)
    finally:
        srv.stop()
    return 0


def register(sub) -> None:
    p = sub.add_parser("view", help="shade .slfc files in the browser (WebGL2): orbit view, deferred G-buffer view")
    p.add_argument("input", nargs="+", help=".slfc files (one object each, or scene files; an SLF .exr/.npz shows "
                                                "uncompressed); several show side by side at one camera")
    p.add_argument("--scene", default=None, help="the meshes: builtin:NAME, a Mitsuba XML file or a .obj/.ply "
                                                 "with the capture's UVs (the orbit view)")
    p.add_argument("--texels", default=None, help="the capture's --texels (the atlas the scene's uv index)")
    p.add_argument("--gbuffer", default=None, help="G-buffer .exr of `slfcl gbuffer` (the deferred view)")
    p.add_argument("--camera", default=None, help="ox,oy,oz,tx,ty,tz,fov: the orbit view's first camera "
                                                  "(default: the G-buffer's or the scene's)")
    p.add_argument("--port", type=int, default=8765, help="port on 127.0.0.1 (default 8765; 0: any free one)")
    p.add_argument("--export", default=None, metavar="DIR", help="write the page and its data to DIR instead of serving")
    p.add_argument("--open", action="store_true", help="open the page in the default browser")
    p.set_defaults(func=cmd_view)
