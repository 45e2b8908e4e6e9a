#!/usr/bin/env python
"""Every codec at every budget, and how close each gets to a converged light field.

Two measurements, in one run, of EOB, CPCA, SH and K-SVD with their class defaults (only the rate
knob is searched, by slfcl.rate.encode_to_size, rel_tol 2 %):

reach      on the clean synthetic object (glossy_slf, --texels^2 texels, 16x16x3 directions),
           for each ratio of --reach (default 5,10,20,50,100,200): the file's bytes, its error
           against the budget and the SNR against the input, or the error the search raised.
converged  on a noisy input (the same clean object plus Gaussian noise of standard deviation
           --noise times the rms radiance, clipped at 0), for each ratio of --ratios (default
           10,20,50,100): SNR of the decoded file against the *clean* object (the converged
           reference) and, for comparison, the SNR of the noisy input itself.
SNR: 10 log10(sum ref^2 / sum err^2) over the valid texels' radiance (slfcl.metrics.snr_db).
With eob among the codecs, the last lines give, per measurement and ratio, EOB's SNR minus each
other codec's (``eob_minus_<codec> reach@R``), where both made a file.

Issue 26's clean comparison (EOB >= CPCA + 1 dB at 30, 100 and 200:1):
    python tools/bench_budgets.py --texels 64 --codecs eob,cpca --reach 30,100,200 --ratios ""

Equal knowledge: ``--gamma G`` gives every codec that takes a transfer the same one (default:
each its own, EOB 1/3 and the others 1, while SNR is measured on linear radiance); ``--set
CODEC.PARAMETER=VALUE`` (repeatable, as ``slfcl report --set``) sets a codec's parameter
(``--set eob.block=4``: blocks of texels, slfcl.eob.blocks).

Usage: python tools/bench_budgets.py [--texels 32] [--noise 0.1] [--codecs eob,cpca,sh,ksvd]
         [--gamma 1] [--set eob.block=4]
"""
import argparse
import time
import warnings

import numpy as np
from threadpoolctl import threadpool_limits

import slfcl
from slfcl import metrics, rate
from slfcl.baselines import CPCACodec, KSVDCodec, SHCodec
from slfcl.cli.report import parse_set
from slfcl.eob import EOBCodec
from slfcl.synthetic import glossy_slf

CODECS = {"eob": EOBCodec, "cpca": CPCACodec, "sh": SHCodec, "ksvd": KSVDCodec}


def run(codec, slf, ratio, ref):
    target = slf.nbytes // ratio
    t = time.perf_counter()
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        try:
            data, used, trials = rate.encode_to_size(codec, slf, target)
        except ValueError as e:
            return {"error": str(e), "seconds": time.perf_counter() - t}
    back = slfcl.decode(data)
    return {"bytes": len(data), "target": target, "rel": len(data) / target - 1, "trials": len(trials),
            "snr": metrics.snr_db(ref.radiance[ref.mask], back.radiance[ref.mask]),
            "seconds": time.perf_counter() - t, "warning": "; ".join(str(x.message) for x in w)}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--texels", type=int, default=32)
    ap.add_argument("--noise", type=float, default=0.1)
    ap.add_argument("--codecs", default="eob,cpca,sh,ksvd")
    ap.add_argument("--reach", default="5,10,20,50,100,200")
    ap.add_argument("--ratios", default="10,20,50,100")
    ap.add_argument("--skip-reach", action="store_true")
    ap.add_argument("--gamma", type=float, default=None, help="the transfer of every codec that takes one")
    ap.add_argument("--set", action="append", default=[], metavar="CODEC.PARAMETER=VALUE",
                    help="a codec's parameter (repeatable)")
    a = ap.parse_args(argv)
    names = [c.strip() for c in a.codecs.split(",") if c.strip()]
    unknown = sorted(set(names) - set(CODECS))
    if unknown:
        ap.error(f"unknown codecs {unknown}: choose from {', '.join(CODECS)}")
    try:
        params = parse_set(a.set)
        for name in names:
            params.setdefault(name, {})
            if a.gamma is not None and "gamma" in CODECS[name]._params:
                params[name]["gamma"] = a.gamma
            CODECS[name](**params[name])
    except (ValueError, TypeError) as e:
        ap.error(str(e))
    reach = [] if a.skip_reach else [int(r) for r in a.reach.split(",") if r.strip()]
    ratios = [int(r) for r in a.ratios.split(",") if r.strip()]
    snr = {}                                   # (measurement, codec, ratio) -> SNR
    clean = glossy_slf(a.texels, a.texels, 16, 16, seed=0)
    rng = np.random.default_rng(1)
    rms = float(np.sqrt(np.mean(clean.radiance.astype(np.float64) ** 2)))
    noisy_rad = np.maximum(clean.radiance + rng.normal(0, a.noise * rms, clean.radiance.shape), 0).astype(np.float32)
    noisy = slfcl.SurfaceLightField(noisy_rad, atlas_shape=clean.atlas_shape, mask=clean.mask, name="noisy")
    print(f"object: glossy_slf({a.texels}, {a.texels}, 16, 16), raw {clean.nbytes} B; noisy input SNR vs clean "
          f"{metrics.snr_db(clean.radiance[clean.mask], noisy.radiance[clean.mask]):.2f} dB (noise {a.noise} x rms)")
    with threadpool_limits(1, "blas"):
        for name in names:
            codec = CODECS[name](**params[name])
            print(f"{name}: {codec!r}")
            # "reach": the clean SLF coded; "converged": the noisy one coded, judged against the clean.
            for kind, given, rs, label in (("reach", clean, reach, "SNR"), ("converged", noisy, ratios, "SNR_vs_clean")):
                for ratio in rs:
                    r = run(codec, given, ratio, clean)
                    if "error" in r:
                        print(f"{kind} {name:<5} {ratio:>4}:1 ERROR {r['error']} ({r['seconds']:.1f} s)")
                        continue
                    snr[kind, name, ratio] = r["snr"]
                    trials = f"trials {r['trials']:>2} " if kind == "reach" else ""
                    print(f"{kind} {name:<5} {ratio:>4}:1 bytes {r['bytes']:>8} ({100 * r['rel']:+6.1f} %) "
                          f"{label} {r['snr']:6.2f} dB {trials}{r['seconds']:6.1f} s {r['warning'][:90]}")

    if "eob" in names:
        for kind, rs in (("reach", reach), ("converged", ratios)):
            for other in names:
                for ratio in rs:
                    if other != "eob" and (kind, "eob", ratio) in snr and (kind, other, ratio) in snr:
                        d = snr[kind, "eob", ratio] - snr[kind, other, ratio]
                        print(f"eob_minus_{other} {kind}@{ratio} {d:+.2f} dB")


if __name__ == "__main__":
    main()
