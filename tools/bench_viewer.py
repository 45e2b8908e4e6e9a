#!/usr/bin/env python
"""The browser viewer's speed beside the OpenCL shader's, on the same view, measured in one run.

browser_deferred_ms  ms per frame of the page's deferred mode (the WebGL2 fragment shader on the
                     view's G-buffer, then the tone-mapped blit to the canvas), median of --frames
                     frames, each waited for (a 1-pixel read-back) before the next
browser_orbit_ms     the same for the orbit view from the G-buffer's camera (the scene's meshes
                     rasterised into a G-buffer, each fragment's shading frame rebuilt, then shaded)
Every figure is the median over --frames rounds, each round one frame of each, interleaved.
opencl_kernel_ms     slfcl.render.Renderer's kernel time on the same G-buffer (OpenCL profiling;
                     its default cell-cache shader), and
opencl_wall_ms       its wall time with the host's transfers
opencl_single_pass_ms  the kernel time of its single-pass shader (shade.cl + eob_shade.cl), the
                     algorithm the page runs (no per-frame cell cache)
browser_vs_opencl    browser_deferred_ms / opencl_wall_ms
deferred_rel_l2      ||browser - Renderer|| / ||Renderer|| of the deferred frame (a check)
orbit_psnr_db        image PSNR of the orbit frame against the Renderer's (sRGB of clip(x, 0, 1),
                     peak 1, over the pixels either sees an object on)

The browser is Debian's chromium, headless, driven by Playwright: WebGL2 through its software
rasteriser (SwiftShader) by default, the machine's GPU with --gpu. The scene: builtin:teapot
captured at --texels / --angular / --spp (cached in --out), every object EOB-coded (defaults), and
CPCA at the same bytes per object for --screenshot (EOB | CPCA side by side at one camera).

Usage: python tools/bench_viewer.py [--size 1280x720] [--frames 5] [--texels 16] [--angular 8x8]
                                    [--spp 16] [--gpu] [--screenshot docs/viewer.png] [--out .bench_cache/viewer]
"""
import argparse
import statistics
import sys
import time
import warnings
from pathlib import Path

import numpy as np

import slfcl
from slfcl import io, metrics
from slfcl.render import Renderer
from slfcl.scene import pack_scene, unpack_scene
from slfcl.view import browser, export, gltf
from slfcl.view.server import ViewServer


def scene_files(args, out: Path):
    """(scene, EOB scene file bytes, CPCA scene file bytes at EOB's bytes per object)."""
    from slfcl.capture import capture_slf, load_scene
    from slfcl.rate import encode_to_size
    scene = load_scene("builtin:teapot", texels=args.texels)
    key = f"teapot_{args.texels}t_{args.angular}_{args.spp}spp"
    eob_path, cpca_path = out / f"{key}_eob.slfc", out / f"{key}_cpca.slfc"
    if eob_path.is_file() and cpca_path.is_file():
        return scene, slfcl.load(eob_path), slfcl.load(cpca_path)
    slf_path = out / f"{key}.npz"
    if slf_path.is_file():
        slfs = io.load_slfs(slf_path)
    else:
        m1, m2 = (int(x) for x in args.angular.split("x"))
        slfs = capture_slf(scene, angular=(m1, m2), spp=args.spp, progress=False)
        io.save_slfs(slf_path, slfs)
    t = time.perf_counter()
    eob = {k: slfcl.EOBCodec().encode(s) for k, s in slfs.items()}
    cpca = {k: encode_to_size(slfcl.get_codec({"id": "cpca"}), s, len(eob[k]))[0] for k, s in slfs.items()}
    print(f"encoded {len(slfs)} objects in {time.perf_counter() - t:.1f} s: EOB {sum(map(len, eob.values()))} bytes, "
          f"CPCA {sum(map(len, cpca.values()))}", file=sys.stderr)
    eob_data, cpca_data = pack_scene(eob), pack_scene(cpca)
    slfcl.save(eob_path, eob_data)
    slfcl.save(cpca_path, cpca_data)
    return scene, eob_data, cpca_data


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--size", default="1280x720")
    ap.add_argument("--frames", type=int, default=5)
    ap.add_argument("--texels", type=int, default=16)
    ap.add_argument("--angular", default="8x8")
    ap.add_argument("--spp", type=int, default=16)
    ap.add_argument("--gpu", action="store_true", help="ask chromium for the machine's GPU (default: SwiftShader)")
    ap.add_argument("--screenshot", default=None, help="write the side-by-side orbit view (EOB | CPCA) as PNG here")
    ap.add_argument("--out", default=".bench_cache/viewer", help="cache folder for the capture and the coded files")
    args = ap.parse_args(argv)
    from slfcl.capture import Camera, capture_gbuffer
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    w, h = (int(x) for x in args.size.lower().split("x"))
    scene, eob_data, cpca_data = scene_files(args, out)
    eob, cpca = unpack_scene(eob_data), unpack_scene(cpca_data)
    cam = Camera.from_scene(scene)
    cam.width, cam.height = w, h
    gb = capture_gbuffer(scene, cam, objects=list(eob))
    renderer = Renderer(eob)
    single = Renderer(eob, cell_cache=False)
    ref = renderer.render(gb)
    single.render(gb)
    glb = gltf.glb_bytes(gltf.scene_meshes(scene))
    camera = {"origin": list(cam.origin), "target": list(cam.target), "up": list(cam.up), "fov": cam.fov}
    files = export.build([("teapot_eob.slfc", eob, len(eob_data))], gbuffer=gb, glb=glb, camera=camera)
    q = ",".join(str(x) for x in (*cam.origin, *cam.target, cam.fov))
    kernel, wall, single_ms, deferred, orbit = [], [], [], [], []
    with ViewServer(files) as srv, browser.browser(gpu=args.gpu) as b:
        page = browser.open_view(b, srv.url + f"index.html?hud=0&w={w}&h={h}", width=w + 16, height=h + 16, timeout_s=600)
        renderer_name = page.evaluate("""(() => { const gl = window.slfcl.panes[0].gl;
            const e = gl.getExtension('WEBGL_debug_renderer_info');
            return e ? gl.getParameter(e.UNMASKED_RENDERER_WEBGL) : gl.getParameter(gl.RENDERER); })()""")
        img = browser.read_linear(page)[..., :3]
        rel = float(np.linalg.norm(img - ref) / np.linalg.norm(ref))
        page.evaluate("c => window.slfcl.setCamera(c)", camera)
        page.evaluate("window.slfcl.setMode('orbit')")            # compiles the orbit passes
        # Rounds of one frame of each, interleaved, so the machine's load falls on all alike.
        for _ in range(args.frames):
            renderer.render(gb)
            kernel.append(renderer.timing["kernel_ms"])
            wall.append(renderer.timing["wall_ms"])
            single.render(gb)
            single_ms.append(single.timing["kernel_ms"])
            deferred.append(page.evaluate("window.slfcl.setMode('deferred')")[0])
            orbit.append(page.evaluate("window.slfcl.setMode('orbit')")[0])
        frame = browser.read_linear(page)
        seen = (gb.object_index >= 0) | (frame[..., 3] >= 1)
        orbit_db = metrics.psnr_db(metrics.tonemap(ref)[seen], metrics.tonemap(frame[..., :3])[seen])
        page.close()
        if args.screenshot:
            side = export.build([("EOB", eob, len(eob_data)), ("CPCA, same bytes", cpca, len(cpca_data))],
                                glb=glb, camera=camera)
            with ViewServer(side) as srv2:
                shot = browser.open_view(b, srv2.url + f"index.html?mode=orbit&w=480&h=360&camera={q}",
                                         width=1000, height=470, timeout_s=600)
                err = browser.page_error(shot)
                if err:
                    raise RuntimeError(err)
                shot.screenshot(path=args.screenshot)
                print(f"wrote {args.screenshot}", file=sys.stderr)
    med = statistics.median
    print(f"view: builtin:teapot ({len(eob)} objects, {len(renderer.tables['records'])} texels of "
          f"{renderer.m1}x{renderer.m2}, EOB {len(eob_data)} bytes), {w}x{h}, {gb.coverage * 100:.0f} % object pixels; "
          f"browser WebGL: {renderer_name}; OpenCL: {renderer.rt.device.name.strip()}")
    print(f"browser_deferred_ms {med(deferred):.1f} (min {min(deferred):.1f}, {args.frames} frames)")
    print(f"browser_orbit_ms    {med(orbit):.1f} (min {min(orbit):.1f})")
    print(f"opencl_kernel_ms    {med(kernel):.1f}")
    print(f"opencl_wall_ms      {med(wall):.1f}")
    print(f"opencl_single_pass_ms {med(single_ms):.1f} (the page's algorithm: no cell cache)")
    print(f"browser_vs_opencl   {med(deferred) / med(wall):.2f}")
    print(f"deferred_rel_l2     {rel:.2e}")
    print(f"orbit_psnr_db       {orbit_db:.2f} (the orbit frame against the Renderer's, object pixels)")
    return 0


if __name__ == "__main__":
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)      # objects of the G-buffer without a light field
        sys.exit(main())
