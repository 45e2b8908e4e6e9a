"""SLF capture: outgoing radiance per texel over an m1 x m2 grid of hemisphere directions.

Steps:
1. Texel footprints: per atlas texel, 4 x 4 stratified jittered uv points; ``mesh.eval_parameterization``
   gives each point's position and shading frame ``si.sh_frame`` (the very frame a camera-ray hit
   reports, so capture and G-buffer agree). A texel is valid when any point lies on a chart;
   off-chart points of a valid texel are replaced by its on-chart ones (the footprint is clipped to
   the chart, never extended into a neighbour: charts are padded by 2 texels).
2. Paths: for every (texel, direction cell, pass) one sample: a random footprint point p, a jittered
   square point in the cell mapped by the library's hemisphere map to w in the shading frame, and a
   ray from p + t0 w towards -w traced by the scene's integrator; its value is radiance leaving p
   towards w. A preliminary intersection checks that the ray really lands on p's object within the
   offset; samples that do not (grazing rounding, another surface within t0) are dropped and the
   cell averages the rest.
3. Fixed-size batches (no kernel recompiles, bounded memory), numpy accumulation per cell.
Texels off the charts stay in the SLF with mask False and zero radiance (N = rows * cols, row-major).
"""
from __future__ import annotations

import sys
import time

import numpy as np

from .._version import __version__
from ..hemisphere import square_to_hemisphere
from ..slf import SurfaceLightField
from ._mitsuba import is_jit, mitsuba

FOOT = 4  # footprint points per texel side
BATCH = 1 << 19  # rays per launch (fixed, so the JIT kernel is compiled once)


def _shape_key(mi, shapes):
    """Per-sample integer identifying the hit shape, comparable to each object's own key."""
    import drjit as dr
    return np.array(dr.reinterpret_array(mi.UInt32, shapes), np.int64)


def footprints(scene, name, rng):
    """Stage 1 for one object: (rows*cols, K) valid flags, points (.., 3), frames s, t, n (.., 3)."""
    mi = mitsuba()
    shape = scene.shapes[name]
    rows, cols = scene.atlas_shapes[name]
    k = FOOT * FOOT
    a = (np.arange(FOOT)[:, None] + rng.random((rows * cols, FOOT, FOOT))) / FOOT  # along rows
    b = (np.arange(FOOT)[None, :] + rng.random((rows * cols, FOOT, FOOT))) / FOOT  # along cols
    r, c = np.divmod(np.arange(rows * cols), cols)
    u = ((c[:, None, None] + b) / cols).reshape(-1)
    v = ((r[:, None, None] + a) / rows).reshape(-1)
    out = np.zeros((len(u), 13))
    if is_jit(mi):
        step = BATCH
        for s in range(0, len(u), step):
            si = shape.eval_parameterization(mi.Point2f(mi.Float(u[s:s + step]), mi.Float(v[s:s + step])))
            cols_ = [np.array(si.is_valid(), np.float64)[None]]
            for vec in (si.p, si.sh_frame.s, si.sh_frame.t, si.sh_frame.n):
                cols_.append(np.array(vec, np.float64).reshape(3, -1))
            out[s:s + step] = np.concatenate(cols_).T
    else:
        for i in range(len(u)):
            si = shape.eval_parameterization(mi.Point2f(float(u[i]), float(v[i])))
            if si.is_valid():
                out[i] = [1.0, *si.p, *si.sh_frame.s, *si.sh_frame.t, *si.sh_frame.n]
    out = out.reshape(rows * cols, k, 13)
    valid = (out[..., 0] > 0.5) & np.all(np.isfinite(out[..., 1:]), axis=-1)
    out[~valid, 1:] = 0.0
    return valid, out[..., 1:4], out[..., 4:7], out[..., 7:10], out[..., 10:13]


def _trace_jit(mi, scene, integrator, o, d, seed, batch):
    import drjit as dr
    n = len(o)
    pad = batch - n
    if pad:
        o = np.concatenate([o, np.repeat(o[:1], pad, 0)])
        d = np.concatenate([d, np.repeat(d[:1], pad, 0)])
    ray = mi.RayDifferential3f(mi.Point3f(*[mi.Float(o[:, i]) for i in range(3)]),
                               mi.Vector3f(*[mi.Float(d[:, i]) for i in range(3)]))
    pi = scene.ray_intersect_preliminary(mi.Ray3f(ray))
    sampler = mi.load_dict({"type": "independent"})
    sampler.seed(seed, batch)
    L, _, _ = integrator.sample(scene, sampler, ray, None, True)
    dr.eval(L, pi.t, pi.shape)
    t = np.array(pi.t, np.float64)
    key = _shape_key(mi, pi.shape)
    return np.array(L, np.float64).reshape(3, -1).T[:n], t[:n], key[:n]


def _trace_scalar(mi, scene, integrator, o, d, seed, keys):
    sampler = mi.load_dict({"type": "independent"})
    sampler.seed(seed)
    L = np.zeros((len(o), 3))
    t = np.full(len(o), np.inf)
    key = np.full(len(o), -1, np.int64)
    for i in range(len(o)):
        ray = mi.RayDifferential3f(mi.Point3f(*o[i]), mi.Vector3f(*d[i]))
        pi = scene.ray_intersect_preliminary(mi.Ray3f(ray))
        if pi.is_valid():
            t[i] = pi.t
            key[i] = keys.get(pi.shape.id(), -1)
        spec, _, _ = integrator.sample(scene, sampler, ray, None, True)
        L[i] = np.array(spec, np.float64).ravel()[:3]
        sampler.advance()
    return L, t, key


def capture_slf(scene, objects=None, texels=None, angular=(16, 16), spp=64, seed=0, progress=True,
                max_rays_per_batch=None) -> dict:
    """Capture an SLF per object: dict id -> SurfaceLightField (radiance (rows*cols, m1, m2, 3)).

    scene: a :class:`slfcl.capture.Scene` (or anything :func:`load_scene` takes); texels: re-prepare
    the scene's atlases at this setting first (int or (rows, cols)); angular: (m1, m2) directions;
    spp: samples per direction cell per texel. Rays/s are printed at the end.
    """
    from .scenes import Scene, load_scene
    mi = mitsuba()
    if not isinstance(scene, Scene):
        scene = load_scene(scene, **({} if texels is None else {"texels": texels}), objects=objects)
    elif texels is not None and texels != scene.texels and tuple(np.atleast_1d(texels)) != tuple(np.atleast_1d(scene.texels)):
        fresh = load_scene(scene.source, texels=texels) if not scene.source.startswith("<") else None
        if fresh is None:
            raise ValueError("texels can only be changed for scenes loaded from a file or built-in; "
                             "pass texels to load_scene instead")
        scene.__dict__.update(fresh.__dict__)  # the caller's wrapper now holds the new atlases
    objects = scene.check_objects(objects)
    m1, m2 = _check_angular(angular)
    if isinstance(spp, bool) or not isinstance(spp, (int, np.integer)) or spp < 1:
        raise ValueError(f"spp must be an integer >= 1, got {spp!r}")
    rng = np.random.default_rng([int(seed), 0x51F])
    M = m1 * m2
    batch = int(max_rays_per_batch or BATCH)
    if batch < 1:
        raise ValueError(f"max_rays_per_batch must be >= 1, got {max_rays_per_batch}")
    jit = is_jit(mi)
    import drjit as dr
    keys = {o: int(np.array(dr.reinterpret_array(mi.UInt32, mi.ShapePtr(scene.shapes[o])), np.int64).ravel()[0])
            for o in objects} if jit else {o: i for i, o in enumerate(objects)}
    # Stage 1: footprints of every object, concatenated over valid texels.
    per_obj, P, S, T, N, KEY, EPS = [], [], [], [], [], [], []
    for o in objects:
        valid, p, s, t, n = footprints(scene, o, rng)
        tv = np.flatnonzero(valid.any(1))
        if len(tv) == 0:
            raise ValueError(f"object {o!r}: no texel of its {scene.atlas_shapes[o]} atlas lies on a chart")
        # Off-chart points of a valid texel take the place of a random on-chart one.
        vv = valid[tv]
        for arr, lst in ((p, P), (s, S), (t, T), (n, N)):
            a = arr[tv]
            cnt = vv.sum(1)
            order = np.argsort(~vv, axis=1, kind="stable")  # on-chart points first
            j = (rng.integers(0, 1 << 30, vv.shape) % cnt[:, None])
            repl = np.take_along_axis(order, j, 1)
            src = np.where(vv, np.arange(vv.shape[1])[None], repl)
            lst.append(np.take_along_axis(a, src[..., None], 1))
        ext = float(np.max(np.ptp(p[tv][vv], axis=0)))
        EPS.append(np.full(len(tv), max(1e-4 * ext, 1e-6)))
        KEY.append(np.full(len(tv), keys[o]))
        per_obj.append((o, tv))
    P, S, T, N = (np.concatenate(x) for x in (P, S, T, N))
    KEY, EPS = np.concatenate(KEY), np.concatenate(EPS)
    nv = len(P)
    total = nv * M * spp
    acc = np.zeros((nv * M, 3))
    cnt = np.zeros(nv * M)
    integrator = scene.integrator
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=total, unit="ray", unit_scale=True, desc=f"capture {nv} texels x {m1}x{m2} x {spp} spp",
                   file=sys.stderr, smoothing=0.1)
    t_start = time.perf_counter()
    cells_i, cells_j = np.divmod(np.arange(M), m2)
    for b, start in enumerate(range(0, total, batch)):
        g = np.arange(start, min(start + batch, total), dtype=np.int64)
        pair = g % (nv * M)
        tex, cell = np.divmod(pair, M)
        brng = np.random.default_rng([int(seed), b, 0xCA9])
        k = brng.integers(0, P.shape[1], len(g))
        sq = np.stack([(cells_i[cell] + brng.random(len(g))) / m1, (cells_j[cell] + brng.random(len(g))) / m2], -1)
        wl = square_to_hemisphere(sq)
        w = wl[:, :1] * S[tex, k] + wl[:, 1:2] * T[tex, k] + wl[:, 2:3] * N[tex, k]
        w /= np.linalg.norm(w, axis=1, keepdims=True)
        t0 = EPS[tex]
        o = P[tex, k] + t0[:, None] * w
        ss = (int(seed) * 1000003 + b) & 0x7FFFFFFF
        if jit:
            L, th, key = _trace_jit(mi, scene.mi_scene, integrator, o, -w, ss, batch)
        else:
            L, th, key = _trace_scalar(mi, scene.mi_scene, integrator, o, -w, ss, keys)
        ok = (key == KEY[tex]) & (np.abs(th - t0) <= 0.05 * t0) & np.all(np.isfinite(L), axis=1)
        for c in range(3):
            acc[:, c] += np.bincount(pair, weights=np.where(ok, L[:, c], 0.0), minlength=nv * M)
        cnt += np.bincount(pair, weights=ok.astype(np.float64), minlength=nv * M)
        if bar is not None:
            el = time.perf_counter() - t_start
            bar.set_postfix_str(f"{(start + len(g)) / max(el, 1e-9) / 1e6:.2f} Mrays/s", refresh=False)
            bar.update(len(g))
    elapsed = time.perf_counter() - t_start
    if bar is not None:
        bar.close()
    rays_per_s = total / max(elapsed, 1e-9)
    kept = float(cnt.sum()) / total
    print(f"slfcl capture: {total} rays in {elapsed:.1f} s = {rays_per_s / 1e6:.3f} Mrays/s "
          f"({mi.variant()}, {kept * 100:.2f} % of samples landed on their texel)", file=sys.stderr)
    rad = (acc / np.maximum(cnt, 1)[:, None]).reshape(nv, m1, m2, 3).astype(np.float32)
    out, off = {}, 0
    for o, tv in per_obj:
        rows, cols = scene.atlas_shapes[o]
        full = np.zeros((rows * cols, m1, m2, 3), np.float32)
        full[tv] = rad[off:off + len(tv)]
        mask = np.zeros(rows * cols, bool)
        mask[tv] = True
        off += len(tv)
        texel = np.stack(np.divmod(np.arange(rows * cols), cols), 1).astype(np.int32)
        meta = {"scene": scene.source, "texels": scene.texels if not isinstance(scene.texels, tuple) else list(scene.texels),
                "spp": int(spp), "seed": int(seed), "variant": mi.variant(), "slfcl_version": __version__,
                "frame": "mitsuba si.sh_frame", "uv": "texel (row, col) centre at ((col+0.5)/cols, (row+0.5)/rows)",
                "rays_per_s": rays_per_s, "samples_kept": kept}
        out[o] = SurfaceLightField(full, texel, (rows, cols), mask, "concentric", o, meta)
    return out


def _check_angular(angular):
    if isinstance(angular, str):
        try:
            angular = tuple(int(x) for x in angular.lower().split("x"))
        except ValueError:
            raise ValueError(f"angular resolution must look like 16x16, got {angular!r}") from None
    if isinstance(angular, (int, np.integer)):
        angular = (int(angular), int(angular))
    angular = tuple(angular)
    if len(angular) != 2 or any(isinstance(a, bool) or int(a) != a or a < 1 for a in angular):
        raise ValueError(f"angular resolution must be two integers >= 1, got {angular}")
    return int(angular[0]), int(angular[1])
