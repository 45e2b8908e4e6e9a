#!/usr/bin/env python
"""What limits EOB on an object: EOB at its defaults, EOB with one setting changed at a time, and
the baselines, all at the same bytes, each object's SNR measured against the converged capture.

Per object of the pair (a built-in scene's low-spp input and converged reference from the judge's
cache, :func:`slfcl.report.judge.scene_pair`, or two SLF files given with --input/--converged) and
per ratio R, the target is the object's raw float32 bytes / R; every variant is rate-controlled to
it (:func:`slfcl.rate.encode_to_size`, within --rel-tol), decoded, and measured:

  bytes, rel%     the file's size and its distance from the target (a file under it took what it needed)
  snr             SLF SNR (dB) against the converged object (:func:`slfcl.report.judge.slf_snr`)
  snr_y           the same in the transfer's domain (:func:`slfcl.report.judge.slf_snr_transfer`)
  d_best          snr minus the best baseline's snr on that object at that ratio
  peak%           the share of the error energy (decoded - converged, summed over channels) in the
                  cells (texel, direction) that hold the top --peak fraction of the converged
                  object's energy: the lobe peaks
  snr_g           snr over the grazing directions only, the cells whose centre is more than 60
                  degrees from the normal (cos < 0.5; slfcl.hemisphere.directions): what a view
                  that sees the surface at a low angle shows
  basis%          EOB only: the share of the file in its bases (sections U, V, basis_step, shared_dct)
  s               seconds of the whole rate search

A row "input" gives the uncompressed input's SNR (its noise), the ceiling no codec is judged
above by much. Variants (--vary NAME=v1,v2,..., repeatable; one row per value, every other
setting at EOB's defaults as slfcl report uses them; NAME=v+NAME2=w: one row with both) are EOB's
constructor parameters (noise_kappa, n_exemplars, train_sparsity, n_clusters, gamma, max_iter,
train_fraction, basis_dtype, ...) and eleven settings of the pipeline the constructor does not take:

  max_train=N     at most N training HRDFs per cluster (slfcl.eob.encoder.MAX_TRAIN)
  basis_share=F   the bases' share of the error budget (slfcl.eob.quant.BASIS_SHARE)
  quant_share=F   the values' share (slfcl.eob.quant.QUANT_SHARE)
  unit=0|1        unit-norm training HRDFs (EOBCodec._unit_training)
  wiener=0|1      the Wiener shrink of the kept values under a noise support (slfcl.eob.coder.WIENER)
  wiener_radius=R its signal estimate over the (2R + 1)^2 atlas neighbours (slfcl.eob.coder.WIENER_RADIUS)
  pool_bands=0|1  with blocks, a band's estimate over the same band of the neighbouring blocks
                  (slfcl.eob.blocks.POOL_BANDS)
  local_mean=0|1  a kept value shrinks towards its neighbours' mean instead of zero
                  (slfcl.eob.coder.LOCAL_MEAN)
  local_weight=W  the neighbours' weights: median, none, noise (slfcl.eob.neighbours.LOCAL_WEIGHT)
  dominant=0|1    the rate search keeps a smaller file with less error than the nearest
                  (slfcl.rate.DOMINANT)
  local_near=L    the neighbours' mean over those within L of the texel in units of their noise
                  (slfcl.eob.neighbours.LOCAL_NEAR; 0: the whole window)

The baselines (--baselines, default cpca,ksvd) run at equal knowledge (judge.KNOWLEDGE: the
transfer and the capture's variance, as bench_images gives them).

Usage: python tools/ablate_eob.py [--scene spheres] [--cache .bench_cache] [--ref-spp 512]
         [--objects sphere] [--ratios 20,50] [--vary noise_kappa=0,1,2,8] [--vary unit=0]
         [--baselines cpca,ksvd] [--input in.exr --converged conv.exr] [--json out.json]

As a script it imports the slfcl the environment installs; PYTHONPATH=. measures this checkout's.
"""
import argparse
import contextlib
import json
import sys
import time
import warnings

import numpy as np

from slfcl import container, hemisphere, io, rate
from slfcl.codecs import decode
from slfcl.metrics import snr_db
from slfcl.eob import codec as eob_codec
from slfcl.eob import blocks, coder, encoder, quant
from slfcl.rate import encode_to_size
from slfcl.report import judge
from slfcl.report.measure import blas_threads, default_codec

PIPELINE = ("max_train", "basis_share", "quant_share", "unit", "wiener", "wiener_radius", "pool_bands", "local_mean", "local_weight", "dominant", "local_near")
BASIS_SECTIONS = ("U", "V", "basis_step", "shared_dct")


def parse_value(text):
    """A variant's value: int, float, True/False, or the text itself ("auto", "float16")."""
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return {"True": True, "False": False}.get(text, text)


def parse_vary(specs) -> list:
    """[(label, {parameter: value})] from "NAME=v1,v2" specs (one variant per value) and
    "NAME=v+NAME2=w" specs (one variant with both settings: what two changes do together), in order."""
    out = []
    for spec in specs or []:
        parts = [p.partition("=") for p in spec.split("+")]
        if any(not sep or not name or not values for name, sep, values in parts):
            raise ValueError(f"--vary takes NAME=v1,v2,... or NAME=v+NAME2=w, got {spec!r}")
        if len(parts) == 1:
            name, _, values = parts[0]
            out += [(f"eob {name}={v}", {name: parse_value(v)}) for v in values.split(",")]
            continue
        names = [name for name, _, _ in parts]
        if any("," in values for _, _, values in parts) or len(set(names)) < len(names):
            raise ValueError(f"--vary: a combined variant takes one value per setting, each setting once, got {spec!r}")
        out.append((f"eob {spec}", {name: parse_value(values) for name, _, values in parts}))
    return out


@contextlib.contextmanager
def pipeline(settings: dict):
    """The pipeline settings of a variant in force (the module values restored after)."""
    saved = (encoder.MAX_TRAIN, quant.Budget.__dict__["for_bases"], eob_codec.EOBCodec._unit_training, coder.WIENER,
             coder.WIENER_RADIUS, blocks.POOL_BANDS, coder.LOCAL_MEAN, coder.nbrs.LOCAL_WEIGHT, rate.DOMINANT,
             coder.nbrs.LOCAL_NEAR)
    try:
        if "max_train" in settings:
            encoder.MAX_TRAIN = int(settings["max_train"])
        if "basis_share" in settings or "quant_share" in settings:
            share = float(settings.get("basis_share", quant.BASIS_SHARE))
            q = float(settings.get("quant_share", quant.QUANT_SHARE))
            quant.Budget.for_bases = classmethod(lambda cls, dtype: cls(share if dtype == "auto" else 0.0, q))
        if "unit" in settings:
            unit = bool(int(settings["unit"]))
            eob_codec.EOBCodec._unit_training = lambda self: unit and self.threshold != "absolute"
        if "wiener" in settings:
            coder.WIENER = bool(int(settings["wiener"]))
        if "wiener_radius" in settings:
            coder.WIENER_RADIUS = int(settings["wiener_radius"])
        if "pool_bands" in settings:
            blocks.POOL_BANDS = bool(int(settings["pool_bands"]))
        if "local_mean" in settings:
            coder.LOCAL_MEAN = bool(int(settings["local_mean"]))
        if "local_weight" in settings:
            coder.nbrs.LOCAL_WEIGHT = str(settings["local_weight"])
        if "dominant" in settings:
            rate.DOMINANT = bool(int(settings["dominant"]))
        if "local_near" in settings:
            coder.nbrs.LOCAL_NEAR = float(settings["local_near"])
        yield
    finally:
        encoder.MAX_TRAIN = saved[0]
        quant.Budget.for_bases = saved[1]
        eob_codec.EOBCodec._unit_training = saved[2]
        coder.WIENER = saved[3]
        coder.WIENER_RADIUS = saved[4]
        blocks.POOL_BANDS = saved[5]
        coder.LOCAL_MEAN = saved[6]
        coder.nbrs.LOCAL_WEIGHT = saved[7]
        rate.DOMINANT = saved[8]
        coder.nbrs.LOCAL_NEAR = saved[9]


def peak_share(conv, test, peak) -> float:
    """Share of the error energy of ``test`` against ``conv`` (one object) in the cells that hold
    the top ``peak`` fraction of the converged energy (cells: texel x direction, channels summed)."""
    m = conv.mask
    ref = np.sum(conv.radiance[m].astype(np.float64) ** 2, axis=3).ravel()
    err = np.sum((test.radiance[m].astype(np.float64) - conv.radiance[m]) ** 2, axis=3).ravel()
    n = max(1, int(round(peak * ref.size)))
    top = np.argsort(-ref, kind="stable")[:n]
    total = float(err.sum())
    return float(err[top].sum()) / total if total > 0 else 0.0


GRAZING_COS = 0.5      # snr_g: directions more than 60 degrees from the normal


def grazing_snr(conv, test) -> float:
    """SNR (dB) of ``test`` against ``conv`` (one object) over the direction cells whose centre has
    cos(theta) < GRAZING_COS, every valid texel."""
    m = conv.mask
    m1, m2 = conv.radiance.shape[1:3]
    graze = hemisphere.directions(m1, m2)[..., 2] < GRAZING_COS
    return snr_db(conv.radiance[m][:, graze], test.radiance[m][:, graze])


def basis_share(data) -> float:
    """Share of an EOB file's bytes in its bases."""
    d = container.describe(data)
    return sum(s["stored_bytes"] for s in d["sections"] if s["name"] in BASIS_SECTIONS) / d["file_bytes"]


def measure(label, codec, settings, given, conv, target, rel_tol, peak) -> dict:
    """One row: ``codec`` rate-controlled to ``target`` bytes on ``given``, judged against ``conv``."""
    t = time.perf_counter()
    with pipeline(settings), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        data, used, trials = encode_to_size(codec, given, target, rel_tol=rel_tol)
    sec = time.perf_counter() - t
    out = decode(data)
    name = given.name
    row = {"variant": label, "bytes": len(data), "target": target, "rel": len(data) / target - 1.0,
           "snr": judge.slf_snr({name: conv}, {name: out}), "snr_y": judge.slf_snr_transfer({name: conv}, {name: out}),
           "peak": peak_share(conv, out, peak), "snr_g": grazing_snr(conv, out), "basis": basis_share(data) if used.codec_id == "eob" else None,
           "seconds": sec, "trials": len(trials)}
    knob = judge.rate_knob(used)[0]
    row["knob"] = f"{knob}={used.get_config()[knob]:.4g}"
    return row


def variants(vary, baselines) -> list:
    """[(label, codec, pipeline settings)]: EOB's defaults, each variant, then the baselines."""
    out = [("eob", default_codec("eob"), {})]
    for label, p in parse_vary(vary):
        ctor = {k: v for k, v in p.items() if k not in PIPELINE}
        out.append((label, default_codec("eob", **ctor), {k: v for k, v in p.items() if k in PIPELINE}))
    inst = judge.codec_instances([b for b in baselines if b], knowledge=True, blind=False)
    out += [(k, c, {}) for k, c in inst.items()]
    return out


def load_pair(args):
    """(inputs, converged) {object: SLF} restricted to the texels valid in both, and the objects judged."""
    if args.input or args.converged:
        if not (args.input and args.converged):
            raise SystemExit("ablate_eob: --input and --converged go together")
        inputs, conv = io.load_slfs(args.input), io.load_slfs(args.converged)
    else:
        scene = args.scene if ":" in args.scene else f"builtin:{args.scene}"
        pair = judge.scene_pair(scene, args.cache, texels=args.texels, spp=args.spp, ref_spp=args.ref_spp,
                                progress=not args.quiet)
        inputs, conv = pair["input"], pair["converged"]
    inputs, conv, _ = judge.common_texels(inputs, conv)
    objects = args.objects.split(",") if args.objects else list(inputs)
    missing = [o for o in objects if o not in inputs]
    if missing:
        raise SystemExit(f"ablate_eob: no object {missing} (the pair has {list(inputs)})")
    for o in objects:
        inputs[o].name = conv[o].name = o
    return inputs, conv, objects


def fmt(v, digits=2):
    return "-" if v is None else f"{v:.{digits}f}"


def table(rows) -> str:
    head = "| object | ratio | variant | bytes | rel% | snr | snr_y | d_best | snr_g | peak% | basis% | knob | s |"
    lines = [head, "|" + "---|" * 13]
    for r in rows:
        lines.append("| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |".format(
            r["object"], f"{r['ratio']}:1" if r["ratio"] else "-", r["variant"], r["bytes"],
            fmt(None if r["rel"] is None else 100 * r["rel"], 1), fmt(r["snr"]), fmt(r["snr_y"]), fmt(r["d_best"]),
            fmt(r["snr_g"]), fmt(None if r["peak"] is None else 100 * r["peak"], 1),
            fmt(None if r["basis"] is None else 100 * r["basis"], 1), r["knob"], fmt(r["seconds"], 1)))
    return "\n".join(lines)


def run(inputs, conv, objects, ratios, vary, baselines, rel_tol=0.02, peak=0.05, log=None) -> list:
    """Every row of the table (see the module), in print order."""
    rows = []
    todo = variants(vary, baselines)
    base_labels = {k for k, c, _ in todo if c.codec_id != "eob"}
    for o in objects:
        given, ref = inputs[o], conv[o]
        rows.append({"object": o, "ratio": None, "variant": "input", "bytes": given.nbytes, "rel": None,
                     "snr": judge.slf_snr({o: ref}, {o: given}), "snr_y": judge.slf_snr_transfer({o: ref}, {o: given}),
                     "d_best": None, "peak": peak_share(ref, given, peak), "snr_g": grazing_snr(ref, given), "basis": None, "knob": "-", "seconds": None})
        for ratio in ratios:
            target = max(1, int(round(given.nbytes / ratio)))
            here = []
            for label, codec, settings in todo:
                r = {"object": o, "ratio": ratio, **measure(label, codec, settings, given, ref, target, rel_tol, peak)}
                here.append(r)
                if log is not None:
                    log(r)
            # The best baseline among those within the budget (a file over it does not compare).
            best = [r["snr"] for r in here if r["variant"] in base_labels and r["rel"] <= rel_tol]
            for r in here:
                r["d_best"] = r["snr"] - max(best) if best else None
            rows += here
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scene", default="spheres", help="built-in scene (name or builtin:NAME) or scene XML")
    ap.add_argument("--cache", default=".bench_cache", help="the judge's capture cache folder")
    ap.add_argument("--texels", type=int, default=judge.DEFAULTS["texels"])
    ap.add_argument("--spp", type=int, default=judge.DEFAULTS["spp"])
    ap.add_argument("--ref-spp", type=int, default=judge.DEFAULTS["ref_spp"])
    ap.add_argument("--input", help="SLF file of the input (instead of --scene); with --converged")
    ap.add_argument("--converged", help="SLF file of the converged reference of the same objects")
    ap.add_argument("--objects", default="", help="comma-separated objects (default: all)")
    ap.add_argument("--ratios", default="20,50", help="comma-separated compression ratios")
    ap.add_argument("--vary", action="append",
                    help="NAME=v1,v2,...: EOB variants, one setting changed; NAME=v+NAME2=w: both (repeatable)")
    ap.add_argument("--baselines", default="cpca,ksvd", help="comma-separated baselines at equal knowledge ('' for none)")
    ap.add_argument("--rel-tol", type=float, default=0.02, help="rate control's tolerance on the size")
    ap.add_argument("--peak", type=float, default=0.05, help="the lobe peaks' share of the cells for peak%%")
    ap.add_argument("--blas", type=int, default=1, help="BLAS threads (0: the library's choice)")
    ap.add_argument("--json", help="write the rows here")
    ap.add_argument("-q", "--quiet", action="store_true", help="no progress lines")
    args = ap.parse_args(argv)
    try:
        ratios = [float(r) if "." in r else int(r) for r in args.ratios.split(",") if r]
        parse_vary(args.vary)
    except ValueError as e:
        ap.error(str(e))
    if not ratios or any(r < 1 for r in ratios) or not 0 < args.peak <= 1:
        ap.error("ratios must be >= 1 and --peak in (0, 1]")
    inputs, conv, objects = load_pair(args)

    def log(r):
        if not args.quiet:
            print(f"  {r['object']} {r['ratio']}:1 {r['variant']}: {r['bytes']} B ({100 * r['rel']:+.1f} %), "
                  f"{r['snr']:.2f} dB, {r['seconds']:.1f} s", file=sys.stderr, flush=True)

    with blas_threads(args.blas):
        rows = run(inputs, conv, objects, ratios, args.vary, args.baselines.split(","), args.rel_tol, args.peak, log)
    print(table(rows))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
