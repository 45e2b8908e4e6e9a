#!/usr/bin/env python
"""Every codec at equal bytes, judged by rendered images against a converged reference.

Per built-in scene: the input captured at --spp, a converged reference at --ref-spp (independent
seeds), both cached in --cache (computed once per setting), and a G-buffer of the scene's camera.
Every codec (eob, cpca, sh, ksvd at slfcl report's defaults) gets the same input (raw, or OIDN-
denoised with --denoise) and the same knowledge (EOB's transfer and the capture's variance;
--blind-only-eob: none for the baselines), is rate-controlled per object to each ratio, rendered
from the scene's camera and an orbit of 4 views, and compared (slfcl.report.judge states every
definition; the notes under each table repeat them); the baselines also run noise-blind, as the
rows "<codec> (noise-blind)" (--no-blind: not):

  image PSNR      tone-mapped (sRGB of clip(exposure * radiance, 0, 1)), peak 1, over the objects'
                  pixels of every view, against the same renderer's images of the converged SLF
  SNR conv/input  SLF SNR against the converged SLF / against the SLF the codecs were given
  SNR conv (transfer)  against the converged SLF in the transfer's domain (cube root)
  per object      each object's SNR against the converged SLF (linear / transfer), each view's PSNR
  bytes, encode s, search s, shade ms, status (a codec that cannot reach a budget says so, with its nearest size)

Then per scene:
  eob_minus_best_other_db@R    EOB's image PSNR - the best of CPCA / SH / K-SVD at R:1 (R = 10, 20, 50, 100;
                               only rows that reached the budget; "-" when EOB or all others missed it)
  eob20_minus_lowspp_input_db  EOB at 20:1 - the uncompressed low-spp input (not denoised)
  eob20_beats_lowspp_input     whether that is >= 0 (compression that denoises)
  encode_vs_cpca@R             EOB's encode seconds over CPCA's at R:1 (one cold encode each, both within budget)
  search_vs_cpca@R             the same of the rate searches (each object's encode_to_size from a cleared cache)
  eob_minus_best_other_snr[_y]_OBJECT@R  per object: EOB's SNR against the converged SLF (linear /
                               in the transfer's domain) - the best other codec's

Usage: python tools/bench_images.py [--scenes spheres,teapot,teapot-glossy] [--denoise | --both] [--clamp-sigma K]
         [--ratios 10,20,50,100] [--codecs eob,cpca,sh,ksvd] [--texels 16] [--angular 8x8]
         [--spp 32] [--ref-spp 1024] [--cache .bench_cache] [--json out.json] [--set eob.block=auto]
The first run captures (about texels x directions x (spp + ref_spp) rays at ~0.5-1 M rays/s on
2 cores: minutes per scene); later runs read the cache.
"""
import argparse
import sys
import time
from pathlib import Path

from slfcl.cli.report import parse_set
from slfcl.report import judge


def _log(r):
    print(f"  {r['codec']} {r['ratio_target']}:1: {judge.fmt(r.get('bytes'))} B, image PSNR "
          f"{judge.fmt(r.get('image_psnr_db'))} dB, {r['status'][:90]}", file=sys.stderr, flush=True)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenes", default="spheres,teapot,teapot-glossy", help="built-in scenes (comma-separated)")
    ap.add_argument("--codecs", default=",".join(judge.CODECS))
    ap.add_argument("--ratios", default=",".join(map(str, judge.RATIOS)))
    ap.add_argument("--texels", type=int, default=judge.DEFAULTS["texels"])
    ap.add_argument("--angular", default="{}x{}".format(*judge.DEFAULTS["angular"]))
    ap.add_argument("--spp", type=int, default=judge.DEFAULTS["spp"])
    ap.add_argument("--ref-spp", type=int, default=judge.DEFAULTS["ref_spp"])
    ap.add_argument("--exposure", type=float, default=1.0)
    g = ap.add_mutually_exclusive_group()
    g.add_argument("--denoise", action="store_true", help="give every codec the OIDN-denoised input")
    g.add_argument("--both", action="store_true", help="one table with the raw input, one with the denoised")
    ap.add_argument("--clamp-sigma", type=float, default=None,
                    help="with --denoise/--both: keep denoised values within K standard errors of the capture "
                         "(needs captures that record their variance)")
    ap.add_argument("--no-blind", action="store_true", help="leave out the noise-blind baseline rows")
    ap.add_argument("--blind-only-eob", action="store_true",
                    help="the baselines as before (linear, noise-blind): EOB alone told the transfer and the variance")
    ap.add_argument("--set", action="append", default=[], metavar="CODEC.PARAMETER=VALUE",
                    help="a codec's parameter, on top of the judge's (repeatable; as slfcl report --set)")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--cache", default=".bench_cache", help="folder of the cached captures")
    ap.add_argument("--json", help="write every row and summary here")
    ap.add_argument("-q", "--quiet", action="store_true")
    a = ap.parse_args(argv)
    angular = tuple(int(x) for x in a.angular.lower().split("x"))
    ratios = [float(r) if "." in r else int(r) for r in a.ratios.split(",") if r.strip()]
    codecs = [c.strip() for c in a.codecs.split(",") if c.strip()]
    modes = [False, True] if a.both else [a.denoise]
    try:
        params = parse_set(a.set)
    except ValueError as e:
        ap.error(str(e))
    out = {}
    t_all = time.perf_counter()
    for name in [s.strip() for s in a.scenes.split(",") if s.strip()]:
        scene = name if ":" in name else "builtin:" + name
        t = time.perf_counter()
        pair = judge.scene_pair(scene, a.cache, texels=a.texels, angular=angular, spp=a.spp, ref_spp=a.ref_spp,
                                progress=not a.quiet)
        st = pair["settings"]
        inp = pair["input"]
        views = pair.get("views", [pair["gbuffer"]])
        print(f"\n## {scene}: objects {', '.join(f'{k} ({s.n_valid} texels)' for k, s in inp.items())}; "
              f"{angular[0]}x{angular[1]} directions; input {a.spp} spp (seed {st['seed']}), converged "
              f"{a.ref_spp} spp (seed {st['ref_seed']}); {len(views)} views ("
              f"{', '.join(f'{v.shape[1]}x{v.shape[0]}' for v in views)}); "
              f"captures ready in {time.perf_counter() - t:.1f} s")
        for dn in modes:
            if dn and a.clamp_sigma is not None:
                dn = {"clamp_sigma": a.clamp_sigma}
            res = judge.judge(inp, pair["converged"], pair.get("views", pair["gbuffer"]), codecs=codecs, ratios=ratios,
                              denoise=dn, exposure=a.exposure, repeat=a.repeat, progress=not a.quiet, log=_log,
                              knowledge=not a.blind_only_eob, blind=not a.no_blind, params=params)
            label = ("denoised input (OIDN RTLightmap" + (f", clamp_sigma {a.clamp_sigma})" if isinstance(dn, dict)
                                                           else ")")) if dn else "raw input"
            print(f"\n### {scene}, {label}\n")
            print(judge.table(res["rows"]))
            print()
            print(judge.object_table(res["rows"]))
            print()
            for n in res["notes"]:
                print(f"- {n}")
            print()
            for k, v in res["summary"].items():
                if k != "why":
                    print(f"{k}: {judge.fmt(v)}" + (f"  ({res['summary']['why'][k]})" if k in res["summary"]["why"] else ""))
            out[f"{scene} {'denoised' if dn else 'raw'}"] = {"settings": st, **res}
    print(f"\ntotal {time.perf_counter() - t_all:.0f} s")
    if a.json:
        Path(a.json).write_text(judge.to_json(out) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
