"""``slfcl report``: the codecs compared at equal bytes — error against size and against run time.

For one object's surface light field, every codec is encoded at every byte budget by
:func:`slfcl.rate.encode_to_size` (within 2 % of the target, everything in the file counted);
then per (codec, budget):

- **bytes, ratio** (raw float32 radiance of the valid texels / file bytes);
- **SNR** (dB) of the decoded radiance over the valid texels (:mod:`slfcl.metrics`);
- **encode s**: one fresh encode of the setting the rate search chose, reusing the clusters and
  dictionaries learned (training depends on neither the rate knob nor the budget); at a codec's
  first budget cold: that encode plus the learning (``learn_s``), measured once before the
  search as a cold encode (learned-state caches cleared) of its start setting less the search's
  first trial, the same setting with what it learned (the search's own trials are in
  ``report.json``); **decode s**: ``slfcl.decode`` of the
  file (after one warm-up decode, which pays the kernel build);
- **shade ms/frame**: kernel time (OpenCL profiling, best of ``repeat``, after a warm-up launch)
  of shading the view: EOB from its codes (shade.cl), CPCA from its codes (cpca_shade.cl), SH and
  K-SVD have no shader of their own here, so they are shaded from their *decoded* SLF by the raw
  shader (their speed is then the raw shader's, marked ``raw*``); without ``--gbuffer`` a synthetic
  view over the atlas is shaded, for the timing only;
- **image PSNR** (with ``--gbuffer`` and ``--reference``): sRGB tone-mapped, clipped to [0, 1],
  peak 1, over the object's pixels, against the path-traced frame; **PSNR vs raw**: the same
  against the uncompressed SLF shaded by the same interpolation (the codec's share of the error).

Files in the output folder: ``report.csv``, ``report.md`` (the table and these definitions),
``report.json`` (rows, rate-search trials, the EOB sweep), ``rate_distortion.png`` (SNR against
bytes), ``error_vs_time.png`` (SNR against encode, decode and shade time), ``eob_iterations.png``
(EOB training energy per iteration, and SNR and bytes against encode seconds for max_iter = 0, 1,
2, 4, 8, ... at the first budget's tolerance, ``tol`` = 0 so each further iteration really runs),
and with a view ``crops_<budget>.png`` (the same crop of the rendered view per codec at equal
bytes) and ``lod.csv``, ``lod.png`` (EOB's level of detail: frame time and image PSNR vs raw when
each texel is shaded from at most N = 1, 2, 4, ... of its coefficients, the most significant). Each codec and budget runs in its own try: a failure is one row (status) and one line on
stderr, and everything else still comes out.

``slfcl report --converged`` (:mod:`.judge`) judges the codecs otherwise: by their rendered images
against the render of a converged capture, at equal compression ratios. Both measurements shade
(:func:`.measure.shade`), choose a renderer (:func:`.measure.renderer_for`) and score images
(:func:`.measure.image_psnr`) with the same functions; :mod:`.plots` writes their output.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from ..tasks import in_processes, local_processes
from .measure import (CODEC_NAMES, COLUMNS, DEFAULT_BUDGETS, DEFAULT_ITERATIONS, REPORT_DEFAULTS, SYNTHETIC_VIEW,
                      atlas_view, blas_threads, budget_label, choose_object, default_codec, eob_sweep, measure_codecs,
                      parse_budget, sort_rows)
from .plots import (json_safe, plot_crops, plot_eob_iterations, plot_error_vs_time, plot_rate_distortion,
                    save_figure, write_lod, write_tables, write_text)

__all__ = ["run_report", "measure_codecs", "eob_sweep", "default_codec", "parse_budget", "budget_label",
           "choose_object", "atlas_view", "blas_threads", "write_tables", "save_figure", "write_text", "CODEC_NAMES",
           "COLUMNS", "DEFAULT_BUDGETS", "DEFAULT_ITERATIONS", "REPORT_DEFAULTS", "SYNTHETIC_VIEW"]


# What a codec's rows cost (its searches, timed encodes, decodes and shading), relative, to split the
# codecs over processes: on the demo's teapot object (tools/bench_report.py) EOB 88 s plus its
# iteration sweep 30 s, K-SVD 74 s, CPCA 9 s, SH 10 s.
CODEC_COST = {"eob": 9.0, "ksvd": 7.0}
SWEEP_COST = 3.0


def codec_groups(names, processes: int, sweep: bool) -> list:
    """The codecs split into at most ``processes`` groups of about equal cost (:data:`CODEC_COST`,
    the EOB sweep with EOB), the costliest placed first, each on the least loaded group."""
    def cost(c):
        return CODEC_COST.get(c, 1.0) + (SWEEP_COST if c == "eob" and sweep else 0.0)
    groups, load = [[] for _ in range(max(processes, 1))], [0.0] * max(processes, 1)
    for c in sorted(names, key=lambda c: -cost(c)):
        i = load.index(min(load))
        groups[i].append(c)
        load[i] += cost(c)
    return [g for g in groups if g]


def _measure_group(item) -> tuple:
    """One group's rows and extras (:func:`measure_codecs`), and the EOB sweep when EOB is among
    them: (rows, extras, sweep, failures). A module-level function: processes run it."""
    s, name, instances, blist, gb, ref, device, progress, repeat, blas, iterations = item
    from ..cl import get_runtime
    rt = get_runtime(device)
    rows, extras = measure_codecs(s, name, instances, blist, gb=gb, reference=ref, device=rt,
                                  progress=progress, repeat=repeat, blas=blas)
    sweep, failures = [], []
    if "eob" in instances and iterations:
        base = next((r for r in rows if r["codec"] == "eob" and r["status"].startswith("ok")), None)
        try:
            codec = default_codec("eob", **{k: v for k, v in (base["config"] if base else
                                                               instances["eob"].get_config()).items() if k != "id"})
            sweep = eob_sweep(codec, s, iterations, device=rt, progress=progress, blas=blas)
        except Exception as e:
            failures.append(f"EOB iteration sweep: {type(e).__name__}: {e}")
            print(f"slfcl report: the EOB iteration sweep failed: {e}", file=sys.stderr)
    return rows, extras, sweep, failures


def run_report(slf, output, gbuffer=None, reference=None, codecs=CODEC_NAMES, budgets=DEFAULT_BUDGETS,
               object=None, iterations=DEFAULT_ITERATIONS, params=None, device=None, progress=True, repeat=3,
               blas=1, jobs=1) -> dict:
    """Write the report (see the module) into folder ``output``.

    slf        path of an SLF file (.exr, .npz, .npy), a SurfaceLightField, or {name: SLF}
    gbuffer    None, a path or a GBuffer of a view; reference: None, a path or an (H, W, 3) frame
    codecs     names among "eob", "cpca", "sh", "ksvd"; params: {name: {parameter: value}}
    budgets    compression ratios or byte counts (see :func:`parse_budget`)
    object     which object of a multi-object file (default: the one with the most valid texels)
    iterations max_iter values of the EOB sweep (empty: no sweep)
    blas       BLAS threads while encoding (default 1, see :func:`blas_threads`; 0: the library's choice)
    jobs       processes measuring the codecs at once (:func:`codec_groups`; 0: one per core, at most
               2; slfcl report's default): the same files and figures, but the timings of codecs
               that share the machine; a device given as a Runtime keeps everything in this process
    -> {"rows", "raw", "sweep", "files", "failures", "groups"} (groups: the codecs of each process)
    """
    from .. import io
    from ..cl import get_runtime
    from ..slf import SurfaceLightField
    local_processes(jobs, 1)                 # a bad count is refused before anything is written
    out = Path(output)
    out.mkdir(parents=True, exist_ok=True)
    if isinstance(slf, SurfaceLightField):
        slfs = {slf.name or "object": slf}
    elif isinstance(slf, dict):
        slfs = dict(slf)
    else:
        slfs = io.load_slfs(slf)
    name, s = choose_object(slfs, object)
    gb = io.load_gbuffer(gbuffer) if isinstance(gbuffer, (str, Path)) else gbuffer
    ref = io.load_frame(reference) if isinstance(reference, (str, Path)) else reference
    if ref is not None:
        if gb is None:
            raise ValueError("--reference needs the --gbuffer of its view")
        ref = np.asarray(ref, np.float32)
        if ref.shape[:2] != gb.shape:
            raise ValueError(f"reference frame {ref.shape[:2]} and G-buffer {gb.shape} differ in size")
    if gb is not None and name not in gb.objects:
        raise ValueError(f"the G-buffer shows objects {gb.objects}, not {name!r}")
    names = [c.strip() for c in (codecs.split(",") if isinstance(codecs, str) else codecs) if c.strip()]
    params = params or {}
    unknown = set(params) - set(names)
    if unknown:
        raise ValueError(f"parameters given for codecs not in the report: {sorted(unknown)}")
    instances, failures = {}, []
    for c in names:
        try:
            instances[c] = default_codec(c, **params.get(c, {}))
        except (ValueError, TypeError) as e:
            raise ValueError(f"codec {c!r}: {e}") from None
    blist = [parse_budget(b) for b in (budgets.split(",") if isinstance(budgets, str) else budgets)]
    rt = get_runtime(device)
    movable = device is None or isinstance(device, str)
    processes = local_processes(jobs, len(instances)) if movable else 1
    groups = codec_groups(list(instances), processes, bool(iterations))
    work = [(s, name, {c: instances[c] for c in g}, blist, gb, ref, device if len(groups) > 1 else rt, progress,
             repeat, blas, iterations) for g in groups]
    rows, sweep, extras = [], [], None
    for g_rows, g_extras, g_sweep, g_failures in in_processes(_measure_group, work, len(groups)):
        rows += g_rows
        sweep += g_sweep
        failures += g_failures
        if extras is None:
            extras = g_extras
        else:
            for k in ("stats", "files"):
                extras[k].update(g_extras[k])
            for label, imgs in g_extras["images"].items():
                extras["images"].setdefault(label, {}).update(imgs)
    sort_rows(rows, blist, names)
    failures = [f"{r['codec']} @ {r['budget']}: {r['status']}" for r in rows if not r["status"].startswith("ok")] \
        + failures
    view = extras["gb"]
    title = (f"{name}: {s.n_valid} texels of {s.angular_shape[0]}x{s.angular_shape[1]}x{s.channels}, "
             f"raw {s.nbytes} B")
    notes = [
        f"object {title}; device {rt.device.name}; ratio = raw float32 bytes of the valid texels / file bytes",
        "SNR = 10 log10(sum ref^2 / sum (ref - decoded)^2) over all values of the valid texels",
    ] + ([f"SNR is against the input, its Monte-Carlo noise included: that noise alone (the capture's variance) "
          f"is at {extras['raw']['noise_snr_db']:.2f} dB; a codec that leaves the noise out (EOB's noise support) "
          "scores near it, one that codes the noise above it; slfcl report --converged judges against a converged "
          "capture instead"] if extras["raw"]["noise_snr_db"] is not None else []) + [
        "image PSNR: sRGB tone map of clip(radiance, 0, 1), peak 1, over the object's pixels, against the "
        "reference frame; PSNR vs raw: the same against the uncompressed SLF shaded by shade_raw",
        "encode s: one fresh encode of the chosen setting (the rate search took search_s, in report.csv), "
        f"reusing the clusters and dictionaries learned; at the first budget ({budget_label(*blist[0])}) cold: plus "
        "the learning (learn_s in report.json: a cold encode of the search's start setting less its warm "
        "re-encode; encode_cold in report.csv); decode s: slfcl.decode after a warm-up",
        f"shade ms/frame: OpenCL kernel time, best of {repeat} after a warm-up, "
        + (f"{view.shape[1]}x{view.shape[0]} view" if gb is not None else
           f"synthetic {view.shape[1]}x{view.shape[0]} view over the atlas (no --gbuffer; timing only)")
        + f"; uncompressed SLF (raw shader): {extras['raw']['shade_ms']:.2f} ms",
        "codecs: class defaults but for the rate knob" + "".join(
            f"; {c}: " + ", ".join(f"{k}={v}" for k, v in {**REPORT_DEFAULTS.get(c, {}), **params.get(c, {})}.items())
            for c in names if {**REPORT_DEFAULTS.get(c, {}), **params.get(c, {})})
        + f"; BLAS threads while encoding: {blas or 'library default'}"
        + (f"; measured in {len(groups)} processes at once ({' | '.join(', '.join(g) for g in groups)}): "
           "the timings are of codecs that shared the machine" if len(groups) > 1 else ""),
        "shader raw*: SH and K-SVD have no shader of their own here; they are shaded from their decoded SLF "
        "by the raw shader, so their shading speed is the raw shader's, not a property of the codec",
    ]
    all_rows = [extras["raw"]] + rows
    files = write_tables(all_rows, out, notes + [f"failed: {f}" for f in failures])
    plots = [("rate_distortion", lambda: plot_rate_distortion(rows, out, title, extras["raw"]["noise_snr_db"])),
             ("error_vs_time", lambda: plot_error_vs_time(rows, out, title, extras["raw"]))]
    if sweep:
        plots.append(("eob_iterations", lambda: plot_eob_iterations(sweep, out, title)))
    if gb is not None:
        for label, imgs in extras["images"].items():
            plots.append((f"crops_{label}", lambda label=label, imgs=imgs: plot_crops(
                label, imgs, extras["raw_image"], ref, extras["fg"], rows, out)))
    plots.append(("lod", lambda: write_lod(rows, out, title)))
    for what, make in plots:
        try:
            made = make()
            files.extend(made if isinstance(made, list) else [made])
        except Exception as e:
            failures.append(f"plot {what}: {type(e).__name__}: {e}")
            print(f"slfcl report: plot {what} failed: {e}", file=sys.stderr)
    summary = {"object": name, "device": rt.device.name, "notes": notes, "failures": failures,
               "rows": [{k: v for k, v in r.items()} for r in all_rows],
               "sweep": [{k: v for k, v in sw.items()} for sw in sweep]}
    jpath = out / "report.json"
    write_text(jpath, json.dumps(json_safe(summary), indent=1) + "\n")
    files.append(jpath)
    return {"rows": rows, "raw": extras["raw"], "sweep": sweep, "files": files, "failures": failures, "groups": groups}
