"""``slfcl demo``: the whole chain on the built-in teapot scene, with its figures.

1. capture ``builtin:teapot`` with Mitsuba (cached in the output folder after the first run);
2. encode every object with the EOB codec into one scene file;
3. make an orbit of G-buffers and path-traced reference frames (cached too);
4. render each view from the compressed SLFs (shade.cl) and from the uncompressed ones;
5. write frames (EXR + PNG), a side-by-side image (reference | decoded | error heat map), and
   print compression ratio, SNR, image PSNR against the reference, encode time and fps.

``--synthetic`` runs steps 2 and 4 on the built-in synthetic SLF with a synthetic view (no
renderer needed); ``--quick`` shrinks everything for the tests.
"""
from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from .tasks import in_processes, local_processes


def _settings(quick: bool) -> dict:
    if quick:
        return dict(scene="builtin:spheres", texels=16, angular=(8, 8), spp=8, views=1, size=(96, 72), ref_spp=16)
    return dict(scene="builtin:teapot", texels=32, angular=(16, 16), spp=32, views=3, size=(320, 240), ref_spp=64)


def _cached_capture(out: Path, st: dict, progress: bool):
    """SLFs, G-buffers and reference frames of the settings, from the cache folder if there."""
    from . import io
    from .capture import STREAM_VERSION, capture_gbuffer, capture_slf, load_scene, orbit_cameras, render_reference
    # The capture's random-stream version is in the key: a cache never serves another stream's samples.
    key = "{}_{}t_{}x{}_{}spp_s{}".format(st["scene"].split(":")[1], st["texels"], *st["angular"], st["spp"],
                                          STREAM_VERSION)
    cache = out / "cache"
    cache.mkdir(parents=True, exist_ok=True)
    slf_path = cache / f"slf_{key}.exr"
    views = [(cache / f"view_{key}_{st['size'][0]}x{st['size'][1]}_{k:03d}.exr",
              cache / f"reference_{key}_{st['size'][0]}x{st['size'][1]}_{st['ref_spp']}spp_{k:03d}.exr")
             for k in range(st["views"])]
    scene = None
    t = time.perf_counter()
    if slf_path.is_file():
        slfs = io.load_slfs(slf_path)
        print(f"capture: {st['scene']} from the cache ({slf_path})")
    else:
        scene = load_scene(st["scene"], texels=st["texels"])
        slfs = capture_slf(scene, angular=st["angular"], spp=st["spp"], progress=progress)
        io.save_slfs(slf_path, slfs)
        print(f"capture: {st['scene']}, {sum(s.n_valid for s in slfs.values())} texels of "
              f"{st['angular'][0]}x{st['angular'][1]} directions, {st['spp']} spp, in {time.perf_counter() - t:.1f} s")
    gbs, refs = [], []
    if all(v.is_file() and r.is_file() for v, r in views):
        gbs = [io.load_gbuffer(v) for v, _ in views]
        refs = [io.load_frame(r) for _, r in views]
    else:
        scene = scene or load_scene(st["scene"], texels=st["texels"])
        cams = orbit_cameras(scene, n=st["views"], width=st["size"][0], height=st["size"][1])
        t = time.perf_counter()
        for (vp, rp), cam in zip(views, cams):
            gb = capture_gbuffer(scene, cam, objects=list(slfs))
            ref = render_reference(scene, cam, spp=st["ref_spp"])
            io.save_gbuffer(vp, gb)
            io.save_frame(rp, ref)
            gbs.append(gb)
            refs.append(ref)
        print(f"views: {len(cams)} G-buffers and {st['ref_spp']} spp reference frames in {time.perf_counter() - t:.1f} s")
    return slfs, gbs, refs


def _synthetic(quick: bool):
    from .gbuffer import GBuffer
    from .synthetic import glossy_slf
    slf = glossy_slf(24, 24, 8, 8) if quick else glossy_slf(64, 64, 16, 16)
    h, w = (72, 96) if quick else (240, 320)
    y, x = np.mgrid[0:h, 0:w]
    uv = np.stack([(x + 0.5) / w, (y + 0.5) / h], axis=-1)
    th = np.radians(50) * (x / w)
    d = np.stack([np.sin(th), 0.2 * np.ones_like(th), np.cos(th)], axis=-1)
    return {"synthetic": slf}, [GBuffer(np.zeros((h, w), int), uv, d / np.linalg.norm(d, axis=-1, keepdims=True),
                                        ["synthetic"])], [None]


def _heat(err01: np.ndarray) -> np.ndarray:
    """|error| (0..1) as an RGB heat map (matplotlib's inferno when available)."""
    e = np.clip(err01, 0, 1)
    try:
        from matplotlib import colormaps
        return colormaps["inferno"](e)[..., :3]
    except ImportError:  # pragma: no cover - the report extra brings matplotlib
        return np.stack([e, e ** 2, e ** 4], axis=-1)


MIN_PANEL_WIDTH = 320      # pixels a panel of the side-by-side is shown at, at least (small views upscaled)


def side_by_side(path, left: np.ndarray, left_title: str, img: np.ndarray, img_title: str, fg: np.ndarray):
    """reference | decoded | error, labelled, each panel at least MIN_PANEL_WIDTH pixels wide
    (nearest-neighbour upscaling of a small view): the error is |left - img| in sRGB (mean over
    channels) over the object's pixels only (the background, where nothing is decoded, gray), on a
    colour scale from 0 to the 99th percentile of the object's error."""
    err = np.abs(left - img).mean(axis=2)
    top = float(np.quantile(err[fg], 0.99)) if fg.any() else 0.0
    top = top if top > 0 else 1.0
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:  # pragma: no cover - the report extra brings matplotlib
        from . import io
        e = np.where(fg[..., None], _heat(err / top), 0.5)
        rep = max(1, -(-MIN_PANEL_WIDTH // img.shape[1]))
        io.save_png(path, np.repeat(np.repeat(np.concatenate([left, img, e], axis=1), rep, 0), rep, 1))
        return
    h, w = fg.shape
    scale = max(1.0, MIN_PANEL_WIDTH / w) * 1.15     # the margins trimmed below take about a tenth
    dpi = 100
    pw, ph = w * scale / dpi, h * scale / dpi
    fig, axes = plt.subplots(1, 4, figsize=(3 * pw + 0.9, ph + 0.5), dpi=dpi,
                             gridspec_kw={"wspace": 0.03, "width_ratios": [pw, pw, pw, 0.12]})
    for ax, pic, title in ((axes[0], left, left_title), (axes[1], img, img_title)):
        ax.imshow(np.clip(pic, 0, 1), interpolation="nearest")
        ax.set_title(title, fontsize=9)
    shown = np.ma.masked_where(~fg, err)
    cmap = plt.get_cmap("inferno").with_extremes(bad=(0.5, 0.5, 0.5))
    im = axes[2].imshow(shown, cmap=cmap, vmin=0, vmax=top, interpolation="nearest")
    axes[2].set_title("|error| on the object (gray: background)", fontsize=9)
    for ax in axes[:3]:
        ax.set_xticks([])
        ax.set_yticks([])
    cb = fig.colorbar(im, cax=axes[3])
    cb.ax.tick_params(labelsize=7)
    cb.set_label("sRGB error (0..1)", fontsize=8)
    fig.savefig(path, dpi=dpi, bbox_inches="tight")
    plt.close(fig)


def _encode_one(item):
    """(name, file, encode seconds, mean coefficients per texel) of one object."""
    from .codecs import get_codec
    name, slf, config, progress = item
    codec = get_codec(config)
    t = time.perf_counter()
    data = codec.encode(slf, progress=progress)
    return name, data, time.perf_counter() - t, codec.stats_["mean_count"]


def encode_objects(slfs: dict, config: dict, jobs: int, progress: bool):
    """Each object encoded on its own (its file depends on it alone): in this process with one
    job, else in ``jobs`` processes (the encoder is mostly one thread: a 2-core machine encodes two
    objects at once), largest first so the last to finish is small. Yields in the objects' order."""
    items = [(name, slf, config, progress and jobs == 1) for name, slf in slfs.items()]
    if jobs == 1:
        yield from map(_encode_one, items)
        return
    big_first = sorted(range(len(items)), key=lambda i: -items[i][1].n_valid)
    done = dict(zip(big_first, in_processes(_encode_one, [items[i] for i in big_first], jobs)))
    for i in range(len(items)):
        res = done[i]
        if progress:
            print(f"encode: {res[0]} in {res[2]:.1f} s ({jobs} processes)", flush=True)
        yield res


def raw_bytes_of(slfs: dict) -> int:
    return sum(s.nbytes for s in slfs.values())


def run_demo(args) -> int:
    from . import container, io
    from .codecs import decode
    from .eob import EOBCodec
    from .metrics import psnr_db, snr_db, tonemap
    from .render import Renderer
    from .scene import pack_scene
    out = Path(args.output)
    out.mkdir(parents=True, exist_ok=True)
    progress = not getattr(args, "quiet", False)
    st = _settings(args.quick)
    if args.synthetic:
        slfs, gbs, refs = _synthetic(args.quick)
    else:
        slfs, gbs, refs = _cached_capture(out, st, progress)

    codec = EOBCodec(n_clusters=4, n_exemplars=4, max_iter=5) if args.quick else EOBCodec()
    jobs = local_processes(getattr(args, "jobs", 0), len(slfs))      # processes encoding the objects
    parts, rows = {}, []
    t_all = time.perf_counter()
    for name, data, t_enc, mean_count in encode_objects(slfs, codec.get_config(), jobs, progress):
        parts[name] = data
        slf = slfs[name]
        back = decode(data)
        rows.append((name, slf.n_valid, len(data), slf.nbytes / len(data),
                     snr_db(slf.radiance[slf.mask], back.radiance[slf.mask]), t_enc, mean_count))
    t_encode = time.perf_counter() - t_all
    scene_bytes = pack_scene(parts)
    container.save(out / "scene.slfc", scene_bytes)
    raw_bytes = sum(s.nbytes for s in slfs.values())
    all_ref = np.concatenate([s.radiance[s.mask].ravel() for s in slfs.values()])
    all_dec = np.concatenate([decode(parts[k]).radiance[s.mask].ravel() for k, s in slfs.items()])

    eob, raw = Renderer(parts), Renderer(slfs)
    psnr_eob, psnr_raw, psnr_codec, kernel_ms, wall_ms = [], [], [], [], []
    for k, (gb, ref) in enumerate(zip(gbs, refs)):
        eob.render(gb)                                        # first launch: driver set-up
        img = eob.render(gb)
        kernel_ms.append(eob.timing["kernel_ms"])
        wall_ms.append(eob.timing["wall_ms"])
        img_raw = raw.render(gb)
        if img.shape[2] == 1:
            img, img_raw = np.repeat(img, 3, axis=2), np.repeat(img_raw, 3, axis=2)
        io.save_frame(out / f"frame_{k:03d}.exr", img)
        fg = gb.object_index >= 0
        psnr_codec.append(psnr_db(tonemap(img_raw)[fg], tonemap(img)[fg]))
        left = tonemap(ref) if ref is not None else tonemap(img_raw)
        if ref is not None:
            psnr_eob.append(psnr_db(tonemap(ref)[fg], tonemap(img)[fg]))
            psnr_raw.append(psnr_db(tonemap(ref)[fg], tonemap(img_raw)[fg]))
        p_img = psnr_eob[-1] if ref is not None else psnr_codec[-1]
        side_by_side(out / f"side_by_side_{k:03d}.png", left,
                     "path-traced reference" if ref is not None else "uncompressed SLF",
                     tonemap(img), f"decoded (EOB, {raw_bytes_of(slfs) / len(scene_bytes):.0f}:1), {p_img:.2f} dB", fg)

    print(f"{'object':<14} {'texels':>7} {'bytes':>9} {'ratio':>8} {'SNR dB':>7} {'encode s':>9} {'coef/texel':>10}")
    for r in rows:
        print(f"{r[0]:<14} {r[1]:>7} {r[2]:>9} {r[3]:>6.1f}:1 {r[4]:>7.2f} {r[5]:>9.2f} {r[6]:>10.2f}")
    h, w = gbs[0].shape
    figures = {
        "compression_ratio": raw_bytes / len(scene_bytes),
        "snr_db": snr_db(all_ref, all_dec),
        "psnr_vs_reference_db": float(np.mean(psnr_eob)) if psnr_eob else None,
        "psnr_uncompressed_vs_reference_db": float(np.mean(psnr_raw)) if psnr_raw else None,
        "psnr_vs_uncompressed_db": float(np.mean(psnr_codec)),
        "encode_s": t_encode,
        "encode_jobs": jobs,
        "fps_kernel": 1e3 / float(np.mean(kernel_ms)),
        "fps_wall": 1e3 / float(np.mean(wall_ms)),
        "resolution": f"{w}x{h}",
    }
    with io.atomic_path(out / "figures.json") as tmp:
        Path(tmp).write_text(json.dumps(figures, indent=2) + "\n")
    print(f"files: {out}/scene.slfc, frame_*.exr/png, side_by_side_*.png (reference | decoded | error on the object, labelled), figures.json")
    print("PSNR: sRGB tone-mapped, [0, 1]-clipped, over object pixels; SNR over all radiance values")
    for k, v in figures.items():
        print(f"{k}: {v:.2f}" if isinstance(v, float) else f"{k}: {v}")
    return 0
