"""Judging codecs against a converged reference: what a compressed, rendered SLF shows compared
with what the scene really looks like, not with the noisy capture it was made from.

A built-in scene is captured twice with independent random streams: the **input** at low spp
(what a user would bake) and a **converged** reference at high spp; both, a G-buffer of the
scene's own camera and an orbit of ``ORBIT_VIEWS`` more around the judged objects, are cached on
disk (computed once per setting; :func:`scene_pair`). Then :func:`judge` gives every codec the
same input (raw, or denoised by :mod:`slfcl.denoise`) and the same knowledge (below),
rate-controls it per object to each compression ratio (:func:`slfcl.rate.encode_to_size`, every
object of the scene to the same ratio), and measures per (codec, ratio):

- **image PSNR** (dB): the compressed objects rendered from every view against the *same*
  renderer's images of the converged SLFs (so the interpolation of the renderer cancels and only
  capture noise + codec error remain); tone map: sRGB encoding of clip(exposure * radiance, 0, 1)
  (:func:`slfcl.metrics.tonemap`), peak 1, over the pixels that show a captured object, of all
  views together (one mean squared error; ``image_psnr_views_db``: per view);
- **SLF SNR** (dB) against the converged SLF, and against the input the codec was given
  (10 log10 sum ref^2 / sum err^2 over the valid texels of every object), and against the
  converged SLF in the transfer's domain (``snr_conv_transfer_db``: both SLFs through
  y = (H + e)^g - e^g, g = :data:`TRANSFER_GAMMA`, e from the converged object, so the highlights
  weigh no more than a display shows); per object in ``objects``;
- **bytes** (all objects' files), **ratio** (raw float32 bytes of the valid texels / bytes),
  **encode s** (one cold encode per object of the setting the rate search chose, learned-state
  cache cleared, summed), **search s** (each object's whole rate search, ``encode_to_size``, from
  a cleared cache, summed: what a budget costs), **shade ms** (OpenCL kernel time of the frame, best of ``repeat`` after
  a warm-up); codecs with a shader (EOB, CPCA) are shaded from their codes by
  :class:`slfcl.render.Renderer`, the others from their decoded SLF by the raw shader
  (``shader = "raw*"``);
- **status**: "ok"; "ok, under budget ..." when a codec's largest file is smaller than the target
  (EOB with a noise support leaves out what is noise and may need fewer bytes than the budget: it
  competes with what it has, which is at most the budget); "budget not reached: nearest ..." when
  the codec's knob cannot get within ``rel_tol`` above the target (the figures are then those of
  the nearest file, and the row takes no part in the comparisons), or "failed: ..." (one row; the
  run goes on).

**Equal knowledge** (``knowledge=True``, the default): every codec codes in EOB's transfer
(``gamma`` = :data:`TRANSFER_GAMMA`) and is told the capture's variance (``noise="variance"``:
EOB's noise support, CPCA's and K-SVD's component / atom support, SH's Wiener shrink; see each
codec), :data:`KNOWLEDGE`. With ``blind=True`` (the default) each baseline also runs as it was
before, linear and noise-blind, as the rows ``"<codec> (noise-blind)"``.

The uncompressed rows (``codec = "input"``, and ``"noisy input"`` when the input was denoised) are
rendered the same way. :func:`summary` then gives ``eob_minus_best_other_db`` per ratio (EOB's
image PSNR minus the best of the other codecs that reached the budget) and EOB at 20:1 against
the uncompressed low-spp input. ``tools/bench_images.py`` prints all of it.
"""
from __future__ import annotations

import json
import math
import re
import sys
import time
import warnings
from pathlib import Path

import numpy as np

from .. import cache, io, transfer
from ..codecs import decode
from ..metrics import snr_db
from ..rate import encode_to_size, rate_knob
from ..render import Renderer
from ..slf import SurfaceLightField
from .measure import blas_threads, default_codec, image_psnr, renderer_for, shade
from .plots import json_safe

CODECS = ("eob", "cpca", "sh", "ksvd")
TRANSFER_GAMMA = 1 / 3          # EOB's default transfer (slfcl.transfer), given to every codec
# What every codec is told at equal knowledge (EOB's defaults already are: gamma 1/3, noise "variance"),
# with each baseline's noise rule and factor at the setting that scored best against a converged
# capture (docs/MEASUREMENTS.md).
KNOWLEDGE = {"cpca": dict(gamma=TRANSFER_GAMMA, noise="variance", noise_rule="wiener"),
             "sh": dict(gamma=TRANSFER_GAMMA, noise="variance"),
             "ksvd": dict(gamma=TRANSFER_GAMMA, noise="variance", noise_kappa=1.0)}
BLIND = {"cpca": dict(gamma=1.0, noise="off"), "sh": dict(gamma=1.0, noise="off"), "ksvd": dict(gamma=1.0, noise="off")}
BLIND_LABEL = "{} (noise-blind)"
ORBIT_VIEWS = 4
RATIOS = (10, 20, 50, 100)
COMPARE_RATIOS = (10, 20, 50, 100)      # the goal is stated at 20, 50 and 100:1; 10:1 is where every codec fits today
# Per built-in scene, the objects judged: the teapot rooms' walls are large diffuse quads that
# would double the reference capture's time and say little the floor does not.
SCENE_OBJECTS = {"spheres": None, "teapot": ("teapot", "floor"), "teapot-glossy": ("teapot", "floor")}
# 16 x 16 directions: the capture's default (slfcl capture, slfcl demo); at 8 x 8 the baselines'
# dictionaries (one 192-value vector per component or atom) cost a quarter of what they do here.
DEFAULTS = dict(texels=16, angular=(16, 16), spp=32, ref_spp=1024, seed=0, ref_seed=1)
COLUMNS = ("codec", "ratio_target", "bytes", "ratio", "image_psnr_db", "snr_conv_db", "snr_input_db",
           "snr_conv_transfer_db", "encode_s", "search_s", "shade_ms", "shader", "settings", "status")


# Captures -------------------------------------------------------------------------------------

def _key(scene: str, texels, angular, spp, seed, objects) -> str:
    name = scene.split(":", 1)[-1]
    objs = "all" if objects is None else "+".join(objects)
    t = texels if not isinstance(texels, (tuple, list)) else "x".join(map(str, texels))
    return f"{name}_{objs}_{t}t_{angular[0]}x{angular[1]}_{spp}spp_seed{seed}"


def _cache_file(cache_dir, name: str) -> Path:
    """The path of ``name`` in the cache folder (made if missing)."""
    cache_dir = Path(cache_dir)
    cache_dir.mkdir(parents=True, exist_ok=True)
    return cache_dir / name


def cached_capture(scene: str, cache_dir, texels, angular, spp, seed, objects=None, progress=True) -> dict:
    """{object: SLF} of ``scene`` captured at these settings, from ``cache_dir`` when there (a file
    per setting, written atomically after the capture), else captured and stored. The file name
    holds the settings, not the capture code: empty the folder after changing the capture."""
    path = _cache_file(cache_dir, f"slf_{_key(scene, texels, angular, spp, seed, objects)}.exr")
    from ..capture import STREAM_VERSION, capture_slf, load_scene
    if path.is_file():
        slfs = io.load_slfs(path)
        if all(s.meta.get("stream") == STREAM_VERSION for s in slfs.values()):
            return slfs  # else a capture of another random stream: captured again below
    sc = load_scene(scene, texels=texels, objects=objects)
    t = time.perf_counter()
    slfs = capture_slf(sc, objects=objects, angular=angular, spp=spp, seed=seed, progress=progress)
    for s in slfs.values():
        s.meta["capture_s"] = time.perf_counter() - t
    io.save_slfs(path, slfs)
    return slfs


def cached_view(scene: str, cache_dir, texels, objects):
    """G-buffer of the scene's own camera showing ``objects`` (cached like the captures)."""
    path = _cache_file(cache_dir, f"view_{_key(scene, texels, (0, 0), 0, 0, objects)}.exr")
    if path.is_file():
        return io.load_gbuffer(path)
    from ..capture import Camera, capture_gbuffer, load_scene
    sc = load_scene(scene, texels=texels, objects=objects)
    gb = capture_gbuffer(sc, Camera.from_scene(sc), objects=objects or list(sc.objects))
    io.save_gbuffer(path, gb)
    return gb


def cached_views(scene: str, cache_dir, texels, objects, n=ORBIT_VIEWS) -> list:
    """The scene's own camera's G-buffer, then ``n`` of an orbit around ``objects``
    (:func:`slfcl.capture.camera.orbit_cameras`), cached like the captures."""
    views = [cached_view(scene, cache_dir, texels, objects)]
    paths = [_cache_file(cache_dir, f"orbit{k}of{n}_{_key(scene, texels, (0, 0), 0, 0, objects)}.exr") for k in range(n)]
    if all(p.is_file() for p in paths):
        return views + [io.load_gbuffer(p) for p in paths]
    from ..capture import capture_gbuffer, load_scene
    from ..capture.camera import orbit_cameras
    sc = load_scene(scene, texels=texels, objects=objects)
    names = objects or list(sc.objects)
    for cam, p in zip(orbit_cameras(sc, n=n, objects=names), paths):
        gb = capture_gbuffer(sc, cam, objects=names)
        io.save_gbuffer(p, gb)
        views.append(gb)
    return views


def scene_pair(scene: str, cache_dir, texels=DEFAULTS["texels"], angular=DEFAULTS["angular"], spp=DEFAULTS["spp"],
               ref_spp=DEFAULTS["ref_spp"], seed=DEFAULTS["seed"], ref_seed=DEFAULTS["ref_seed"], objects="default",
               progress=True) -> dict:
    """{"input", "converged": {object: SLF}, "gbuffer", "views", "settings"} of a scene
    ("builtin:NAME" or an XML path): the low-spp input and the converged reference, independent
    seeds, the scene camera's G-buffer and ``views`` (it, then an orbit: :func:`cached_views`), cached."""
    if objects == "default":
        objects = SCENE_OBJECTS.get(str(scene).split(":", 1)[-1]) if str(scene).startswith("builtin:") else None
    objects = None if objects is None else list(objects)
    if ref_spp <= spp:
        raise ValueError(f"the converged reference needs more samples than the input: ref_spp {ref_spp} <= spp {spp}")
    if seed == ref_seed:
        raise ValueError(f"input and reference need independent noise: seed and ref_seed are both {seed}")
    angular = tuple(int(a) for a in np.broadcast_to(np.atleast_1d(angular), (2,)))
    inp = cached_capture(scene, cache_dir, texels, angular, spp, seed, objects, progress)
    conv = cached_capture(scene, cache_dir, texels, angular, ref_spp, ref_seed, objects, progress)
    views = cached_views(scene, cache_dir, texels, objects or list(inp))
    return {"input": inp, "converged": conv, "gbuffer": views[0], "views": views,
            "settings": dict(scene=str(scene), texels=texels, angular=list(angular), spp=spp, ref_spp=ref_spp,
                             seed=seed, ref_seed=ref_seed, objects=list(inp))}


# Rendering and metrics ------------------------------------------------------------------------

def slf_snr_transfer(ref: dict, test: dict, gamma=TRANSFER_GAMMA) -> float:
    """As :func:`slf_snr`, both SLFs through the transfer y = (H + e)^g - e^g first, e of each
    object from its reference (:func:`slfcl.transfer.offset_for`)."""
    a, b = [], []
    for k in ref:
        m = ref[k].mask
        e = transfer.offset_for(ref[k].radiance[m])
        a.append(transfer.forward(ref[k].radiance[m], gamma, e).ravel())
        b.append(transfer.forward(np.maximum(test[k].radiance[m], 0), gamma, e).ravel())
    return snr_db(np.concatenate(a), np.concatenate(b))


def per_object(converged: dict, test: dict, given: dict) -> dict:
    """{object: {"snr_conv_db", "snr_conv_transfer_db", "snr_input_db"}}."""
    return {k: {"snr_conv_db": slf_snr({k: converged[k]}, {k: test[k]}),
                "snr_conv_transfer_db": slf_snr_transfer({k: converged[k]}, {k: test[k]}),
                "snr_input_db": slf_snr({k: given[k]}, {k: test[k]})} for k in converged}


def codec_instances(codecs=CODECS, params=None, knowledge=True, blind=True) -> dict:
    """{label: codec} the judge compares: for names, slfcl report's defaults, then (``knowledge``)
    :data:`KNOWLEDGE`, then ``params``; with ``blind``, every baseline named also as
    ``"<name> (noise-blind)"``: its defaults and ``params`` with :data:`BLIND` on top."""
    if isinstance(codecs, dict):
        return dict(codecs)
    params = params or {}
    out = {c: default_codec(c, **{**(KNOWLEDGE.get(c, {}) if knowledge else {}), **params.get(c, {})})
           for c in codecs}
    if blind:
        for c in codecs:
            if c in BLIND:
                out[BLIND_LABEL.format(c)] = default_codec(c, **{**params.get(c, {}), **BLIND[c]})
    return out


def slf_snr(ref: dict, test: dict) -> float:
    """SNR (dB) of ``test`` against ``ref`` over the valid texels of every object of ``ref``."""
    a = np.concatenate([ref[k].radiance[ref[k].mask].ravel() for k in ref])
    b = np.concatenate([test[k].radiance[ref[k].mask].ravel() for k in ref])
    return snr_db(a, b)


def common_texels(inputs: dict, converged: dict) -> tuple[dict, dict, int]:
    """Both captures restricted to the texels valid in both (a capture's mask depends on where
    its random footprint samples land, so two seeds can differ at chart borders). -> (inputs,
    converged, number of texels dropped). ValueError if objects or shapes differ."""
    if set(inputs) != set(converged):
        raise ValueError(f"input objects {sorted(inputs)} and converged objects {sorted(converged)} differ")
    a_out, b_out, dropped = {}, {}, 0
    for k in inputs:
        a, b = inputs[k], converged[k]
        if a.radiance.shape != b.radiance.shape or a.atlas_shape != b.atlas_shape \
                or not np.array_equal(a.texels, b.texels):
            raise ValueError(f"object {k!r}: input {a!r} and converged {b!r} do not share texels and shape")
        both = a.mask & b.mask
        if not both.any():
            raise ValueError(f"object {k!r}: no texel is valid in both the input and the converged capture")
        dropped += int((a.mask | b.mask).sum() - both.sum())
        for s, out in ((a, a_out), (b, b_out)):
            if np.array_equal(s.mask, both):
                out[k] = s
                continue
            rad = np.where(both[:, None, None, None], s.radiance, 0).astype(np.float32)
            var = None if s.variance is None else np.where(both[:, None, None, None], s.variance, 0).astype(np.float32)
            out[k] = SurfaceLightField(rad, s.texels.copy(), s.atlas_shape, both.copy(), s.mapping, s.name,
                                       dict(s.meta), var)
    return a_out, b_out, dropped


# The measurement ------------------------------------------------------------------------------

def judge(inputs: dict, converged: dict, gbuffer, codecs=CODECS, ratios=RATIOS, denoise=False, params=None,
          rel_tol=0.02, exposure=1.0, repeat=3, device=None, progress=True, blas=1, log=None,
          knowledge=True, blind=True) -> dict:
    """Every codec at every ratio against the converged SLFs (see the module).

    inputs, converged  {object: SLF} of the same texels (the low-spp capture, the reference)
    gbuffer            a view showing those objects (the names of its objects), or a list of views
                       (the image PSNR pools their pixels; shade ms: the first view)
    codecs             names (see :func:`slfcl.report.default_codec`: "eob", "cpca", "sh", "ksvd"),
                       or {label: codec instance}; params: {name: {parameter: value}}
    knowledge, blind   see the module (:func:`codec_instances`; names only)
    denoise            False, True (OIDN RTLightmap, default quality) or a dict of
                       :func:`slfcl.denoise.denoise_slf` options; every codec gets the same input
    log                None or a callable given each row as soon as it is measured
    -> {"rows": [...], "summary": {...}, "notes": [...], "denoise_s": seconds or None}
    """
    inputs, converged, dropped = common_texels(inputs, converged)
    names = list(inputs)
    views = list(gbuffer) if isinstance(gbuffer, (list, tuple)) else [gbuffer]
    if not views:
        raise ValueError("the judge needs at least one view (G-buffer)")
    for v in views:
        missing = [n for n in names if n not in v.objects]
        if missing:
            raise ValueError(f"the G-buffer shows {v.objects}, not {missing}")
    for r in ratios:
        if isinstance(r, bool) or not isinstance(r, (int, float)) or not r >= 1:
            raise ValueError(f"compression ratios must be numbers >= 1, got {r!r}")
    instances = codec_instances(codecs, params, knowledge, blind)
    fg = [np.isin(v.object_index, [v.objects.index(n) for n in names]) for v in views]
    conv_r = Renderer(converged, device=device)
    conv_img = [shade(conv_r, v, repeat)[0] for v in views]
    gbuffer = views
    given, denoise_s = inputs, None
    rows = []
    if denoise:
        from ..denoise import denoise_slf
        opts = denoise if isinstance(denoise, dict) else {}
        t = time.perf_counter()
        given = {k: denoise_slf(s, progress=progress, **opts) for k, s in inputs.items()}
        denoise_s = time.perf_counter() - t
        rows.append(_raw_row("noisy input", inputs, inputs, converged, gbuffer, conv_img, fg, exposure, repeat, device))
    rows.append(_raw_row("input", given, given, converged, gbuffer, conv_img, fg, exposure, repeat, device))
    if denoise:
        rows[-1]["settings"] = f"denoised ({denoise_s:.1f} s)"
    from tqdm.auto import tqdm
    jobs = [(c, r) for r in ratios for c in instances]
    with blas_threads(blas):
        for cname, ratio in tqdm(jobs, desc="judge", unit="codec x ratio", disable=None if progress else True):
            rows.append(_codec_row(cname, instances[cname], ratio, given, converged, gbuffer, conv_img, fg,
                                   rel_tol, exposure, repeat, device, progress))
            if log is not None:
                log(rows[-1])
    notes = [
        "image PSNR: sRGB tone map of clip({} * radiance, 0, 1), peak 1, over the {} pixels of the captured objects "
        "in {} view(s) together, against the same renderer's images of the converged SLFs".format(
            exposure, int(sum(f.sum() for f in fg)), len(views)),
        "SNR conv / input: 10 log10(sum ref^2 / sum err^2) over the valid texels, against the converged SLF / the SLF "
        "the codecs were given; SNR conv (transfer): against the converged SLF, both through y = (H + e)^{:.4g} - "
        "e^{:.4g}".format(TRANSFER_GAMMA, TRANSFER_GAMMA),
        "knowledge: " + ("equal (every codec in the transfer gamma {:.4g} and told the capture's variance: {})".format(
            TRANSFER_GAMMA, "; ".join(f"{k} {v}" for k, v in KNOWLEDGE.items())) if knowledge and not isinstance(codecs, dict)
            else "as given") + ("; '(noise-blind)' rows: linear, no variance" if blind and not isinstance(codecs, dict) else ""),
        "every object rate-controlled to the ratio (encode_to_size, within {:.0%}); bytes: all objects' files".format(rel_tol),
        "encode s: one cold encode per object of the chosen setting, summed; search s: the rate searches, "
        "each from a cleared cache, summed; shade ms: OpenCL kernel time, "
        f"best of {repeat} after a warm-up (first view); shader raw*: shaded from the decoded SLF by the raw shader",
        "codecs: slfcl report's defaults (slfcl.report.default_codec) but for the rate knob",
        f"texels: those valid in both captures ({dropped} valid in only one were left out)",
    ]
    return {"rows": rows, "summary": summary(rows), "notes": notes, "denoise_s": denoise_s}


def _images(renderer, views, repeat):
    """(images of every view, the first view's shade ms)."""
    shots = [shade(renderer, v, repeat if i == 0 else 1) for i, v in enumerate(views)]
    return [s[0] for s in shots], shots[0][1]


def _image_figures(conv_img, img, fg, exposure) -> dict:
    return {"image_psnr_db": image_psnr(conv_img, img, fg, exposure),
            "image_psnr_views_db": [image_psnr(c, i, f, exposure) for c, i, f in zip(conv_img, img, fg)]}


def _raw_row(label, slfs, given, converged, gb, conv_img, fg, exposure, repeat, device):
    img, ms = _images(Renderer(slfs, device=device), gb, repeat)
    nbytes = sum(s.nbytes for s in slfs.values())
    return {"codec": label, "ratio_target": 1, "bytes": nbytes, "ratio": 1.0, **_image_figures(conv_img, img, fg, exposure),
            "snr_conv_db": slf_snr(converged, slfs), "snr_input_db": slf_snr(given, slfs),
            "snr_conv_transfer_db": slf_snr_transfer(converged, slfs), "objects": per_object(converged, slfs, given),
            "encode_s": None, "search_s": None, "shade_ms": ms, "shader": "raw", "settings": "uncompressed float32", "status": "ok"}


def _codec_row(cname, codec, ratio, given, converged, gb, conv_img, fg, rel_tol, exposure, repeat, device, progress):
    row = {"codec": cname, "ratio_target": ratio, "status": "ok"}
    try:
        files, decoded, enc_s, search_s, short, under, notes, settings, configs = {}, {}, 0.0, 0.0, [], [], [], [], {}
        for k, s in given.items():
            target = max(1, int(round(s.nbytes / ratio)))
            cache.clear()                                  # the whole search, cold: what a budget costs
            t = time.perf_counter()
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)      # judged below from the size itself
                data, used, _ = encode_to_size(codec, s, target, rel_tol=rel_tol, device=device)
            search_s += time.perf_counter() - t
            if len(data) / target - 1 > rel_tol:
                short.append(f"{k} {len(data)} B for {target} B ({100 * (len(data) / target - 1):+.0f} %)")
            elif len(data) / target - 1 < -rel_tol:
                under.append(f"{k} {len(data)} B for {target} B ({100 * (len(data) / target - 1):+.0f} %)")
            cache.clear()                                  # a cold encode: learning included
            t = time.perf_counter()
            fresh = used.encode(s, device=device, progress=False)
            enc_s += time.perf_counter() - t
            if fresh != data:
                notes.append(f"{k}: the timed re-encode gave other bytes (not deterministic)")
            files[k] = data
            decoded[k] = decode(data, device=device)
            configs[k] = used.get_config()
            knob = rate_knob(used)[0]
            value = used.get_config()[knob]
            settings.append(f"{k}: {knob}={value:.4g}" if isinstance(value, float) else f"{k}: {knob}={value}")
        renderer, row["shader"] = renderer_for(files, decoded, device)
        img, row["shade_ms"] = _images(renderer, gb, repeat)
        nbytes = sum(len(d) for d in files.values())
        row.update(bytes=nbytes, ratio=sum(s.nbytes for s in given.values()) / nbytes, encode_s=enc_s, search_s=search_s,
                   **_image_figures(conv_img, img, fg, exposure), snr_conv_db=slf_snr(converged, decoded),
                   snr_input_db=slf_snr(given, decoded), snr_conv_transfer_db=slf_snr_transfer(converged, decoded),
                   objects=per_object(converged, decoded, given), settings="; ".join(settings), config=configs)
        if short:
            row["status"] = "budget not reached: nearest " + ", ".join(short)
        elif under:
            row["status"] = "ok, under budget (needs no more): " + ", ".join(under)
        if notes:
            row["status"] += "; " + " ".join(notes)
    except Exception as e:          # one failure is one row: the rest of the run still comes out
        row["status"] = "failed: " + " ".join(f"{type(e).__name__}: {e}".split())
        print(f"judge: {cname} at {ratio}:1 failed: {row['status']}", file=sys.stderr)
    return row


def object_tag(name: str) -> str:
    """An object's name as a summary key's part (word characters only)."""
    return re.sub(r"\W", "_", str(name))


def _reached(r) -> bool:
    return str(r.get("status", "")).startswith("ok") and r.get("image_psnr_db") is not None


def summary(rows) -> dict:
    """Per ratio R of :data:`COMPARE_RATIOS` present: ``eob_minus_best_other_db@R`` (EOB's image
    PSNR minus the best other codec's, both within budget), ``best_other@R``, per object the SLF
    SNR margins, ``encode_vs_cpca@R`` (EOB's encode seconds over CPCA's, both within budget),
    ``search_vs_cpca@R`` (the same of the rate searches' seconds); then EOB at 20:1
    against the uncompressed low-spp input (``noisy input`` if the input was denoised, else
    ``input``). A figure that cannot be given is None, and ``why`` says why."""
    codec_rows = [r for r in rows if r["codec"] not in ("input", "noisy input")]
    out, why = {}, {}

    def eob_at(ratio, key):
        e = next((r for r in codec_rows if r["codec"] == "eob" and r["ratio_target"] == ratio), None)
        if e is None:
            why[key] = f"no eob row at {ratio}:1"
        elif not _reached(e):
            real = f"{e['ratio']:.1f}:1, {e['image_psnr_db']:.2f} dB" if e.get("ratio") else "no file"
            why[key] = f"eob missed the {ratio}:1 budget ({real}): {e['status']}"
        else:
            return e
        return None

    for ratio in COMPARE_RATIOS:
        here = [r for r in codec_rows if r["ratio_target"] == ratio]
        if not here:
            continue
        key = f"eob_minus_best_other_db@{ratio}"
        out[key] = out[f"best_other@{ratio}"] = None
        e = eob_at(ratio, key)
        others = [r for r in here if r["codec"] != "eob" and _reached(r)]
        if not others:
            why.setdefault(key, f"no other codec reached {ratio}:1")
        elif e is not None:
            best = max(others, key=lambda r: r["image_psnr_db"])
            out[key] = e["image_psnr_db"] - best["image_psnr_db"]
            out[f"best_other@{ratio}"] = best["codec"]
        # EOB's encode time over CPCA's at the same budget (both reached it): what rate control costs.
        cpca = next((r for r in others if r["codec"] == "cpca"), None)
        for what in ("encode", "search"):
            if e is not None and cpca is not None and e.get(f"{what}_s") and cpca.get(f"{what}_s"):
                out[f"{what}_vs_cpca@{ratio}"] = e[f"{what}_s"] / cpca[f"{what}_s"]
        # Per object, the SLF SNR against the converged capture (linear; y: in the transfer's domain).
        if e is not None and others and e.get("objects"):
            for obj in e["objects"]:
                for fig, tag in (("snr_conv_db", "snr"), ("snr_conv_transfer_db", "snr_y")):
                    theirs = [r["objects"][obj][fig] for r in others if obj in r.get("objects", {})]
                    if theirs:
                        out[f"eob_minus_best_other_{tag}_{object_tag(obj)}@{ratio}"] = e["objects"][obj][fig] - max(theirs)
    low = next((r for r in rows if r["codec"] == "noisy input"), None) or \
        next((r for r in rows if r["codec"] == "input"), None)
    if low is not None and any(r["ratio_target"] == 20 for r in codec_rows):
        key = "eob20_minus_lowspp_input_db"
        e = eob_at(20, key)
        out[key] = None if e is None else e["image_psnr_db"] - low["image_psnr_db"]
        out["eob20_beats_lowspp_input"] = None if e is None else bool(out[key] >= 0)
    out["why"] = why
    return out


# Output ---------------------------------------------------------------------------------------

def fmt(v, nd=2):
    if v is None:
        return "-"
    if isinstance(v, float):
        return "nan" if math.isnan(v) else ("inf" if math.isinf(v) else f"{v:.{nd}f}")
    return str(v)


def table(rows) -> str:
    """The rows as a Markdown table."""
    head = ("codec", "ratio", "bytes", "real ratio", "image PSNR dB", "SNR vs conv dB", "SNR vs input dB",
            "SNR vs conv (transfer) dB", "encode s", "search s", "shade ms", "shader", "status")
    keys = ("codec", "ratio_target", "bytes", "ratio", "image_psnr_db", "snr_conv_db", "snr_input_db",
            "snr_conv_transfer_db", "encode_s", "search_s", "shade_ms", "shader", "status")
    nd = {"ratio": 1, "shade_ms": 3}
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        cells = [(f"{r['ratio_target']}:1" if k == "ratio_target" else fmt(r.get(k), nd.get(k, 2))).replace("|", "/")
                 for k in keys]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def object_table(rows) -> str:
    """Per row, each object's SNR against the converged SLF (linear / transfer), and the image
    PSNR of each view, as a Markdown table."""
    objs = list(next((r["objects"] for r in rows if r.get("objects")), {}))
    nviews = max((len(r.get("image_psnr_views_db") or ()) for r in rows), default=0)
    head = ["codec", "ratio"] + [f"{o} SNR conv dB (lin / transfer)" for o in objs] + \
        [f"view {i} PSNR dB" for i in range(nviews)]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        o = r.get("objects") or {}
        cells = [r["codec"], f"{r['ratio_target']}:1"] + \
            [f"{fmt(o[k]['snr_conv_db'])} / {fmt(o[k]['snr_conv_transfer_db'])}" if k in o else "-" for k in objs] + \
            [fmt(v) for v in (r.get("image_psnr_views_db") or [None] * nviews)]
        lines.append("| " + " | ".join(c.replace("|", "/") for c in cells) + " |")
    return "\n".join(lines)


def to_json(obj) -> str:
    return json.dumps(json_safe(obj), indent=1)
