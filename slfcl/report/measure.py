"""The measurement of ``slfcl report``: every codec at every byte budget (rate search, a fresh
timed encode, decode, shading from the codes or the decoded SLF), and the EOB iteration sweep.
The module :mod:`slfcl.report` says what each figure means."""
from __future__ import annotations

import contextlib
import math
import sys
import time
import traceback
import warnings

import numpy as np

from .. import cache
from ..codecs import codec_class, decode, get_codec
from ..container import unpack
from ..gbuffer import GBuffer
from ..metrics import noise_snr_db, psnr_db, snr_db, tonemap
from ..rate import encode_to_size, rate_knob
from ..render import Renderer

CODEC_NAMES = ("eob", "cpca", "sh", "ksvd")


class ProgressLines:
    """Progress over ``items``: tqdm's bar where the progress stream (stderr) is a terminal, else
    (a log file, a pipe) one plain line per item as it starts, flushed: ``report 3/20: eob @ 20:1
    (elapsed 41 s)``, and one when all are done. ``set_postfix_str`` names the item (as tqdm's)."""

    def __init__(self, items, desc: str, unit: str, enabled: bool, stream=None):
        self.items, self.desc, self.unit, self.enabled = list(items), desc, unit, enabled
        self.stream = stream if stream is not None else sys.stderr
        self.bar = None
        self.label = ""
        isatty = getattr(self.stream, "isatty", None)
        if enabled and isatty is not None and isatty():
            from tqdm.auto import tqdm
            self.bar = tqdm(self.items, desc=desc, unit=unit, file=self.stream)

    def set_postfix_str(self, text: str):
        self.label = text
        if self.bar is not None:
            self.bar.set_postfix_str(text)
        elif self.enabled:
            print(f"{self.desc} {self._i + 1}/{len(self.items)}: {text} (elapsed {time.perf_counter() - self._t0:.0f} s)",
                  file=self.stream, flush=True)

    def __iter__(self):
        if self.bar is not None:
            yield from self.bar
            return
        self._t0 = time.perf_counter()
        for self._i, item in enumerate(self.items):
            yield item
        if self.enabled:
            print(f"{self.desc}: {len(self.items)} {self.unit}s done in {time.perf_counter() - self._t0:.0f} s",
                  file=self.stream, flush=True)
DEFAULT_BUDGETS = ("10", "20", "30", "60", "100")   # five points: curves a user can judge
DEFAULT_ITERATIONS = (0, 1, 2, 4, 8)
SYNTHETIC_VIEW = (360, 640)          # (H, W) of the timing view when no G-buffer is given
COLUMNS = ("codec", "settings", "budget", "target_bytes", "bytes", "ratio", "snr_db", "image_psnr_db",
           "psnr_vs_raw_db", "encode_s", "encode_cold", "decode_s", "shade_ms", "shader", "search_trials", "search_s", "status")


# The report's settings where they differ from the class defaults: K-SVD's default 256 atoms are
# a 256 x D float16 dictionary (393 kB at 16x16x3), more than a whole 20:1 budget of the built-in
# teapot; 64 atoms leave most of the bytes to the codes.
REPORT_DEFAULTS = {"ksvd": {"n_atoms": 64}}


def default_codec(name: str, **params):
    """The codec compared under ``name``: class defaults, then :data:`REPORT_DEFAULTS`, then ``params``."""
    return get_codec({"id": name, **REPORT_DEFAULTS.get(name, {}), **params})


@contextlib.contextmanager
def blas_threads(n):
    """BLAS limited to ``n`` threads (None or 0: the library's own choice): multi-threaded BLAS on
    the codecs' many small SVDs oversubscribes a busy machine (docs/MEASUREMENTS.md)."""
    if not n:
        yield
        return
    from threadpoolctl import threadpool_limits
    with threadpool_limits(int(n), "blas"):
        yield


def parse_budget(value) -> tuple[str, float]:
    """A budget: a number or "30", "30x", "30:1" is a compression ratio; "40000B", "40kB", "1.5MB"
    are bytes (k = 1000). -> ("ratio" | "bytes", value)."""
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        kind, v = "ratio", float(value)
    else:
        s = str(value).strip()
        units = (("MB", 1e6), ("kB", 1e3), ("KB", 1e3), ("B", 1.0))
        for suffix, scale in units:
            if s.endswith(suffix):
                kind, v = "bytes", _number(s[:-len(suffix)], value) * scale
                break
        else:
            kind, v = "ratio", _number(s[:-2] if s.endswith(":1") else s.rstrip("x"), value)
    if not (math.isfinite(v) and v > 0) or (kind == "ratio" and v < 1):
        raise ValueError(f"budget {value!r} must be a compression ratio >= 1 or a positive byte count")
    return kind, v


def _number(s, original) -> float:
    try:
        return float(s)
    except ValueError:
        raise ValueError(f"budget {original!r} is neither a ratio (30, 30x) nor bytes (40000B, 40kB)") from None


def budget_label(kind: str, v: float) -> str:
    return f"{v:g}x" if kind == "ratio" else f"{int(round(v))}B"


def choose_object(slfs: dict, name=None):
    """(name, SLF) of the object to report on: ``name``, else the one with the most valid texels."""
    if not slfs:
        raise ValueError("no surface light field given")
    if name is not None:
        if name not in slfs:
            raise ValueError(f"no object {name!r}; there are {', '.join(slfs)}")
        return name, slfs[name]
    best = max(slfs, key=lambda k: slfs[k].n_valid)
    return best, slfs[best]


def atlas_view(slf, name: str, shape=SYNTHETIC_VIEW):
    """A view of one object for timing when no G-buffer is given: uv sweeps the whole atlas
    (neighbouring pixels on neighbouring texels, as in a real view), the direction sweeps the
    hemisphere from grazing to normal."""
    h, w = shape
    y, x = np.mgrid[0:h, 0:w]
    uv = np.stack([(x + 0.5) / w, (y + 0.5) / h], axis=-1)
    th = np.radians(85) * (x / max(w - 1, 1))
    ph = 2 * np.pi * (y / max(h, 1))
    d = np.stack([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)], axis=-1)
    return GBuffer(np.zeros((h, w), np.int32), uv, d, [name])


def _settings(codec) -> str:
    """The knob the rate search set, then every parameter that differs from the class default."""
    cfg = codec.get_config()
    knob = rate_knob(codec)[0]
    base = type(codec)().get_config()
    fmt = (lambda v: f"{v:.4g}" if isinstance(v, float) else str(v))
    parts = [f"{knob}={fmt(cfg[knob])}"] + [f"{k}={fmt(v)}" for k, v in cfg.items()
                                              if k not in ("id", knob) and base.get(k) != v]
    return " ".join(parts)


def start_near(codec, slf, trials: list, target: int):
    """``codec`` with its rate knob set where the ``trials`` of other budgets (knob value, bytes)
    put ``target`` bytes: interpolated in log size between the two trials around it (the knob on
    its own scale), else the trial nearest in size; ``codec`` itself without trials. The search
    then starts next to the target instead of at the codec's default. The size only grows (or
    only falls) with the knob, so of trials with the same bytes (a flat, e.g. where the codec's
    largest file is reached) the one nearest the target's side is the bracket's end."""
    if not trials:
        return codec                      # (and the knob's range, which may cost learning, not asked)
    name, lo, hi, scale, decreasing = rate_knob(codec, slf)
    pts = [(math.log(t["bytes"]), float(t[name])) for t in trials if t.get("bytes", 0) > 0 and name in t]
    if not pts:
        return codec
    f = (lambda v: math.log(v)) if scale == "log" else (lambda v: v)
    inv = (lambda t: math.exp(t)) if scale == "log" else (lambda t: t)
    goal = math.log(target)
    # toward larger files: a larger knob (a smaller one where it is decreasing)
    up = (lambda p: -p[1]) if decreasing else (lambda p: p[1])
    below = [p for p in pts if p[0] <= goal]
    above = [p for p in pts if p[0] > goal]
    if below and above:
        (g0, v0), (g1, v1) = max(below, key=up), min(above, key=up)
    if below and above and g1 > g0 and min(v0, v1) > (0 if scale == "log" else -math.inf):
        value = inv(f(v0) + (goal - g0) / (g1 - g0) * (f(v1) - f(v0)))
    else:
        value = min(pts, key=lambda p: abs(p[0] - goal))[1]
    value = min(max(value, lo), hi)
    if value == 0 and scale == "log":
        return codec
    return get_codec({**codec.get_config(), name: value})


def _fresh_encode(codec, slf, device, cold=True):
    """(bytes, seconds) of one encode: cold (the learned-state cache, slfcl.cache, emptied first),
    or reusing what is learned already (the clusters and dictionaries of another budget)."""
    if cold:
        cache.clear()
    t = time.perf_counter()
    data = codec.encode(slf, device=device, progress=False)
    return data, time.perf_counter() - t


def shade(renderer, gb, repeat=3):
    """(image, best kernel ms of ``repeat`` launches) after one warm-up launch."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)     # other objects of the view shade black
        img = renderer.render(gb)
        best = math.inf
        for _ in range(max(1, int(repeat))):
            img = renderer.render(gb)
            best = min(best, renderer.timing["kernel_ms"])
    return img, best


def renderer_for(files: dict, decoded: dict, device=None):
    """(renderer, shader name) for one codec's objects: from the codes where the codec's shader
    takes every file (CPCA's sums linearly: not a file coded in a transfer), named by the codec;
    else the decoded SLFs by the raw shader (``"raw*"``)."""
    headers = [unpack(d)[0] for d in files.values()]
    classes = {codec_class(h) for h in headers}
    if len(classes) == 1 and all(next(iter(classes)).shades_codes(h) for h in headers):
        return Renderer(files, device=device), next(iter(classes)).codec_id
    return Renderer(decoded, device=device), "raw*"


def image_psnr(ref_img, img, fg, exposure=1.0) -> float:
    """PSNR (dB, peak 1) of the sRGB tone-mapped images (:func:`slfcl.metrics.tonemap`) over the
    pixels ``fg``, nan where there are none; a one-channel image is compared as grey. Lists of
    images and masks (views): one PSNR over all their pixels."""
    if not isinstance(ref_img, (list, tuple)):
        ref_img, img, fg = [ref_img], [img], [fg]
    if not any(f.any() for f in fg):
        return float("nan")
    pairs = [(tonemap(r, exposure), tonemap(i, exposure)) for r, i in zip(ref_img, img)]
    pairs = [(np.repeat(a, 3, axis=-1) if a.shape[-1] < b.shape[-1] else a,
              np.repeat(b, 3, axis=-1) if b.shape[-1] < a.shape[-1] else b) for a, b in pairs]
    return psnr_db(np.concatenate([a[f] for (a, _), f in zip(pairs, fg)]),
                   np.concatenate([b[f] for (_, b), f in zip(pairs, fg)]))


def lod_caps(maxk: int) -> list:
    """The caps of the level-of-detail curve: 1, 2, 4, ... below the largest count, then all."""
    caps = [1 << k for k in range(max(int(maxk), 1).bit_length()) if (1 << k) < maxk]
    return caps + [max(int(maxk), 1)]


def lod_curve(renderer, gb, raw_img, fg, repeat, single=None) -> list:
    """Frame time and image PSNR (against the uncompressed SLF's render) of each cap of
    :func:`lod_caps` on one view: [{"lod", "shade_ms", "psnr_vs_raw_db", "bound_mean",
    "single_pass_ms"}] (the last with ``single``, the same file's single-pass renderer, whose time
    follows the coefficient count; the cell cache's hardly does)."""
    out = []
    for cap in lod_caps(renderer.maxk):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)     # other objects of the view shade black
            pt = _lod_point(renderer, gb, raw_img, fg, repeat, cap)
            if single is not None:
                pt["single_pass_ms"] = _lod_point(single, gb, raw_img, fg, repeat, cap)["shade_ms"]
            out.append(pt)
    return out


def _lod_point(renderer, gb, raw_img, fg, repeat, cap) -> dict:
    renderer.render(gb, lod=cap)                   # warm-up
    best, img = math.inf, None
    for _ in range(max(1, repeat)):
        img = renderer.render(gb, lod=cap)
        best = min(best, renderer.timing["kernel_ms"])
    bound = renderer.lod_error_bound(cap)
    return {"lod": cap, "shade_ms": best, "psnr_vs_raw_db": image_psnr(raw_img, img, fg),
            "bound_mean": float(bound.mean()) if bound.size else 0.0}


def measure_codecs(slf, name, codecs: dict, budgets, gb=None, reference=None, device=None, progress=True,
                   repeat=3, rel_tol=0.02, keep_images=True, blas=1):
    """Encode, decode and shade every codec at every budget. -> (rows, extras): rows as
    :data:`COLUMNS` (+ "config", "trials"); extras holds "raw" (the uncompressed row), "images"
    ({budget: {codec: frame}}) when a view is given, "stats" ({(codec, budget): stats_}), "gb".
    ``blas``: BLAS threads during the encodes (:func:`blas_threads`)."""
    with blas_threads(blas):
        return _measure(slf, name, codecs, budgets, gb, reference, device, progress, repeat, rel_tol, keep_images)


def _measure(slf, name, codecs, budgets, gb, reference, device, progress, repeat, rel_tol, keep_images):
    real_view = gb is not None
    view = gb if real_view else atlas_view(slf, name)
    fg = view.object_index == (view.objects.index(name) if name in view.objects else -2)
    if real_view and not fg.any():
        warnings.warn(f"the G-buffer shows no pixel of object {name!r}", stacklevel=2)
    ref = slf.radiance[slf.mask]
    raw_img, raw_ms = shade(Renderer({name: slf}, device=device), view, repeat)
    raw_row = {"codec": "raw", "settings": "uncompressed float32", "budget": "-", "target_bytes": slf.nbytes,
               "bytes": slf.nbytes, "ratio": 1.0, "snr_db": math.inf,
               "image_psnr_db": image_psnr(reference, raw_img, fg) if reference is not None else None,
               "psnr_vs_raw_db": None, "encode_s": None, "decode_s": None, "shade_ms": raw_ms, "shader": "raw",
               "status": "ok", "noise_snr_db": None if slf.variance is None else
               noise_snr_db(ref, slf.variance[slf.mask])}
    extras = {"raw": raw_row, "images": {}, "stats": {}, "files": {}, "gb": view, "raw_image": raw_img, "fg": fg}
    rows = []
    # A codec's budgets one after the other: its first budget's encode is timed cold, the later
    # ones reuse the clusters and dictionaries learned there (slfcl.cache; training depends on
    # neither the rate knob nor the budget), as a user coding one object at several rates would.
    jobs = [(c, b) for c in codecs for b in budgets]
    bar = ProgressLines(jobs, "report", "encode", progress)
    seen: dict = {}                   # per codec: the rate-search trials so far (knob value, bytes)
    for cname, (kind, v) in bar:
        label = budget_label(kind, v)
        bar.set_postfix_str(f"{cname} @ {label}")
        target = int(round(slf.nbytes / v)) if kind == "ratio" else int(round(v))
        row = {"codec": cname, "budget": label, "target_bytes": target, "status": "ok"}
        try:
            row["encode_cold"] = (kind, v) == tuple(budgets[0])
            if row["encode_cold"]:
                # One cold encode (the learned state emptied) at the search's start: what learning
                # costs, measured once; what it learns then serves the search and the other budgets.
                _, cold_s = _fresh_encode(codecs[cname], slf, device, cold=True)
            # the search starts where this codec's trials at the other budgets put the target
            codec = start_near(codecs[cname], slf, seen.setdefault(cname, []), target)
            t0 = time.perf_counter()
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always", RuntimeWarning)
                data, used, trials = encode_to_size(codec, slf, target, rel_tol=rel_tol, device=device)
            row["search_s"] = time.perf_counter() - t0
            row["search_trials"] = len(trials)
            seen[cname] += trials
            row["trials"] = trials
            notes = [str(w.message) for w in caught if issubclass(w.category, RuntimeWarning)]
            fresh, row["encode_s"] = _fresh_encode(used, slf, device, cold=False)
            if row["encode_cold"]:
                # cold = this encode + the learning: the cold encode at the start less the search's
                # first trial, the same setting encoded again with what it had learned
                first = trials[0]
                knob = rate_knob(codec)[0]
                warm_s = first["seconds"] if math.isclose(first[knob], getattr(codec, knob), rel_tol=1e-12) else \
                    _fresh_encode(codec, slf, device, cold=False)[1]
                row["learn_s"] = max(cold_s - warm_s, 0.0)
                row["encode_s"] += row["learn_s"]
            if fresh != data:
                notes.append("the timed re-encode gave other bytes (not deterministic); its file is used")
                data = fresh
            extras["stats"][(cname, label)] = getattr(used, "stats_", None)
            row["config"] = used.get_config()
            row["settings"] = _settings(used)
            row["bytes"] = len(data)
            row["ratio"] = slf.nbytes / len(data)
            extras["files"][(cname, label)] = data
            decode(data, device=device)
            t = time.perf_counter()
            back = decode(data, device=device)
            row["decode_s"] = time.perf_counter() - t
            row["snr_db"] = snr_db(ref, back.radiance[slf.mask])
            renderer, row["shader"] = renderer_for({name: data}, {name: back}, device)
            img, row["shade_ms"] = shade(renderer, view, repeat)
            if getattr(renderer, "cell_cache", False):    # the single-pass shader too, for comparisons
                single = Renderer({name: data}, device=device, cell_cache=False)
                row["single_pass_ms"] = shade(single, view, repeat)[1]
                if real_view and used.codec_id == "eob":      # the level of detail: EOB's coefficient prefixes
                    row["lod"] = lod_curve(renderer, view, raw_img, fg, repeat, single)
            if real_view:
                row["psnr_vs_raw_db"] = image_psnr(raw_img, img, fg)
                if reference is not None:
                    row["image_psnr_db"] = image_psnr(reference, img, fg)
                if keep_images:
                    extras["images"].setdefault(label, {})[cname] = img
            if notes:
                row["status"] = "ok; " + " ".join(notes)
        except Exception as e:      # one failure is one row: the rest of the report still comes out
            msg = " ".join(f"{type(e).__name__}: {e}".split())
            row["status"] = f"failed: {msg}"
            print(f"slfcl report: {cname} at {label} failed: {msg}", file=sys.stderr)
            if progress:
                traceback.print_exc(file=sys.stderr)
        rows.append(row)
    sort_rows(rows, budgets, list(codecs))
    return rows, extras


def sort_rows(rows: list, budgets, names: list) -> None:
    """``rows`` in place by budget, then codec as ``names`` lists them (as the tables list them)."""
    order = {budget_label(*b): i for i, b in enumerate(budgets)}
    rows.sort(key=lambda r: (order[r["budget"]], names.index(r["codec"])))


def eob_sweep(codec, slf, iterations=DEFAULT_ITERATIONS, device=None, progress=True, blas=1):
    """EOB at ``codec``'s settings with max_iter = each of ``iterations`` and tol = 0: per run
    max_iter, iterations run, encode seconds, bytes, SNR, and the training record (stats_)."""
    ref = slf.radiance[slf.mask]
    out = []
    bar = ProgressLines(iterations, "EOB iterations", "run", progress)
    for m in bar:
        bar.set_postfix_str(f"max_iter {m}")
        c = get_codec({**codec.get_config(), "max_iter": int(m), "tol": 0.0})
        cache.clear()                       # a cold encode: training included
        with blas_threads(blas):
            t = time.perf_counter()
            data = c.encode(slf, device=device, progress=False)
            sec = time.perf_counter() - t
        tr = c.stats_["training"]
        out.append({"max_iter": int(m), "iterations_run": max((len(x["energy"]) - 1 for x in tr), default=0),
                    "encode_s": sec, "train_s": c.stats_["seconds"].get("train", float("nan")), "bytes": len(data),
                    "snr_db": snr_db(ref, decode(data, device=device).radiance[slf.mask]), "training": tr})
    return out
