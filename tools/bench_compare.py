#!/usr/bin/env python
"""CEOB against the baselines at equal bytes, measured in one run.

eob_minus_cpca_db   SNR(EOB) - SNR(CPCA) in dB at equal file bytes (each codec's rate knob searched
                    to within 2 % of the budget), averaged over the budgets; likewise
eob_minus_sh_db     ... against per-texel spherical harmonics, and
eob_minus_ksvd_db   ... against the learned sparse dictionary (K-SVD)
eob_vs_cpca_fps_cached  EOB shading fps / CPCA shading fps, both through the renderer's cell cache
                    (cells.cl: each codec's decode pass, the per-pixel pass shared), at equal bytes,
                    best of --repeat frames interleaved with each other on the same view, averaged over
                    the budgets; kernel time (OpenCL profiling) and, as ..._wall, the frame's wall time;
eob_vs_cpca_fps_single  the same with each codec's single-pass shader (shade.cl + eob_shade.cl /
                    cpca_shade.cl); each line also gives each image's PSNR against the raw-SLF render;
eob_minus_cpca_image_db  image PSNR(EOB) - PSNR(CPCA) on that view, each against the uncompressed
                    SLF's render by the raw-SLF shader (tone-mapped sRGB, peak 1, object pixels),
                    averaged over the budgets: a speed win that costs quality shows here;
eob_minus_cpca_converged_db  (with --converged SPP) the same against a converged capture's render
                    (independent samples): what the scene looks like, not the noisy capture
SNR: 10 log10(sum ref^2 / sum err^2) over the radiance of the valid texels (slfcl.metrics).
Codecs as in `slfcl report` (slfcl.report.default_codec: class defaults, K-SVD 64 atoms) but for the
rate knob; BLAS at one thread while encoding (slfcl.report.blas_threads).

Usage: python tools/bench_compare.py [--slf FILE [--object NAME] [--gbuffer VIEW.exr]]
                                     [--budgets 20,40] [--repeat 5] [--codecs eob,cpca,sh,ksvd]
Without --slf it captures builtin:teapot (its teapot object) at 32 texels, 16x16 directions,
--spp samples per direction (default 8; about a minute) and a 640x480 G-buffer of its first orbit
view; with --slf and no --gbuffer, the shading speed is timed on a synthetic view over the atlas.
"""
import argparse
import time
import warnings

import numpy as np

from slfcl import io
from slfcl.render import Renderer
from slfcl.report import CODEC_NAMES, budget_label, choose_object, default_codec, measure_codecs, parse_budget


def interleaved_ms(renderers: dict, gb, repeat) -> tuple[dict, dict, dict]:
    """Best kernel ms and best wall ms of each renderer, frames interleaved round by round (the
    machine's load weighs on all alike), and each renderer's image."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)      # other objects of the view shade black
        kern = {k: float("inf") for k in renderers}
        wall = dict(kern)
        images = {k: r.render(gb) for k, r in renderers.items()}    # warm-up (builds, buffers)
        for _ in range(max(1, repeat)):
            for k, r in renderers.items():
                r.render(gb)
                kern[k] = min(kern[k], r.timing["kernel_ms"])
                wall[k] = min(wall[k], r.timing["wall_ms"])
    return kern, wall, images


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--slf")
    ap.add_argument("--object")
    ap.add_argument("--gbuffer")
    ap.add_argument("--budgets", default="20,40", help="two (or more) compression ratios or byte sizes")
    ap.add_argument("--spp", type=int, default=8)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--codecs", default=",".join(CODEC_NAMES), help="the codecs compared (default all)")
    ap.add_argument("--converged", type=int, default=0, metavar="SPP",
                    help="also capture the scene at SPP samples (another seed; minutes) and give each codec's "
                         "image PSNR against that converged SLF's render (the 'conv dB' column)")
    a = ap.parse_args(argv)
    t_all = time.perf_counter()
    gb = reference = None
    if a.slf:
        name, slf = choose_object(io.load_slfs(a.slf), a.object)
        if a.gbuffer:
            gb = io.load_gbuffer(a.gbuffer)
        print(f"input: {a.slf}, object {name}")
    else:
        from slfcl.capture import capture_gbuffer, capture_slf, load_scene, orbit_cameras
        scene = load_scene("builtin:teapot", texels=32, objects=["teapot"])
        t = time.perf_counter()
        slfs = capture_slf(scene, angular=(16, 16), spp=a.spp, progress=False)
        name, slf = "teapot", slfs["teapot"]
        print(f"capture_s: {time.perf_counter() - t:.1f} (builtin:teapot, 32 texels, 16x16 directions, {a.spp} spp)")
        gb = capture_gbuffer(scene, orbit_cameras(scene, n=1, width=640, height=480)[0], objects=["teapot"])
        if a.converged:
            t = time.perf_counter()
            conv = capture_slf(scene, angular=(16, 16), spp=a.converged, seed=1, progress=False)["teapot"]
            print(f"converged_capture_s: {time.perf_counter() - t:.1f} ({a.converged} spp, seed 1)")
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", UserWarning)
                reference = Renderer({name: conv}).render(gb)
    print(f"slf: {slf}, raw {slf.nbytes} B")
    budgets = [parse_budget(b) for b in a.budgets.split(",")]
    codecs = {c: default_codec(c) for c in a.codecs.split(",")}
    rows, extras = measure_codecs(slf, name, codecs, budgets, gb=gb, reference=reference, repeat=a.repeat,
                                  progress=False, keep_images=False)
    view = extras["gb"]
    print(f"view: {view.shape[1]}x{view.shape[0]} {'G-buffer' if gb is not None else 'synthetic over the atlas'}, "
          f"raw-SLF shader {extras['raw']['shade_ms']:.2f} ms")
    print(f"{'codec':<6} {'budget':>8} {'bytes':>9} {'ratio':>6} {'SNR dB':>7} {'enc s':>7} {'dec s':>7} "
          f"{'shade ms':>8} {'1-pass':>7} {'img dB':>7} {'conv dB':>7} shader  settings / status")

    def num(v, f):
        return f"{v:{f}}" if isinstance(v, (int, float)) else f"{'-':>{f.split('.')[0]}}"
    for r in rows:
        if r["status"].startswith("ok"):
            print(f"{r['codec']:<6} {r['budget']:>8} {r['bytes']:>9} {r['ratio']:>6.1f} {r['snr_db']:>7.2f} "
                  f"{r['encode_s']:>7.2f} {r['decode_s']:>7.3f} {r['shade_ms']:>8.2f} "
                  f"{num(r.get('single_pass_ms'), '7.2f')} {num(r.get('psnr_vs_raw_db'), '7.2f')} "
                  f"{num(r.get('image_psnr_db'), '7.2f')} {r['shader']:<6}  {r['settings']}"
                  + ("" if r["status"] == "ok" else f"  [{r['status']}]"))
        else:
            print(f"{r['codec']:<6} {r['budget']:>8}  {r['status']}")
    by = {(r["codec"], r["budget"]): r for r in rows if r["status"].startswith("ok")}
    labels = [budget_label(*b) for b in budgets]
    figures = {}
    for other in ("cpca", "sh", "ksvd"):
        d = [by[("eob", b)]["snr_db"] - by[(other, b)]["snr_db"] for b in labels if ("eob", b) in by and (other, b) in by]
        figures[f"eob_minus_{other}_db"] = float(np.mean(d)) if len(d) == len(labels) else float("nan")
    # The speed ratios from frames interleaved round by round (the table's times were taken one
    # codec after the other, while the machine's load changed), on the rows' own files.
    from slfcl.report.measure import image_psnr
    ratios = {k: [] for k in ("cached", "cached_wall", "single", "single_wall")}
    for b in labels:
        if ("eob", b) not in by or ("cpca", b) not in by:
            continue
        files = {c: extras["files"][(c, b)] for c in ("eob", "cpca")}
        rs = {f"{c}_{m}": Renderer({name: files[c]}, cell_cache=m == "cached") for c in ("eob", "cpca")
              for m in ("cached", "single")}
        assert rs["eob_cached"].cell_cache and rs["cpca_cached"].cell_cache
        kern, wall, images = interleaved_ms(rs, view, a.repeat)
        psnr = {k: image_psnr(extras["raw_image"], img, extras["fg"]) for k, img in images.items()} \
            if extras.get("raw_image") is not None else {}
        print(f"interleaved at {b} (eob {len(files['eob'])} B, cpca {len(files['cpca'])} B): " + ", ".join(
            f"{k} {kern[k]:.2f} ms kernel / {wall[k]:.2f} wall" + (f" / {psnr[k]:.2f} dB" if k in psnr else "")
            for k in rs))
        for m in ("cached", "single"):
            ratios[m].append(kern[f"cpca_{m}"] / kern[f"eob_{m}"])
            ratios[m + "_wall"].append(wall[f"cpca_{m}"] / wall[f"eob_{m}"])
    for k, v in ratios.items():
        figures[f"eob_vs_cpca_fps_{k}"] = float(np.mean(v)) if len(v) == len(labels) else float("nan")
    d = [by[("eob", b)]["psnr_vs_raw_db"] - by[("cpca", b)]["psnr_vs_raw_db"] for b in labels
         if ("eob", b) in by and ("cpca", b) in by and by[("eob", b)].get("psnr_vs_raw_db") is not None]
    figures["eob_minus_cpca_image_db"] = float(np.mean(d)) if len(d) == len(labels) else float("nan")
    if reference is not None:
        d = [by[("eob", b)]["image_psnr_db"] - by[("cpca", b)]["image_psnr_db"] for b in labels
             if ("eob", b) in by and ("cpca", b) in by]
        figures["eob_minus_cpca_converged_db"] = float(np.mean(d)) if len(d) == len(labels) else float("nan")
    print(f"total_s: {time.perf_counter() - t_all:.1f}")
    for k, v in figures.items():
        print(f"{k}: {v:.2f}")


if __name__ == "__main__":
    main()
