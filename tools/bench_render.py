#!/usr/bin/env python
"""Shading speed at 1280x720 on the built-in teapot scene, measured in one run.

shade_ms        EOB shading kernel time per frame (OpenCL profiling events, best of --repeat): the
                cell-cache shader's launches together (slfcl.render, cells.cl)
shade_wall_ms   shade_ms + host_ms, the median over --repeat frames of each frame's wall time less
                its kernel time (on a CPU device the kernels read the G-buffer's arrays and write the
                returned frame in place; elsewhere uploads and the read-back); wall_vs_kernel =
                shade_wall_ms / shade_ms (goal <= 1.3 at 1280x720)
single_pass_ms  the single-pass EOB shader (shade.cl + eob_shade.cl) on the same view; cells_speedup
                = single_pass_ms / shade_ms
floor_ms        gbuffer_copy kernel: reads the same G-buffer, writes the same frame (memory floor)
                at the same pixels (the object pixels: every shader skips the background)
shade_vs_floor  floor_ms / shade_ms (1 = shading as fast as just moving the pixels)
shade_vs_raw    shade_ms / shade_raw_ms (the uncompressed-SLF shader on the same view; goal <= 1);
                pass_vs_raw: the cache's per-pixel pass alone / shade_raw_ms, and cache_passes_ms the
                cache's other passes (sample, need, decode, missed), both of one frame: shade_vs_raw
                is about pass_vs_raw + cache_passes_ms / shade_raw_ms, and the per-pixel pass does
                the raw shader's interpolation (footprint.cl) plus a window lookup per texel
mpix_per_s      megapixels shaded per second;  fps = 1000 / shade_ms
Also the uncompressed-SLF shader (shade_raw) on the same view, for comparison.

Usage: python tools/bench_render.py [--scene-file scene.slfc --gbuffer view.exr [--slf slfs.exr] | --synthetic [--texels N]] [--block B]
                                    [--repeat 5] [--save PREFIX]
--slf adds the uncompressed SLFs of the scene file (for shade_raw_ms); --save writes what a default
or --synthetic run made and coded (PREFIX.slfc, PREFIX.gbuffer.exr, PREFIX.slf.exr) so later runs
can skip it.
--block B codes with EOBCodec(block=B) (default 1).
--synthetic shades the synthetic glossy SLF (--texels N: N x N texels, 64 by default; 16 x 16 x 3,
default EOBCodec) on a 1280x720 view of its atlas (no renderer needed); a large N makes a raw SLF
that no cache of the machine holds (N = 256: 201 MB).
Without files it captures builtin:teapot at 16x16 directions, 16 spp (a minute), encodes it with
the default EOBCodec and makes a 1280x720 G-buffer of its first orbit view.
"""
import argparse
import time

import numpy as np

from slfcl import container, io
from slfcl.render import Renderer
from slfcl.scene import unpack_scene


def kernel_ms(renderers: dict, gb, repeat) -> tuple[dict, dict, dict]:
    """Per renderer: the best frame's kernel ms and its passes, and the median host ms (wall -
    kernel) over the frames; the launches interleaved round by round (the machine's load then
    weighs on all of them alike: the ratios are what this tool reports)."""
    best = {k: float("inf") for k in renderers}
    passes = {}
    walls = {k: [] for k in renderers}
    for r in renderers.values():
        r.render(gb)                                  # warm-up
    for _ in range(repeat):
        for k, r in renderers.items():
            r.render(gb)
            if r.timing["kernel_ms"] < best[k]:
                best[k], passes[k] = r.timing["kernel_ms"], dict(r.timing["passes_ms"])
            walls[k].append(r.timing["wall_ms"] - r.timing["kernel_ms"])
    return best, passes, {k: float(np.median(v)) for k, v in walls.items()}


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scene-file")
    ap.add_argument("--gbuffer")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--synthetic", action="store_true")
    ap.add_argument("--texels", type=int, default=64, help="--synthetic: an atlas of N x N texels (default 64)")
    ap.add_argument("--slf")
    ap.add_argument("--save")
    ap.add_argument("--block", default=1, type=lambda v: v if v == "auto" else int(v), help="--synthetic and the default scene: EOBCodec(block=B), B an int "
                    "or auto (a block file's texels sum their block's bands: eob_shade.cl's SEGMENTS)")
    a = ap.parse_args()
    slfs = None
    if a.synthetic:
        import slfcl
        from slfcl.gbuffer import GBuffer
        from slfcl.synthetic import glossy_slf
        if a.texels < 1:
            ap.error(f"--texels must be >= 1, not {a.texels}")
        slfs = {"synthetic": glossy_slf(a.texels, a.texels, 16, 16)}
        parts = {"synthetic": slfcl.EOBCodec(block=a.block).encode(slfs["synthetic"], progress=False)}
        h, w = 720, 1280
        y, x = np.mgrid[0:h, 0:w]
        th = np.radians(60) * (x / w)
        d = np.stack([np.sin(th), 0.2 * np.ones_like(th), np.cos(th)], axis=-1)
        gb = GBuffer(np.zeros((h, w), int), np.stack([(x + 0.5) / w, (y + 0.5) / h], axis=-1),
                     d / np.linalg.norm(d, axis=-1, keepdims=True), ["synthetic"])
    elif a.scene_file and a.gbuffer:
        parts = unpack_scene(container.load(a.scene_file))
        gb = io.load_gbuffer(a.gbuffer)
        if a.slf:
            slfs = io.load_slfs(a.slf)
    else:
        import slfcl
        from slfcl.capture import capture_gbuffer, capture_slf, load_scene, orbit_cameras
        scene = load_scene("builtin:teapot", texels=32)
        t = time.perf_counter()
        slfs = capture_slf(scene, angular=(16, 16), spp=16, progress=False)
        print(f"capture_s: {time.perf_counter() - t:.1f}")
        t = time.perf_counter()
        parts = {k: slfcl.EOBCodec(block=a.block).encode(v, progress=False) for k, v in slfs.items()}
        print(f"encode_s: {time.perf_counter() - t:.1f}")
        gb = capture_gbuffer(scene, orbit_cameras(scene, n=1, width=1280, height=720)[0], objects=list(slfs))
    if a.save and not a.scene_file:
        from slfcl.scene import pack_scene
        container.save(a.save + ".slfc", pack_scene(parts))
        io.save_gbuffer(a.save + ".gbuffer.exr", gb)
        io.save_slfs(a.save + ".slf.exr", slfs)
    eob = Renderer(parts)
    print(f"device: {eob.rt.device.name}")
    print(f"view: {gb.shape[1]}x{gb.shape[0]}, {gb.coverage * 100:.0f} % of pixels on objects")
    counts = eob.tables["records"][:, 2]
    print(f"coefficients_per_texel: {counts.mean():.2f} (max {counts.max()})")
    rt = eob.rt
    copy = rt.kernel(("bench.cl",), "gbuffer_copy", {"NC": eob.channels})
    n = int(np.prod(gb.shape))
    pix, lists, _ = eob._pixels(gb)
    bufs = pix[:3]                      # object slots, uv, view directions: what every shader reads
    d_list, n_list = lists["pixels"]    # of the pixels every shader shades
    out = rt.empty(n * eob.channels * 4)

    def floor_once():
        ev = rt.launch(copy, n_list, *bufs, d_list, np.int32(n_list), np.int32(n), out)
        ev.wait()
        return 1e-6 * (ev.profile.end - ev.profile.start)
    floor_once()
    floor = min(floor_once() for _ in range(a.repeat))
    rs = {"eob": eob, "single": Renderer(parts, cell_cache=False)}
    if slfs is not None:
        rs["raw"] = Renderer(slfs)
    ms, best_passes, host = kernel_ms(rs, gb, a.repeat)
    shade, single = ms["eob"], ms["single"]
    wall = shade + host["eob"]
    passes = best_passes["eob"]                       # the best frame's (shade_ms is their sum)
    raw = ms.get("raw")
    print(f"shade_wall_ms: {wall:.2f}")
    print(f"host_ms: {host['eob']:.2f}")
    print(f"wall_vs_kernel: {wall / shade:.2f}")
    print("passes_ms: " + ", ".join(f"{k} {v:.2f}" for k, v in passes.items()) + f"  ({eob.cache_stats})")
    print(f"single_pass_ms: {single:.2f}")
    print(f"cells_speedup: {single / shade:.2f}")
    print(f"floor_ms: {floor:.3f}")
    print(f"fps: {1e3 / shade:.1f}")
    print(f"shade_ms: {shade:.2f}")
    print(f"shade_vs_floor: {floor / shade:.3f}")
    print(f"mpix_per_s: {n / shade / 1e3:.1f}")
    if raw is not None:
        print(f"shade_raw_ms: {raw:.2f}")
        print(f"shade_vs_raw: {shade / raw:.2f}")
        others = sum(v for k, v in passes.items() if k != "shade")
        print(f"pass_vs_raw: {passes['shade'] / raw:.2f}")
        print(f"cache_passes_ms: {others:.2f}")


if __name__ == "__main__":
    main()
