"""The output of ``slfcl report``: the tables (CSV, Markdown), the plots and the crops, each file
written atomically."""
from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np

from ..io import atomic_path
from ..metrics import tonemap
from .measure import COLUMNS

def _fmt(v, nd=2):
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return ""
    if isinstance(v, float):
        return "inf" if math.isinf(v) else f"{v:.{nd}f}"
    return str(v)


def json_safe(o):
    """``o`` with what JSON cannot hold made plain: numpy scalars as Python numbers and bools,
    non-finite floats as their names ("inf", "nan"), tuples as lists, anything else as its str."""
    if isinstance(o, dict):
        return {str(k): json_safe(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [json_safe(v) for v in o]
    if isinstance(o, (np.floating, float)):
        f = float(o)
        return f if math.isfinite(f) else str(f)
    if isinstance(o, (np.integer, np.bool_)):
        return o.item()
    if isinstance(o, (str, int, bool)) or o is None:
        return o
    return str(o)


def write_text(path: Path, text: str) -> Path:
    """Write ``text`` atomically (slfcl.io.atomic_path): a failed run leaves no half-written file."""
    with atomic_path(path) as tmp:
        Path(tmp).write_text(text)
    return path


def save_figure(fig, path: Path, dpi: int) -> Path:
    """Save and close a matplotlib figure, atomically."""
    try:
        with atomic_path(path) as tmp:
            fig.savefig(tmp, dpi=dpi, format=path.suffix.lstrip("."))
    finally:
        _plt().close(fig)
    return path


def write_tables(rows, out: Path, notes) -> list[Path]:
    csv_path, md_path = out / "report.csv", out / "report.md"
    with atomic_path(csv_path) as tmp, open(tmp, "w", newline="") as f:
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
    write_text(md_path, "# slfcl report\n\n" + "\n".join(lines) + "\n\n" + "\n".join(f"- {n}" for n in notes) + "\n")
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


def log_x(ax) -> None:
    """A log x axis whose labels stay readable: majors in plain numbers ("0.2", "5000") at 1, 2
    and 5 per decade on a range under two decades, at each power of ten on a wider one, and no
    labels on minor ticks (matplotlib labels them on ranges under a decade, which printed
    "2x10^-1 3x10^-1 ..." over each other). Call it after plotting (it reads the data range)."""
    import math

    from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter
    ax.set_xscale("log")
    lo, hi = ax.get_xlim()
    narrow = lo > 0 and math.log10(hi / lo) < 2
    ax.xaxis.set_major_locator(LogLocator(base=10, subs=(1.0, 2.0, 5.0) if narrow else (1.0,), numticks=8))
    ax.xaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
    ax.xaxis.set_minor_formatter(NullFormatter())


def plot_rate_distortion(rows, out: Path, title: str, noise_snr=None) -> Path:
    """SNR (and image PSNR) against bytes; ``noise_snr``: the input's own noise, a line."""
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
    if noise_snr is not None and np.isfinite(noise_snr):
        axes[0, 0].axhline(noise_snr, color="0.4", linestyle="--", linewidth=1,
                           label=f"the input's own noise ({noise_snr:.1f} dB)")
    axes[0, 0].set(xlabel="file bytes", ylabel="SNR of the radiance vs the input (dB)", title="rate-distortion")
    log_x(axes[0, 0])
    if with_img:
        axes[0, 1].set(xlabel="file bytes", ylabel="image PSNR vs reference (dB)",
                       title="rendered view (sRGB, peak 1)")
        log_x(axes[0, 1])
    for ax in axes.ravel():
        ax.grid(True, which="both", alpha=0.3)
        ax.legend()
    fig.suptitle(title, fontsize=9)
    fig.tight_layout(rect=(0, 0, 1, 0.92))
    p = out / "rate_distortion.png"
    save_figure(fig, p, dpi=110)
    return p


def place_labels(ax, points, texts, fontsize=7) -> list:
    """Annotate each data point (x, y) with its text where the label overlaps no label placed
    before it and no data point of the axes: the first free one of a few offsets around the point
    (right above, right below, left above, left below, further out), else the least crowded.
    Returns the annotations (the figure must have its final size: call after the layout)."""
    fig = ax.figure
    renderer = fig.canvas.get_renderer()
    marks = np.concatenate([ln.get_transform().transform(np.column_stack(ln.get_data()).astype(float))
                            for ln in ax.get_lines() if len(ln.get_xdata())] or [np.zeros((0, 2))])
    placed, out = [], []
    offsets = [(4, 3), (4, -11), (-4, 3), (-4, -11), (4, 12), (4, -20), (-4, 12), (-4, -20), (10, -4), (-10, -4)]
    for (x, y), text in zip(points, texts):
        best = None
        for dx, dy in offsets:
            a = ax.annotate(text, (x, y), xytext=(dx, dy), textcoords="offset points", fontsize=fontsize,
                            ha="left" if dx >= 0 else "right", va="bottom")
            bb = a.get_window_extent(renderer).expanded(1.05, 1.1)
            hits = sum(bb.overlaps(o) for o in placed) + int(np.sum(
                (marks[:, 0] >= bb.x0 - 3) & (marks[:, 0] <= bb.x1 + 3) & (marks[:, 1] >= bb.y0 - 3) & (marks[:, 1] <= bb.y1 + 3)))
            if best is None or hits < best[0]:
                if best is not None:
                    best[1].remove()
                best = (hits, a, bb)
            else:
                a.remove()
            if hits == 0:
                break
        placed.append(best[2])
        out.append(best[1])
    return out


def error_vs_time_figure(rows, title: str, raw_row=None):
    """The figure of error_vs_time.png: SNR against encode, decode and shade time, one line per
    codec through its budgets (labelled), one legend under the three panels (off the data)."""
    plt = _plt()
    ok = _ok(rows)
    fig, axes = plt.subplots(1, 3, figsize=(14, 4.8))
    keys = ("encode_s", "decode_s", "shade_ms")
    for ax, key, label in zip(axes, keys, ("encode seconds", "decode seconds", "shade ms / frame (kernel)")):
        for cname in dict.fromkeys(r["codec"] for r in ok):
            rs = sorted((r for r in ok if r["codec"] == cname and r.get(key) is not None), key=lambda r: r["bytes"])
            mk = "s" if rs and rs[0].get("shader") == "raw*" and key == "shade_ms" else "o"
            ax.plot([r[key] for r in rs], [r["snr_db"] for r in rs], mk + "-", color=COLOURS.get(cname),
                    label=cname + (" (raw shader)" if mk == "s" else ""), ms=6, lw=0.8)
        if key == "shade_ms" and raw_row is not None:
            ax.axvline(raw_row["shade_ms"], color="k", ls=":", label="uncompressed (raw shader)")
        ax.set(xlabel=label, ylabel="SNR (dB)")
        log_x(ax)
        ax.grid(True, which="both", alpha=0.3)
    handles = {}
    for ax in axes:
        for h, lab in zip(*ax.get_legend_handles_labels()):
            handles.setdefault(lab, h)
    fig.legend(list(handles.values()), list(handles), loc="lower center", ncol=min(len(handles), 6), fontsize=8,
               frameon=False)
    fig.suptitle("error against run time (point labels: budget) — " + title, fontsize=9)
    fig.tight_layout(rect=(0, 0.08, 1, 0.93))
    for ax, key in zip(axes, keys):
        pts = [(r[key], r["snr_db"], r["budget"]) for r in ok if r.get(key) is not None]
        place_labels(ax, [(x, y) for x, y, _ in pts], [b for _, _, b in pts])
    return fig


def plot_error_vs_time(rows, out: Path, title: str, raw_row=None) -> Path:
    p = out / "error_vs_time.png"
    save_figure(error_vs_time_figure(rows, title, raw_row), p, dpi=110)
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
    save_figure(fig, p, dpi=110)
    return p


def crop_window(img, fg, side):
    """(y0, x0, side): the window of the most detail (variance of the tone-mapped image) among
    those mostly on the object."""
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
    save_figure(fig, p, dpi=120)
    return p


def write_lod(rows, out: Path, title: str) -> list[Path]:
    """The level-of-detail curve of the rows that carry one (EOB with a view): lod.csv and
    lod.png (frame time against image PSNR vs raw, one line per budget, points labelled by the cap)."""
    have = [r for r in _ok(rows) if r.get("lod")]
    if not have:
        return []
    csv_path = out / "lod.csv"
    with atomic_path(csv_path) as tmp, open(tmp, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(("codec", "budget", "lod", "shade_ms", "single_pass_ms", "psnr_vs_raw_db", "bound_mean"))
        for r in have:
            for p in r["lod"]:
                w.writerow((r["codec"], r["budget"], p["lod"], p["shade_ms"], p.get("single_pass_ms", ""),
                            p["psnr_vs_raw_db"], p["bound_mean"]))
    png = out / "lod.png"
    save_figure(lod_figure(have, title), png, dpi=110)
    return [csv_path, png]


def lod_figure(have, title: str):
    """The figure of lod.png: frame time (log) against image PSNR vs raw; a colour per budget, the
    cell cache solid (circles), the single pass dashed (squares); the caps N labelled on the
    largest budget's lines; the legend beside the axes, off the data."""
    plt = _plt()
    from matplotlib.lines import Line2D
    fig, ax = plt.subplots(figsize=(8.5, 4.6))
    colours = plt.get_cmap("viridis")(np.linspace(0.0, 0.85, max(len(have), 1)))
    handles = []
    for r, col in zip(have, colours):
        ys = [p["psnr_vs_raw_db"] for p in r["lod"]]
        ax.plot([p["shade_ms"] for p in r["lod"]], ys, "o-", color=col, ms=4)
        if all("single_pass_ms" in p for p in r["lod"]):
            ax.plot([p["single_pass_ms"] for p in r["lod"]], ys, "s--", color=col, alpha=0.7, ms=4)
        handles.append(Line2D([], [], color=col, lw=3, label=f"{r['codec']} @ {r['budget']}"))
    handles += [Line2D([], [], color="k", marker="o", ms=4, label="cell cache"),
                Line2D([], [], color="k", marker="s", ms=4, ls="--", label="single pass")]
    ax.set(xlabel="shade ms / frame (kernel)", ylabel="image PSNR vs raw (dB)")
    log_x(ax)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(handles=handles, fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0)
    ax.set_title("level of detail: at most N coefficients per texel (labels: N)\n" + title, fontsize=8)
    fig.tight_layout()
    last = max(have, key=lambda r: r.get("bytes", 0))
    pts = [(p["shade_ms"], p["psnr_vs_raw_db"], p["lod"]) for p in last["lod"]]
    pts += [(p["single_pass_ms"], p["psnr_vs_raw_db"], p["lod"]) for p in last["lod"] if "single_pass_ms" in p]
    place_labels(ax, [(x, y) for x, y, _ in pts], [str(n) for _, _, n in pts])
    return fig
