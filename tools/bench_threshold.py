#!/usr/bin/env python
"""Relative against absolute coding thresholds at equal bytes, judged on rendered images.

Each object of the SLF file is rate-controlled (slfcl.rate.encode_to_size) to raw/ratio bytes with
EOBCodec(threshold=...), the scene is rendered from the codes for every G-buffer and compared with
its path-traced reference (image PSNR, sRGB tone-mapped, object pixels). Figures last, as
`name: value`: `<mode>_<ratio>x_image_psnr_db` and `<mode>_<ratio>x_snr_db`.

Usage: python tools/bench_threshold.py SLF.exr --views VIEW.exr ... --references FRAME.exr ... [--ratios 15,30]
(`slfcl demo` leaves such files in its output folder's cache/).
"""
import argparse

import numpy as np

import slfcl
from slfcl import io, rate
from slfcl.metrics import psnr_db, snr_db, tonemap
from slfcl.render import Renderer


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("slf")
    ap.add_argument("--views", nargs="+", required=True)
    ap.add_argument("--references", nargs="+", required=True)
    ap.add_argument("--ratios", default="15,30")
    a = ap.parse_args()
    slfs = io.load_slfs(a.slf)
    gbs = [io.load_gbuffer(v) for v in a.views]
    refs = [io.load_frame(r) for r in a.references]
    raw = np.concatenate([s.radiance[s.mask].ravel() for s in slfs.values()])
    figures = {}
    for ratio in [int(r) for r in a.ratios.split(",")]:
        for mode in ("relative", "absolute"):
            parts = {k: rate.encode_to_size(slfcl.EOBCodec(threshold=mode), s, s.nbytes // ratio)[0]
                     for k, s in slfs.items()}
            dec = np.concatenate([slfcl.decode(parts[k]).radiance[s.mask].ravel() for k, s in slfs.items()])
            r = Renderer(parts)
            psnr = np.mean([psnr_db(tonemap(ref)[g.object_index >= 0], tonemap(r.render(g))[g.object_index >= 0])
                            for g, ref in zip(gbs, refs)])
            total = sum(s.nbytes for s in slfs.values()) / sum(len(p) for p in parts.values())
            print(f"{mode} at {ratio}x: ratio {total:.1f}, SNR {snr_db(raw, dec):.2f} dB, image PSNR {psnr:.2f} dB", flush=True)
            figures[f"{mode}_{ratio}x_image_psnr_db"] = psnr
            figures[f"{mode}_{ratio}x_snr_db"] = snr_db(raw, dec)
    for k, v in figures.items():
        print(f"{k}: {v:.2f}")


if __name__ == "__main__":
    main()
