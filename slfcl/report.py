"""``slfcl report``: the codecs compared at equal bytes — error against size and against run time.

For one object's surface light field, every codec is encoded at every byte budget by
:func:`slfcl.rate.encode_to_size` (within 2 % of the target, everything in the file counted);
then per (codec, budget):

- **bytes, ratio** (raw float32 radiance of the valid texels / file bytes);
- **SNR** (dB) of the decoded radiance over the valid texels (:mod:`slfcl.metrics`);
- **encode s**: one fresh encode of the setting the rate search chose, learned-state caches
  cleared (the search's own trials are in ``report.json``); **decode s**: ``slfcl.decode`` of the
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
bytes). Each codec and budget runs in its own try: a failure is one row (status) and one line on
stderr, and everything else still comes out.
"""
from __future__ import annotations

import contextlib
import csv
import json
import math
import sys
import time
import traceback
import warnings
from pathlib import Path

import numpy as np

CODEC_NAMES = ("eob", "cpca", "sh", "ksvd")
DEFAULT_BUDGETS = ("30", "60")
DEFAULT_ITERATIONS = (0, 1, 2, 4, 8)
SYNTHETIC_VIEW = (360, 640)          # (H, W) of the timing view when no G-buffer is given
COLUMNS = ("codec", "settings", "budget", "target_bytes", "bytes", "ratio", "snr_db", "image_psnr_db",
           "psnr_vs_raw_db", "encode_s", "decode_s", "shade_ms", "shader", "search_trials", "search_s", "status")


# The report's settings where they differ from the class defaults: K-SVD's default 256 atoms are
# a 256 x D float16 dictionary (393 kB at 16x16x3), more than a whole 20:1 budget of the built-in
# teapot; 64 atoms leave most of the bytes to the codes.
REPORT_DEFAULTS = {"ksvd": {"n_atoms": 64}}


def default_codec(name: str, **params):
    """The codec compared under ``name``: class defaults, then :data:`REPORT_DEFAULTS`, then ``params``."""
    from . import baselines
    from .eob_codec import EOBCodec
    classes = {"eob": EOBCodec, "cpca": baselines.CPCACodec, "sh": baselines.SHCodec, "ksvd": baselines.KSVDCodec}
    if name not in classes:
        raise ValueError(f"unknown codec {name!r}; choose from {', '.join(CODEC_NAMES)}")
    return classes[name](**{**REPORT_DEFAULTS.get(name, {}), **params})


@contextlib.contextmanager
def blas_threads(n):
    """BLAS limited to ``n`` threads (None or 0: the library's own choice). Multi-threaded BLAS on
    the codecs' many small SVDs oversubscribes a busy machine: CPCA's encode measured 18x slower
    (25 s against 1.4 s) on a 2-core machine with one other busy process."""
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
    from .gbuffer import GBuffer
    h, w = shape
    y, x = np.mgrid[0:h, 0:w]
    uv = np.stack([(x + 0.5) / w, (y + 0.5) / h], axis=-1)
    th = np.radians(85) * (x / max(w - 1, 1))
    ph = 2 * np.pi * (y / max(h, 1))
    d = np.stack([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)], axis=-1)
    return GBuffer(np.zeros((h, w), np.int32), uv, d, [name])


def _settings(codec) -> str:
    """The knob the rate search set, then every parameter that differs from the class default."""
    from .rate import rate_knob
    cfg = codec.get_config()
    knob = rate_knob(codec)[0]
    base = type(codec)().get_config()
    fmt = (lambda v: f"{v:.4g}" if isinstance(v, float) else str(v))
    parts = [f"{knob}={fmt(cfg[knob])}"] + [f"{k}={fmt(v)}" for k, v in cfg.items()
                                              if k not in ("id", knob) and base.get(k) != v]
    return " ".join(parts)


def _fresh_encode(codec, slf, device):
    """(bytes, seconds) of one cold encode: the learned-state cache (slfcl.cache) emptied first."""
    from . import cache
    cache.clear()
    t = time.perf_counter()
    data = codec.encode(slf, device=device, progress=False)
    return data, time.perf_counter() - t


def _shade(renderer, gb, repeat):
    """(image, best kernel ms) after one warm-up launch."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)     # other objects of the view shade black
        img = renderer.render(gb)
        best = math.inf
        for _ in range(max(1, repeat)):
            img = renderer.render(gb)
            best = min(best, renderer.timing["kernel_ms"])
    return img, best


def _psnr(ref_img, img, fg):
    from .metrics import psnr_db, tonemap
    a, b = tonemap(ref_img), tonemap(img)
    if a.shape[-1] != b.shape[-1]:
        a, b = (np.repeat(x, 3, axis=-1) if x.shape[-1] == 1 else x for x in (a, b))
    return psnr_db(a[fg], b[fg]) if fg.any() else float("nan")


def measure_codecs(slf, name, codecs: dict, budgets, gb=None, reference=None, device=None, progress=True,
                   repeat=3, rel_tol=0.02, keep_images=True, blas=1):
    """Encode, decode and shade every codec at every budget. -> (rows, extras): rows as
    :data:`COLUMNS` (+ "config", "trials"); extras holds "raw" (the uncompressed row), "images"
    ({budget: {codec: frame}}) when a view is given, "stats" ({(codec, budget): stats_}), "gb".
    ``blas``: BLAS threads during the encodes (:func:`blas_threads`)."""
    with blas_threads(blas):
        return _measure(slf, name, codecs, budgets, gb, reference, device, progress, repeat, rel_tol, keep_images)


def _measure(slf, name, codecs, budgets, gb, reference, device, progress, repeat, rel_tol, keep_images):
    from tqdm.auto import tqdm

    from .baselines.render import CPCARenderer
    from .codecs import decode
    from .metrics import snr_db
    from .rate import encode_to_size
    from .render import Renderer
    real_view = gb is not None
    view = gb if real_view else atlas_view(slf, name)
    fg = view.object_index == (view.objects.index(name) if name in view.objects else -2)
    if real_view and not fg.any():
        warnings.warn(f"the G-buffer shows no pixel of object {name!r}", stacklevel=2)
    ref = slf.radiance[slf.mask]
    raw_img, raw_ms = _shade(Renderer({name: slf}, device=device), view, repeat)
    raw_row = {"codec": "raw", "settings": "uncompressed float32", "budget": "-", "target_bytes": slf.nbytes,
               "bytes": slf.nbytes, "ratio": 1.0, "snr_db": math.inf,
               "image_psnr_db": _psnr(reference, raw_img, fg) if reference is not None else None,
               "psnr_vs_raw_db": None, "encode_s": None, "decode_s": None, "shade_ms": raw_ms, "shader": "raw",
               "status": "ok"}
    extras = {"raw": raw_row, "images": {}, "stats": {}, "gb": view, "raw_image": raw_img, "fg": fg}
    rows = []
    jobs = [(c, b) for b in budgets for c in codecs]
    bar = tqdm(jobs, desc="report", unit="encode", disable=None if progress else True)
    for cname, (kind, v) in bar:
        label = budget_label(kind, v)
        bar.set_postfix_str(f"{cname} @ {label}")
        target = int(round(slf.nbytes / v)) if kind == "ratio" else int(round(v))
        row = {"codec": cname, "budget": label, "target_bytes": target, "status": "ok"}
        try:
            codec = codecs[cname]
            t0 = time.perf_counter()
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always", RuntimeWarning)
                data, used, trials = encode_to_size(codec, slf, target, rel_tol=rel_tol, device=device)
            row["search_s"] = time.perf_counter() - t0
            row["search_trials"] = len(trials)
            row["trials"] = trials
            notes = [str(w.message) for w in caught if issubclass(w.category, RuntimeWarning)]
            fresh, row["encode_s"] = _fresh_encode(used, slf, device)
            if fresh != data:
                notes.append("the timed re-encode gave other bytes (not deterministic); its file is used")
                data = fresh
            extras["stats"][(cname, label)] = getattr(used, "stats_", None)
            row["config"] = used.get_config()
            row["settings"] = _settings(used)
            row["bytes"] = len(data)
            row["ratio"] = slf.nbytes / len(data)
            decode(data, device=device)
            t = time.perf_counter()
            back = decode(data, device=device)
            row["decode_s"] = time.perf_counter() - t
            row["snr_db"] = snr_db(ref, back.radiance[slf.mask])
            if cname == "eob":
                renderer, row["shader"] = Renderer({name: data}, device=device), "eob"
            elif cname == "cpca":
                renderer, row["shader"] = CPCARenderer({name: data}, device=device), "cpca"
            else:
                renderer, row["shader"] = Renderer({name: back}, device=device), "raw*"
            img, row["shade_ms"] = _shade(renderer, view, repeat)
            if real_view:
                row["psnr_vs_raw_db"] = _psnr(raw_img, img, fg)
                if reference is not None:
                    row["image_psnr_db"] = _psnr(reference, img, fg)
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
    return rows, extras


def eob_sweep(codec, slf, iterations=DEFAULT_ITERATIONS, device=None, progress=True, blas=1):
    """EOB at ``codec``'s settings with max_iter = each of ``iterations`` and tol = 0: per run
    max_iter, iterations run, encode seconds, bytes, SNR, and the training record (stats_)."""
    from tqdm.auto import tqdm

    from . import cache
    from .codecs import decode, get_codec
    from .metrics import snr_db
    ref = slf.radiance[slf.mask]
    out = []
    for m in tqdm(list(iterations), desc="EOB iterations", unit="run", disable=None if progress else True):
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


# Output ---------------------------------------------------------------------------------------

def _fmt(v, nd=2):
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return ""
    if isinstance(v, float):
        return "inf" if math.isinf(v) else f"{v:.{nd}f}"
    return str(v)


def write_tables(rows, out: Path, notes) -> list[Path]:
    csv_path, md_path = out / "report.csv", out / "report.md"
    with open(csv_path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(COLUMNS + ("config",))
        for r in rows:
            w.writerow([("" if r.get(k) is None else r.get(k)) for k in COLUMNS] + [json.dumps(r.get("config"))])
    head = ("codec", "settings", "budget", "bytes", "ratio", "SNR dB", "image PSNR dB", "PSNR vs raw dB",
            "encode s", "decode s", "shade ms/frame", "shader", "status")
    keys = ("codec", "settings", "budget", "bytes", "ratio", "snr_db", "image_psnr_db", "psnr_vs_raw_db",
            "encode_s", "decode_s", "shade_ms", "shader", "status")
    nd = {"ratio": 1, "encode_s": 2, "decode_s": 3, "shade_ms": 2}
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        cells = [_fmt(r.get(k), nd.get(k, 2)).replace("|", "/") for k in keys]
        lines.append("| " + " | ".join(cells) + " |")
    md_path.write_text("# slfcl report\n\n" + "\n".join(lines) + "\n\n" + "\n".join(f"- {n}" for n in notes) + "\n")
    return [csv_path, md_path]


def _plt():
    try:
        import matplotlib
    except ImportError:
        raise RuntimeError("the report's plots need matplotlib: pip install slfcl[report]") from None
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


COLOURS = {"eob": "C3", "cpca": "C0", "sh": "C2", "ksvd": "C1", "raw": "k"}


def _ok(rows):
    return [r for r in rows if r["status"].startswith("ok") and r.get("snr_db") is not None]


def plot_rate_distortion(rows, out: Path, title: str) -> Path:
    plt = _plt()
    ok = _ok(rows)
    with_img = any(r.get("image_psnr_db") is not None for r in ok)
    fig, axes = plt.subplots(1, 2 if with_img else 1, figsize=(11 if with_img else 6, 4.2), squeeze=False)
    for cname in dict.fromkeys(r["codec"] for r in ok):
        rs = sorted((r for r in ok if r["codec"] == cname), key=lambda r: r["bytes"])
        x = [r["bytes"] for r in rs]
        axes[0, 0].plot(x, [r["snr_db"] for r in rs], "o-", color=COLOURS.get(cname), label=cname)
        if with_img:
            axes[0, 1].plot(x, [r.get("image_psnr_db") for r in rs], "o-", color=COLOURS.get(cname), label=cname)
    axes[0, 0].set(xscale="log", xlabel="file bytes", ylabel="SNR of the radiance (dB)", title="rate-distortion")
    if with_img:
        axes[0, 1].set(xscale="log", xlabel="file bytes", ylabel="image PSNR vs reference (dB)",
                       title="rendered view (sRGB, peak 1)")
    for ax in axes.ravel():
        ax.grid(True, which="both", alpha=0.3)
        ax.legend()
    fig.suptitle(title, fontsize=9)
    fig.tight_layout(rect=(0, 0, 1, 0.92))
    p = out / "rate_distortion.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    return p


def plot_error_vs_time(rows, out: Path, title: str, raw_row=None) -> Path:
    plt = _plt()
    ok = _ok(rows)
    fig, axes = plt.subplots(1, 3, figsize=(14, 4.2))
    for ax, key, label in zip(axes, ("encode_s", "decode_s", "shade_ms"),
                              ("encode seconds", "decode seconds", "shade ms / frame (kernel)")):
        for cname in dict.fromkeys(r["codec"] for r in ok):
            rs = [r for r in ok if r["codec"] == cname and r.get(key) is not None]
            mk = "s" if rs and rs[0].get("shader") == "raw*" and key == "shade_ms" else "o"
            ax.plot([r[key] for r in rs], [r["snr_db"] for r in rs], mk, color=COLOURS.get(cname),
                    label=cname + (" (raw shader)" if mk == "s" else ""), ms=7)
            for r in rs:
                ax.annotate(r["budget"], (r[key], r["snr_db"]), fontsize=7, xytext=(3, 3), textcoords="offset points")
        if key == "shade_ms" and raw_row is not None:
            ax.axvline(raw_row["shade_ms"], color="k", ls=":", label="uncompressed (raw shader)")
        ax.set(xscale="log", xlabel=label, ylabel="SNR (dB)")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle("error against run time — " + title, fontsize=9)
    fig.tight_layout(rect=(0, 0, 1, 0.92))
    p = out / "error_vs_time.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    return p


def plot_eob_iterations(sweep, out: Path, title: str) -> Path:
    plt = _plt()
    fig, axes = plt.subplots(1, 3, figsize=(14, 4.2))
    last = max(sweep, key=lambda s: s["max_iter"])
    total = None
    for c in last["training"]:
        e = np.asarray(c["energy"], np.float64)
        if e.size == 0 or e[0] <= 0:
            continue
        axes[0].plot(np.arange(e.size), e / e[0], color="0.7", lw=0.8)
        pad = np.full(last["max_iter"] + 1, e[-1])
        pad[:e.size] = e
        total = pad if total is None else total + pad
    if total is not None:
        axes[0].plot(np.arange(total.size), total / total[0], "o-", color="C3", label="all clusters")
        axes[0].legend()
    axes[0].set(xlabel="training iteration", ylabel="training energy / initial",
                title=f"EOB training (max_iter={last['max_iter']}, grey: clusters)")
    for ax, key, label in ((axes[1], "snr_db", "SNR (dB)"), (axes[2], "bytes", "file bytes")):
        ax.plot([s["encode_s"] for s in sweep], [s[key] for s in sweep], "o-", color="C3")
        for s in sweep:
            ax.annotate(f"{s['max_iter']}", (s["encode_s"], s[key]), fontsize=8, xytext=(3, 3), textcoords="offset points")
        ax.set(xlabel="encode seconds (labels: max_iter)", ylabel=label, title=f"{label} against encode time")
    for ax in axes:
        ax.grid(True, alpha=0.3)
    fig.suptitle("cost of each further EOB iteration (fixed tolerance, tol=0) — " + title, fontsize=9)
    fig.tight_layout(rect=(0, 0, 1, 0.92))
    p = out / "eob_iterations.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    return p


def crop_window(img, fg, side):
    """(y0, x0, side): the window of the most detail (variance of the tone-mapped image) among
    those mostly on the object."""
    from .metrics import tonemap
    h, w = fg.shape
    side = int(max(8, min(side, h, w)))
    g = tonemap(img).mean(axis=-1)
    best, pos = -1.0, (0, 0)
    step = max(1, side // 4)
    for y in range(0, h - side + 1, step):
        for x in range(0, w - side + 1, step):
            m = fg[y:y + side, x:x + side]
            cov = m.mean()
            if cov < 0.6 and best >= 0:
                continue
            score = float(g[y:y + side, x:x + side][m].var()) * cov if m.any() else 0.0
            if score > best:
                best, pos = score, (y, x)
    return pos[0], pos[1], side


def plot_crops(label, images: dict, raw_img, reference, fg, rows, out: Path) -> Path:
    from .metrics import tonemap
    plt = _plt()
    h, w = fg.shape
    y0, x0, s = crop_window(raw_img, fg, max(32, min(h, w) // 2))
    panels = ([("reference (path traced)", reference, None)] if reference is not None else []) + \
        [("uncompressed SLF", raw_img, None)]
    by = {r["codec"]: r for r in rows if r["budget"] == label}
    for cname, img in images.items():
        r = by.get(cname, {})
        psnr = r.get("image_psnr_db") if r.get("image_psnr_db") is not None else r.get("psnr_vs_raw_db")
        panels.append((f"{cname}: {r.get('bytes', '?')} B, SNR {_fmt(r.get('snr_db'))} dB\n"
                       f"PSNR {_fmt(psnr)} dB", img, None))
    fig, axes = plt.subplots(1, len(panels), figsize=(2.6 * len(panels), 3.1), squeeze=False)
    for ax, (t, img, _) in zip(axes[0], panels):
        im = tonemap(img[y0:y0 + s, x0:x0 + s])
        if im.shape[-1] == 1:
            im = np.repeat(im, 3, axis=-1)
        ax.imshow(im, interpolation="nearest")
        ax.set_title(t, fontsize=7)
        ax.axis("off")
    fig.suptitle(f"crop ({x0}, {y0}) {s}x{s} px at {label}: equal bytes per codec "
                 "(PSNR vs the reference if given, else vs the uncompressed SLF)", fontsize=8)
    fig.tight_layout(rect=(0, 0, 1, 0.92))
    p = out / f"crops_{label}.png"
    fig.savefig(p, dpi=120)
    plt.close(fig)
    return p


def _json_safe(o):
    if isinstance(o, dict):
        return {str(k): _json_safe(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_json_safe(v) for v in o]
    if isinstance(o, (np.floating, float)):
        f = float(o)
        return f if math.isfinite(f) else str(f)
    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, (str, int, bool)) or o is None:
        return o
    return str(o)


def run_report(slf, output, gbuffer=None, reference=None, codecs=CODEC_NAMES, budgets=DEFAULT_BUDGETS,
               object=None, iterations=DEFAULT_ITERATIONS, params=None, device=None, progress=True, repeat=3,
               blas=1) -> dict:
    """Write the report (see the module) into folder ``output``.

    slf        path of an SLF file (.exr, .npz, .npy), a SurfaceLightField, or {name: SLF}
    gbuffer    None, a path or a GBuffer of a view; reference: None, a path or an (H, W, 3) frame
    codecs     names among "eob", "cpca", "sh", "ksvd"; params: {name: {parameter: value}}
    budgets    compression ratios or byte counts (see :func:`parse_budget`)
    object     which object of a multi-object file (default: the one with the most valid texels)
    iterations max_iter values of the EOB sweep (empty: no sweep)
    blas       BLAS threads while encoding (default 1, see :func:`blas_threads`; 0: the library's choice)
    -> {"rows", "raw", "sweep", "files", "failures"}
    """
    from . import io
    from .cl import get_runtime
    from .slf import SurfaceLightField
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
    rows, extras = measure_codecs(s, name, instances, blist, gb=gb, reference=ref, device=rt,
                                  progress=progress, repeat=repeat, blas=blas)
    failures += [f"{r['codec']} @ {r['budget']}: {r['status']}" for r in rows if not r["status"].startswith("ok")]
    view = extras["gb"]
    title = (f"{name}: {s.n_valid} texels of {s.angular_shape[0]}x{s.angular_shape[1]}x{s.channels}, "
             f"raw {s.nbytes} B")
    sweep = []
    if "eob" in instances and iterations:
        base = next((r for r in rows if r["codec"] == "eob" and r["status"].startswith("ok")), None)
        try:
            codec = default_codec("eob", **{k: v for k, v in (base["config"] if base else
                                                               instances["eob"].get_config()).items() if k != "id"})
            sweep = eob_sweep(codec, s, iterations, device=rt, progress=progress, blas=blas)
        except Exception as e:
            failures.append(f"EOB iteration sweep: {type(e).__name__}: {e}")
            print(f"slfcl report: the EOB iteration sweep failed: {e}", file=sys.stderr)
    notes = [
        f"object {title}; device {rt.device.name}; ratio = raw float32 bytes of the valid texels / file bytes",
        "SNR = 10 log10(sum ref^2 / sum (ref - decoded)^2) over all values of the valid texels",
        "image PSNR: sRGB tone map of clip(radiance, 0, 1), peak 1, over the object's pixels, against the "
        "reference frame; PSNR vs raw: the same against the uncompressed SLF shaded by shade_raw",
        "encode s: one fresh encode of the chosen setting (the rate search took search_s, in report.csv); "
        "decode s: slfcl.decode after a warm-up",
        f"shade ms/frame: OpenCL kernel time, best of {repeat} after a warm-up, "
        + (f"{view.shape[1]}x{view.shape[0]} view" if gb is not None else
           f"synthetic {view.shape[1]}x{view.shape[0]} view over the atlas (no --gbuffer; timing only)")
        + f"; uncompressed SLF (raw shader): {extras['raw']['shade_ms']:.2f} ms",
        "codecs: class defaults but for the rate knob" + "".join(
            f"; {c}: " + ", ".join(f"{k}={v}" for k, v in {**REPORT_DEFAULTS.get(c, {}), **params.get(c, {})}.items())
            for c in names if {**REPORT_DEFAULTS.get(c, {}), **params.get(c, {})})
        + f"; BLAS threads while encoding: {blas or 'library default'}",
        "shader raw*: SH and K-SVD have no shader of their own here; they are shaded from their decoded SLF "
        "by the raw shader, so their shading speed is the raw shader's, not a property of the codec",
    ]
    all_rows = [extras["raw"]] + rows
    files = write_tables(all_rows, out, notes + [f"failed: {f}" for f in failures])
    plots = [("rate_distortion", lambda: plot_rate_distortion(rows, out, title)),
             ("error_vs_time", lambda: plot_error_vs_time(rows, out, title, extras["raw"]))]
    if sweep:
        plots.append(("eob_iterations", lambda: plot_eob_iterations(sweep, out, title)))
    if gb is not None:
        for label, imgs in extras["images"].items():
            plots.append((f"crops_{label}", lambda label=label, imgs=imgs: plot_crops(
                label, imgs, extras["raw_image"], ref, extras["fg"], rows, out)))
    for what, make in plots:
        try:
            files.append(make())
        except Exception as e:
            failures.append(f"plot {what}: {type(e).__name__}: {e}")
            print(f"slfcl report: plot {what} failed: {e}", file=sys.stderr)
    summary = {"object": name, "device": rt.device.name, "notes": notes, "failures": failures,
               "rows": [{k: v for k, v in r.items()} for r in all_rows],
               "sweep": [{k: v for k, v in sw.items()} for sw in sweep]}
    jpath = out / "report.json"
    jpath.write_text(json.dumps(_json_safe(summary), indent=1) + "\n")
    files.append(jpath)
    return {"rows": rows, "raw": extras["raw"], "sweep": sweep, "files": files, "failures": failures}


# Command line ---------------------------------------------------------------------------------

def _parse_set(items) -> dict:
    """["eob.max_iter=5", "cpca.n_clusters=8"] -> {"eob": {"max_iter": 5}, "cpca": {"n_clusters": 8}}."""
    out: dict = {}
    for it in items or []:
        key, sep, val = it.partition("=")
        codec, dot, param = key.partition(".")
        if not sep or not dot or not codec or not param:
            raise ValueError(f"--set {it!r}: expected CODEC.PARAMETER=VALUE, e.g. eob.max_iter=5")
        try:
            v = json.loads(val)
        except ValueError:
            v = val
        out.setdefault(codec.strip(), {})[param.strip()] = v
    return out


def cmd_report(args) -> int:
    iters = [int(v) for v in args.iterations.split(",") if v.strip()] if args.iterations else []
    res = run_report(args.input, args.output, gbuffer=args.gbuffer, reference=args.reference, codecs=args.codecs,
                     budgets=args.budgets, object=args.object, iterations=iters, params=_parse_set(args.set),
                     progress=not args.quiet, repeat=args.repeat, blas=args.blas_threads)
    print((Path(args.output) / "report.md").read_text())
    print("files: " + ", ".join(str(p) for p in res["files"]))
    if res["failures"]:
        print(f"{len(res['failures'])} part(s) failed (see the table and stderr)", file=sys.stderr)
        return 1
    return 0


def register(sub) -> None:
    """Add the ``report`` sub-command to the slfcl command line."""
    p = sub.add_parser("report", help="codecs at equal bytes: error against size and run time, plots, crops")
    p.add_argument("input", help="SLF file (.exr, .npz, .npy)")
    p.add_argument("--object", help="object of a multi-object SLF file (default: the largest)")
    p.add_argument("--gbuffer", help="G-buffer .exr of a view (image PSNR, shading time, crops)")
    p.add_argument("--reference", help="path-traced frame .exr of the same view (image PSNR)")
    p.add_argument("--codecs", default=",".join(CODEC_NAMES), help="comma-separated (default eob,cpca,sh,ksvd)")
    p.add_argument("--budgets", default=",".join(DEFAULT_BUDGETS),
                   help="comma-separated compression ratios (30, 30x) or sizes (40000B, 40kB); default 30,60")
    p.add_argument("--iterations", default=",".join(map(str, DEFAULT_ITERATIONS)),
                   help="max_iter values of the EOB iteration sweep (default 0,1,2,4,8; empty: none)")
    p.add_argument("--set", action="append", metavar="CODEC.PARAM=VALUE",
                   help="codec parameter, e.g. --set eob.n_clusters=8 (repeatable)")
    p.add_argument("--repeat", type=int, default=3, help="shading launches timed per codec (best of; default 3)")
    p.add_argument("--blas-threads", type=int, default=1,
                   help="BLAS threads while encoding (default 1: timings without oversubscription; 0: library default)")
    p.add_argument("-o", "--output", required=True, help="output folder")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=cmd_report)
