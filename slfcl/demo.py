"""``slfcl demo``: the whole chain on a built-in scene, with its figures.

Default: capture ``builtin:teapot`` with Mitsuba (cached in the output folder after the first
run), encode every captured object with the EOB codec, decode, and report compression ratio, SNR,
encode and decode time. ``--synthetic`` uses the built-in synthetic glossy SLF instead (no renderer
needed); ``--quick`` shrinks everything for the tests.
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np


def _capture(out: Path, quick: bool, progress: bool) -> dict:
    from . import io
    from .capture import capture_slf, load_scene
    name = "builtin:spheres" if quick else "builtin:teapot"
    settings = dict(texels=8, angular=(8, 8), spp=8) if quick else dict(texels=32, angular=(16, 16), spp=32)
    tag = name.split(":")[1] + "_{texels}t_{a}x{b}_{spp}spp".format(a=settings["angular"][0], b=settings["angular"][1],
                                                                      **{k: v for k, v in settings.items() if k != "angular"})
    cache = out / f"capture_{tag}.exr"
    if cache.is_file():
        print(f"capture: {name} from the cache {cache}")
        return io.load_slfs(cache)
    t = time.perf_counter()
    slfs = capture_slf(load_scene(name), progress=progress, **settings)
    print(f"capture: {name}, {sum(s.n_valid for s in slfs.values())} texels in {time.perf_counter() - t:.1f} s")
    io.save_slfs(cache, slfs)
    return slfs


def run_demo(args) -> int:
    from . import container
    from .codecs import EOBCodec, decode
    from .metrics import snr_db
    out = Path(args.output)
    out.mkdir(parents=True, exist_ok=True)
    progress = not getattr(args, "quiet", False)
    if args.synthetic:
        from .synthetic import glossy_slf
        slfs = {"synthetic": glossy_slf(24, 24, 8, 8) if args.quick else glossy_slf(64, 64, 16, 16)}
        print(f"synthetic SLF: {slfs['synthetic']}")
    else:
        slfs = _capture(out, args.quick, progress)
    codec = EOBCodec(n_clusters=4, n_exemplars=4, max_iter=5) if args.quick else EOBCodec()
    total_raw = total_bytes = 0
    rows = []
    for name, slf in slfs.items():
        t = time.perf_counter()
        data = codec.encode(slf, progress=progress)
        t_enc = time.perf_counter() - t
        path = out / f"{name}.slfc"
        container.save(path, data)
        t = time.perf_counter()
        back = decode(data)
        t_dec = time.perf_counter() - t
        snr = snr_db(slf.radiance[slf.mask], back.radiance[back.mask])
        total_raw += slf.nbytes
        total_bytes += len(data)
        rows.append((name, slf.n_valid, len(data), slf.nbytes / len(data), snr, t_enc, t_dec,
                     codec.stats_["mean_count"]))
    print(f"{'object':<14} {'texels':>7} {'bytes':>9} {'ratio':>8} {'SNR dB':>7} {'encode s':>9} {'decode s':>9} {'coef/texel':>10}")
    for r in rows:
        print(f"{r[0]:<14} {r[1]:>7} {r[2]:>9} {r[3]:>7.1f}: {r[4]:>7.2f} {r[5]:>9.2f} {r[6]:>9.3f} {r[7]:>10.2f}")
    print(f"compression ratio: {total_raw / max(total_bytes, 1):.1f}")
    print(f"files in {out}/")
    return 0
