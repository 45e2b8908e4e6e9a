"""SLF capture: outgoing radiance per texel over an m1 x m2 grid of hemisphere directions, and the
variance of each cell's Monte-Carlo mean.

Steps:
1. Texel footprints: per atlas texel, 4 x 4 stratified jittered uv points; ``mesh.eval_parameterization``
   gives each point's position and shading frame ``si.sh_frame`` (the very frame a camera-ray hit
   reports, so capture and G-buffer agree). A texel is valid when any point lies on a chart;
   off-chart points of a valid texel are replaced by its on-chart ones (the footprint is clipped to
   the chart, never extended into a neighbour: charts are padded by 2 texels). The jitter depends
   on the object and texel only, not on the seed: the footprint defines what a texel measures, the
   seed only draws the paths (captures at other seeds or spp converge to the same values).
2. Paths: for every (texel, direction cell, pass) one sample: a random footprint point p, a jittered
   square point in the cell mapped by the library's hemisphere map to w in the shading frame, and a
   ray from p + t0 w towards -w traced by the scene's integrator; its value is radiance leaving p
   towards w. A preliminary intersection checks that the ray really lands on p's object within the
   offset; samples that do not (grazing rounding, another surface within t0) are dropped and the
   cell averages the rest (n = its kept samples).
3. Per cell the mean and the variance of the mean, s^2 / n, with s^2 the unbiased sample variance
   of the kept samples (two-pass per launch, launches merged by Chan's formula: no cancellation).
   A cell with fewer than 2 kept samples takes the mean s^2 of its texel's other cells (per
   channel). With spp = 1 there is no estimate: ``variance`` is None.

The random stream (version ``STREAM_VERSION``, recorded in each SLF's meta): an object's atlas is
cut into groups of ``GROUP`` texels (row-major) and its passes into groups of
``unit_passes(m1 * m2)``; each (object, texel group, pass group) is one launch with its own seed
drawn from (seed, object id, group, pass group). Tasks (object x block of whole groups) therefore
give the same SLF however they are sized, ordered or spread over processes.
Texels off the charts stay in the SLF with mask False and zero radiance (N = rows * cols, row-major).
"""
from __future__ import annotations

import sys
import time
import warnings
import zlib

import numpy as np

from .._version import __version__
from ..hemisphere import square_to_hemisphere
from ..slf import SurfaceLightField
from ._mitsuba import is_jit, mitsuba

FOOT = 4  # footprint points per texel side
STREAM_VERSION = 2  # bump whenever the same arguments would give other samples (caches key on it)
GROUP = 256  # atlas texels per stream group (a launch: its valid texels x a pass group)
UNIT_RAYS = 1 << 19  # rays of a full launch; sizes vary (Dr.Jit keeps one kernel), the seed is opaque
EVAL_BATCH = 1 << 19  # footprint points per eval_parameterization launch


def _shape_key(mi, shapes):
    """Per-sample integer identifying the hit shape, comparable to each object's own key."""
    import drjit as dr
    return np.array(dr.reinterpret_array(mi.UInt32, shapes), np.int64)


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
    sampler.seed(dr.opaque(mi.UInt32, seed), batch)  # opaque: a literal seed would compile a kernel per launch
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


def unit_passes(n_cells: int) -> int:
    """Passes per launch for ``n_cells`` = m1 * m2 directions (a stream constant, see the docstring)."""
    return max(1, UNIT_RAYS // (GROUP * int(n_cells)))


def object_key(name: str) -> int:
    """The object's part of every seed: its id, so capturing a subset of objects changes nothing."""
    return zlib.crc32(str(name).encode("utf-8"))


def _unit_seeds(seed, okey, group, pgroup):
    """(numpy Generator, Mitsuba sampler seed) of one launch: independent streams per launch."""
    base = [int(seed) & 0xFFFFFFFF, int(seed) >> 32, okey, int(group), int(pgroup)]
    rng = np.random.default_rng(np.random.SeedSequence(base + [0]))
    mseed = int(np.random.SeedSequence(base + [1]).generate_state(1, np.uint32)[0]) & 0x7FFFFFFF
    return rng, mseed


def block_footprints(scene, name, a, b):
    """Stage 1 for atlas texels [a, b) of one object: (flat atlas indices of the valid texels,
    points (nv, K, 3), frames s, t, n (nv, K, 3)). The jitter is drawn per GROUP of texels from the
    object id and group alone, so any block gives every texel the same footprint."""
    mi = mitsuba()
    shape = scene.shapes[name]
    rows, cols = scene.atlas_shapes[name]
    okey = object_key(name)
    k = FOOT * FOOT
    n = b - a
    ja = np.empty((n, FOOT, FOOT))
    jb = np.empty((n, FOOT, FOOT))
    pick = np.empty((n, k), np.int64)
    for g in range(a // GROUP, (b - 1) // GROUP + 1):
        lo, hi = max(a, g * GROUP), min(b, (g + 1) * GROUP)
        rng = np.random.default_rng([okey, g, 0xF007])
        ga, gb_, gp = rng.random((GROUP, FOOT, FOOT)), rng.random((GROUP, FOOT, FOOT)), rng.integers(0, 1 << 30, (GROUP, k))
        sl = slice(lo - g * GROUP, hi - g * GROUP)
        ja[lo - a:hi - a], jb[lo - a:hi - a], pick[lo - a:hi - a] = ga[sl], gb_[sl], gp[sl]
    A = (np.arange(FOOT)[:, None] + ja) / FOOT  # along rows
    B = (np.arange(FOOT)[None, :] + jb) / FOOT  # along cols
    r, c = np.divmod(np.arange(a, b), cols)
    u = ((c[:, None, None] + B) / cols).reshape(-1)
    v = ((r[:, None, None] + A) / rows).reshape(-1)
    out = np.zeros((len(u), 13))
    if is_jit(mi):
        for s in range(0, len(u), EVAL_BATCH):
            si = shape.eval_parameterization(mi.Point2f(mi.Float(u[s:s + EVAL_BATCH]), mi.Float(v[s:s + EVAL_BATCH])))
            cols_ = [np.array(si.is_valid(), np.float64)[None]]
            for vec in (si.p, si.sh_frame.s, si.sh_frame.t, si.sh_frame.n):
                cols_.append(np.array(vec, np.float64).reshape(3, -1))
            out[s:s + EVAL_BATCH] = np.concatenate(cols_).T
    else:
        for i in range(len(u)):
            si = shape.eval_parameterization(mi.Point2f(float(u[i]), float(v[i])))
            if si.is_valid():
                out[i] = [1.0, *si.p, *si.sh_frame.s, *si.sh_frame.t, *si.sh_frame.n]
    out = out.reshape(n, k, 13)
    valid = (out[..., 0] > 0.5) & np.all(np.isfinite(out[..., 1:]), axis=-1)
    tv = np.flatnonzero(valid.any(1))
    vv = valid[tv]
    # Off-chart points of a valid texel take the place of a random on-chart one.
    cnt = vv.sum(1)
    order = np.argsort(~vv, axis=1, kind="stable")  # on-chart points first
    repl = np.take_along_axis(order, pick[tv] % cnt[:, None], 1)
    src = np.where(vv, np.arange(k)[None], repl)
    arrs = [np.take_along_axis(out[tv, :, i:i + 3], src[..., None], 1) for i in (1, 4, 7, 10)]
    return (a + tv, *arrs)


def capture_block(scene, name, a, b, angular, spp, seed, on_texels=None) -> dict:
    """Capture atlas texels [a, b) of object ``name`` (``a`` a multiple of GROUP): a dict with the
    flat atlas indices of its valid texels, their radiance and variance (float32 (nv, m1, m2, C);
    variance None when spp = 1), rays traced, samples kept, seconds and the Mitsuba variant.
    ``on_texels(n, rays)`` is called after each texel group (progress)."""
    mi = mitsuba()
    import drjit as dr
    m1, m2 = angular
    M = m1 * m2
    t_start = time.perf_counter()
    jit = is_jit(mi)
    shape = scene.shapes[name]
    okey = object_key(name)
    if jit:
        key_obj = int(np.array(dr.reinterpret_array(mi.UInt32, mi.ShapePtr(shape)), np.int64).ravel()[0])
        keys = None
    else:
        key_obj, keys = 0, {name: 0}
    bb = shape.bbox()
    ext = float(np.max(np.array(bb.max, np.float64).ravel()[:3] - np.array(bb.min, np.float64).ravel()[:3]))
    t0 = max(1e-4 * ext, 1e-6)  # ray start offset from the surface
    tex_all, P, S, T, N = block_footprints(scene, name, a, b)
    Q = unit_passes(M)
    cells_i, cells_j = np.divmod(np.arange(M), m2)
    mean_all = np.zeros((len(tex_all), M, 3))
    var_all = np.zeros((len(tex_all), M, 3)) if spp >= 2 else None
    rays = kept = 0
    integrator = scene.integrator
    for g in range(a // GROUP, (b - 1) // GROUP + 1):
        sel = np.flatnonzero((tex_all >= g * GROUP) & (tex_all < (g + 1) * GROUP))
        nv = len(sel)
        texels_in_group = min(b, (g + 1) * GROUP) - max(a, g * GROUP)
        if nv == 0:
            if on_texels is not None:
                on_texels(texels_in_group, 0)
            continue
        n = np.zeros(nv * M)
        mean = np.zeros((nv * M, 3))
        m2s = np.zeros((nv * M, 3))
        for q, p0 in enumerate(range(0, spp, Q)):
            U = (min(spp, p0 + Q) - p0) * nv * M
            idx = np.arange(U, dtype=np.int64)
            pair = idx % (nv * M)  # rays ordered (pass, texel, cell)
            tex, cell = np.divmod(pair, M)
            rng, mseed = _unit_seeds(seed, okey, g, q)
            k = rng.integers(0, P.shape[1], U)
            jit_sq = rng.random((U, 2))
            sq = np.stack([(cells_i[cell] + jit_sq[:, 0]) / m1, (cells_j[cell] + jit_sq[:, 1]) / m2], -1)
            wl = square_to_hemisphere(sq)
            ti = sel[tex]
            w = wl[:, :1] * S[ti, k] + wl[:, 1:2] * T[ti, k] + wl[:, 2:3] * N[ti, k]
            w /= np.linalg.norm(w, axis=1, keepdims=True)
            o = P[ti, k] + t0 * w
            if jit:
                L, th, key = _trace_jit(mi, scene.mi_scene, integrator, o, -w, mseed, U)
            else:
                L, th, key = _trace_scalar(mi, scene.mi_scene, integrator, o, -w, mseed, keys)
            ok = (key == key_obj) & (np.abs(th - t0) <= 0.05 * t0) & np.all(np.isfinite(L), axis=1)
            # Two-pass mean and squared deviations within the launch, then Chan's merge.
            n_u = np.bincount(pair, weights=ok.astype(np.float64), minlength=nv * M)
            Lk = np.where(ok[:, None], L, 0.0)
            s_u = np.stack([np.bincount(pair, weights=Lk[:, c], minlength=nv * M) for c in range(3)], 1)
            mean_u = s_u / np.maximum(n_u, 1)[:, None]
            d = np.where(ok[:, None], L - mean_u[pair], 0.0)
            m2_u = np.stack([np.bincount(pair, weights=d[:, c] ** 2, minlength=nv * M) for c in range(3)], 1)
            n, mean, m2s = merge_moments(n, mean, m2s, n_u, mean_u, m2_u)
            rays += U
            kept += int(ok.sum())
        mean_all[sel] = mean.reshape(nv, M, 3)
        if var_all is not None:
            nn = n.reshape(nv, M, 1)
            s2 = np.where(nn >= 2, m2s.reshape(nv, M, 3) / np.maximum(nn - 1, 1), np.nan)
            if np.isnan(s2).any():  # cells with < 2 kept samples: the texel's mean s^2, per channel
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", RuntimeWarning)  # a texel with no such cell: 0
                    pooled = np.nanmean(s2, axis=1, keepdims=True)
                s2 = np.where(np.isnan(s2), np.nan_to_num(pooled, nan=0.0), s2)
            var_all[sel] = s2 / np.maximum(nn, 1)
        if on_texels is not None:
            on_texels(texels_in_group, (spp * nv * M))
    m = (len(tex_all), m1, m2, 3)
    return {"object": name, "texels": tex_all, "radiance": mean_all.reshape(m).astype(np.float32),
            "variance": None if var_all is None else var_all.reshape(m).astype(np.float32),
            "rays": rays, "kept": kept, "seconds": time.perf_counter() - t_start, "variant": mi.variant()}


def merge_moments(n, mean, m2, n_b, mean_b, m2_b):
    """Chan et al.'s merge of (count (K,), mean (K, C), sum of squared deviations (K, C)) of two
    disjoint sample sets: no sum of squares minus square of sums, so nothing cancels."""
    tot = n + n_b
    delta = mean_b - mean
    f = np.divide(n_b, tot, out=np.zeros_like(tot, dtype=np.float64), where=tot > 0)[:, None]
    return tot, mean + delta * f, m2 + m2_b + delta ** 2 * (n[:, None] * f)


def _check_seed(seed):
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or not 0 <= int(seed) < 2 ** 63:
        raise ValueError(f"seed must be an integer in [0, 2**63), got {seed!r}")
    return int(seed)


def plan_tasks(scene, objects, block_texels=None, n_workers=1) -> list:
    """(object, first texel, end texel) per task: blocks of whole texel groups; by default about
    4 tasks per worker (at least one group each), so slow blocks balance out."""
    total = sum(scene.atlas_shapes[o][0] * scene.atlas_shapes[o][1] for o in objects)
    if block_texels is None:
        block_texels = max(GROUP, total // max(1, 4 * int(n_workers)))
    elif isinstance(block_texels, bool) or not isinstance(block_texels, (int, np.integer)) or block_texels < 1:
        raise ValueError(f"block_texels must be an integer >= 1, got {block_texels!r}")
    step = -(-int(block_texels) // GROUP) * GROUP  # whole groups: the stream does not see the blocks
    tasks = []
    for o in objects:
        rows, cols = scene.atlas_shapes[o]
        tasks += [(o, s, min(s + step, rows * cols)) for s in range(0, rows * cols, step)]
    return tasks


def capture_slf(scene, objects=None, texels=None, angular=(16, 16), spp=64, seed=0, progress=True,
                workers=None, scheduler=None, client=None, block_texels=None) -> dict:
    """Capture an SLF per object: dict id -> SurfaceLightField (radiance (rows*cols, m1, m2, 3) and
    ``variance``, the variance of each cell's Monte-Carlo mean, or None at spp = 1).

    scene: a :class:`slfcl.capture.Scene` (or anything :func:`load_scene` takes); texels: re-prepare
    the scene's atlases at this setting first (int or (rows, cols)); angular: (m1, m2) directions;
    spp: samples per direction cell per texel; seed: integer >= 0.
    The capture runs as tasks of ``block_texels`` atlas texels (object x block); in this process
    by default, on a ``distributed.LocalCluster`` of ``workers`` processes, on the Dask cluster at
    ``scheduler`` (address), or through ``client`` (a ``distributed.Client``). The result is the
    same whatever the tasks' size and where they ran. progress: a bar (True), none (False), or a
    callable ``progress(tasks_done, tasks_total)``. Rays/s are printed at the end.
    """
    from .scenes import Scene, load_scene
    mi = mitsuba()
    if not isinstance(scene, Scene):
        scene = load_scene(scene, **({} if texels is None else {"texels": texels}), objects=objects)
    elif texels is not None and texels != scene.texels and tuple(np.atleast_1d(texels)) != tuple(np.atleast_1d(scene.texels)):
        fresh = load_scene(scene.spec if scene.spec is not None else scene.source, texels=texels) \
            if not scene.source.startswith("<") or scene.spec is not None else None
        if fresh is None:
            raise ValueError("texels can only be changed for scenes loaded from a file, dict or built-in; "
                             "pass texels to load_scene instead")
        scene.__dict__.update(fresh.__dict__)  # the caller's wrapper now holds the new atlases
    objects = scene.check_objects(objects)
    m1, m2 = _check_angular(angular)
    if isinstance(spp, bool) or not isinstance(spp, (int, np.integer)) or spp < 1:
        raise ValueError(f"spp must be an integer >= 1, got {spp!r}")
    spp = int(spp)
    seed = _check_seed(seed)
    from .. import tasks as runner
    remote = runner.check_target(workers, scheduler, client)
    tasks = plan_tasks(scene, objects, block_texels, runner.worker_count_hint(workers, client) if remote else 1)
    full = {o: (np.zeros((scene.atlas_shapes[o][0] * scene.atlas_shapes[o][1], m1, m2, 3), np.float32),
                np.zeros((scene.atlas_shapes[o][0] * scene.atlas_shapes[o][1], m1, m2, 3), np.float32) if spp >= 2 else None,
                np.zeros(scene.atlas_shapes[o][0] * scene.atlas_shapes[o][1], bool)) for o in objects}
    n_atlas = sum(b - a for _, a, b in tasks)
    bar = None
    if progress and not callable(progress):
        from tqdm import tqdm
        bar = tqdm(total=n_atlas, unit="texel", desc=f"capture {len(objects)} objects x {m1}x{m2} x {spp} spp"
                   + (f" ({len(tasks)} tasks)" if remote else ""), file=sys.stderr, smoothing=0.1)
    t_start = time.perf_counter()
    stats = {"rays": 0, "kept": 0, "done": 0, "variants": set()}

    def _bar(texels_done, rays):
        stats["bar_rays"] = stats.get("bar_rays", 0) + rays
        if bar is not None:
            el = time.perf_counter() - t_start
            bar.set_postfix_str(f"{stats['bar_rays'] / max(el, 1e-9) / 1e6:.2f} Mrays/s", refresh=False)
            bar.update(texels_done)

    def _done(res, a, b):
        rad, var, mask = full[res["object"]]
        rad[res["texels"]] = res["radiance"]
        if var is not None:
            var[res["texels"]] = res["variance"]
        mask[res["texels"]] = True
        stats["rays"] += res["rays"]
        stats["kept"] += res["kept"]
        stats["variants"].add(res["variant"])
        stats["done"] += 1
        if remote:
            _bar(b - a, res["rays"])
        if callable(progress):
            progress(stats["done"], len(tasks))

    try:
        if remote:
            from . import remote as dist
            t_cluster = dist.run_tasks(scene, tasks, capture_block, (m1, m2), spp, seed, _done, workers=workers,
                                       scheduler=scheduler, client=client)
        else:
            for (o, a, b) in tasks:
                _done(capture_block(scene, o, a, b, (m1, m2), spp, seed, on_texels=_bar), a, b)
    finally:
        if bar is not None:
            bar.close()
    if stats["variants"] - {mi.variant()}:
        raise RuntimeError(f"workers captured with Mitsuba variant(s) {sorted(stats['variants'])}, this process "
                           f"uses {mi.variant()}: set SLFCL_MITSUBA_VARIANT alike everywhere")
    elapsed = t_cluster if remote else time.perf_counter() - t_start
    total = stats["rays"]
    rays_per_s = total / max(elapsed, 1e-9)
    kept = stats["kept"] / max(total, 1)
    print(f"slfcl capture: {total} rays in {elapsed:.1f} s = {rays_per_s / 1e6:.3f} Mrays/s "
          f"({mi.variant()}, {kept * 100:.2f} % of samples landed on their texel"
          + (f"; {len(tasks)} tasks on the cluster, its start not counted" if remote else "") + ")", file=sys.stderr)
    out = {}
    for o in objects:
        rad, var, mask = full[o]
        if not mask.any():
            raise ValueError(f"object {o!r}: no texel of its {scene.atlas_shapes[o]} atlas lies on a chart")
        rows, cols = scene.atlas_shapes[o]
        texel = np.stack(np.divmod(np.arange(rows * cols), cols), 1).astype(np.int32)
        meta = {"scene": scene.source, "texels": scene.texels if not isinstance(scene.texels, tuple) else list(scene.texels),
                "spp": spp, "seed": seed, "stream": STREAM_VERSION, "variant": mi.variant(),
                "slfcl_version": __version__, "frame": "mitsuba si.sh_frame",
                "uv": "texel (row, col) centre at ((col+0.5)/cols, (row+0.5)/rows)",
                "rays_per_s": rays_per_s, "samples_kept": kept,
                "variance": "of the cell's Monte-Carlo mean (s^2/n)" if var is not None else "none (spp 1)"}
        out[o] = SurfaceLightField(rad, texel, (rows, cols), mask, "concentric", o, meta, var)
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
    if int(angular[0]) * int(angular[1]) > 65536:
        raise ValueError(f"angular resolution {angular[0]}x{angular[1]} = {int(angular[0]) * int(angular[1])} directions "
                         "exceeds the 65536 an SLF holds (direction indices are 16-bit)")
    return int(angular[0]), int(angular[1])
