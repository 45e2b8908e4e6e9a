"""Deferred shading of surface light fields from a G-buffer (``slfcl render``: :mod:`slfcl.cli.render`).

``Renderer(objects)`` takes, per object name, the content of a .slfc file or an uncompressed
SurfaceLightField, and shades any G-buffer of those objects: ``image = renderer.render(gbuffer)``;
``renderer.timing`` then holds the kernel time (OpenCL profiling) and the wall time including
transfers, in milliseconds. A file is shaded straight from its codes by the passes its codec's
shader declares (:class:`slfcl.codecs.Shader`); an uncompressed SLF by ``shade_raw``, the same
interpolation on raw radiance, so image error splits into capture/interpolation error and codec
error. Every shader shares footprint.cl's texel and direction lookup, and every per-pixel pass
runs over the frame's object pixels only (listed on the device, pixels.cl: the branch-free passes
would compute the background too). The scene's tables are built
once and kept on the device, and so are a frame's buffers (:class:`slfcl.cl.KeptBuffers`), for
the next frame.

A shader that declares a cell cache (``Shader.cells``: a decode pass of direction cells and the
codec's ``cell_tables``) is run through it by default: per frame, each texel's cells that the
frame looks at are decoded once, then interpolated per pixel, all on the device (cells.cl), with
the image of the single pass (``cell_cache=False``) up to float rounding. Where the device shares
host memory (a CPU device) the kernels read the G-buffer's arrays and write the returned frame in
place. ``render(gb, lod=N)`` shades from the first N coefficients of each texel (a codec stores
them in order of significance: a coarser code); :meth:`Renderer.lod_error_bound` asks the codec
what that can change.
"""
from __future__ import annotations

import threading
import time
import warnings
from dataclasses import dataclass

import numpy as np

from . import container, kernels, reference
from .cl import get_runtime
from .codecs import Shader, codec_class
from .gbuffer import GBuffer
from .slf import SurfaceLightField, atlas_image


def scene_geometry(names, geometries) -> tuple[np.ndarray, np.ndarray, tuple]:
    """The shared part of every shader's tables, for objects of one HRDF shape: per object
    (rows, cols, first atlas entry, 0) int32, the concatenated atlas images (record numbers
    counted over all objects' valid texels, -1 off the charts), and the shape (m1, m2, C)."""
    obj_rows, atlases = [], []
    shape = None
    rec_base = atlas_base = 0
    for name, geo in zip(names, geometries):
        sh = tuple(geo["shape"][1:])
        if shape is not None and sh != shape:
            raise ValueError(f"object {name!r} has HRDFs of {sh}, others {shape}: one scene, one shape")
        shape = sh
        rows, cols = geo["atlas_shape"]
        nv = int(geo["mask"].sum())
        img = atlas_image(geo["texels"], geo["mask"], (rows, cols), np.arange(nv)).ravel()
        atlases.append(np.where(img >= 0, img + rec_base, -1))
        obj_rows.append((rows, cols, atlas_base, 0))
        atlas_base += rows * cols
        rec_base += nv
    if atlas_base >= 2 ** 31 - 1:
        raise ValueError("the scene's atlases exceed 2^31 texels: render it in parts")
    # one -1 more: the branch-free shaders read entry 0 for an invalid neighbour (footprint.cl)
    atlases.append(np.full(1, -1))
    return np.array(obj_rows, np.int32).reshape(-1, 4), np.concatenate(atlases).astype(np.int32), shape


class RawSLF:
    """The shader of uncompressed light fields: shade_raw reads the valid texels' radiance, each
    texel's channels as planes (n, C, m1, m2; raw_shade.cl says why)."""
    codec_id = "raw"
    shader = Shader(files=("footprint.cl", "raw_shade.cl", "shade.cl"), kernel="shade", tables=("radiance",),
                    twin=reference.shade_raw)

    @staticmethod
    def shading_tables(slf: SurfaceLightField) -> dict:
        geo = {"texels": slf.texels, "mask": slf.mask, "atlas_shape": slf.atlas_shape, "shape": slf.radiance.shape}
        rad = slf.radiance[slf.mask].transpose(0, 3, 1, 2)
        return {"geometry": geo, "radiance": np.ascontiguousarray(rad, np.float32)}


def shading_tables(name, obj, shading=None) -> tuple[type, dict]:
    """(the class whose shader shades ``obj``, its tables): an uncompressed SLF, or the content of
    a .slfc file of a codec that declares a shader (its ``shading_class``, or ``shading``)."""
    if isinstance(obj, SurfaceLightField):
        return RawSLF, RawSLF.shading_tables(obj)
    header, sections = container.unpack(obj)
    cls = codec_class(header)
    if not cls.shades_codes(header):
        raise ValueError(f"object {name!r}: the renderer cannot shade this {cls.codec_id!r} file from its codes; "
                         "decode the file (slfcl.decode) and shade the SurfaceLightField")
    cls = cls.shading_class(header) if shading is None else shading
    return cls, cls.shading_tables(header, sections)


def concatenate_tables(shader: Shader, parts: list) -> dict:
    """The scene's tables: each object's tables one after the other, the columns of its records
    that count rows of another table shifted by the rows of the objects before it."""
    bases = dict.fromkeys(shader.tables, 0)
    joined = {k: [] for k in shader.tables}
    refs = shader.refs if isinstance(shader.refs, dict) else {"records": shader.refs}
    for t in parts:
        for k in shader.tables:
            a = t[k]
            if k in refs:
                a = a.astype(np.int64) + np.array([bases[r] if r else 0 for r in refs[k]], np.int64)
            joined[k].append(a)
        for k in shader.tables:
            bases[k] += len(t[k])
    tables = {k: np.concatenate(v) for k, v in joined.items()}
    # Branch-free shaders read row 0 as a stand-in for an invalid texel (masked): keep one row.
    tables = {k: a if len(a) else np.zeros((1, *a.shape[1:]), a.dtype) for k, a in tables.items()}
    # The shaders index with int (footprint.cl): every table must stay below 2^31 elements.
    for k, a in tables.items():
        if a.size >= 2 ** 31:
            raise ValueError(f"the scene's {k} ({a.size} values) exceed the shaders' 2^31 limit: render it in parts")
    for k in refs:
        if k in tables:
            tables[k] = tables[k].astype(np.int32).reshape(-1, 4)
    return tables


@dataclass
class SceneTables:
    """What every shader of a scene reads: the geometry of :func:`scene_geometry`, the class whose
    shader shades the objects (their codec, or :class:`RawSLF`) and its concatenated tables."""
    names: list
    source: type
    objects: np.ndarray
    atlas: np.ndarray
    shape: tuple
    tables: dict
    texel_object: np.ndarray      # (n_valid,) int32: each valid texel's object slot

    @property
    def codec_id(self) -> str:
        return self.source.codec_id

    @property
    def shader(self) -> Shader:
        return self.source.shader

    @property
    def bound(self) -> int:
        """The value of the shader's ``bound`` constant (the largest ``records[:, 2]``, at least
        1), 0 for a shader without one."""
        if not self.shader.bound:
            return 0
        records = self.tables["records"]
        return max(int(records[:, 2].max()) if len(records) else 0, 1)


def scene_tables(objects: dict) -> SceneTables:
    """The tables of a scene of ``objects`` ({name: .slfc content or SurfaceLightField}): all
    compressed by one codec, or all uncompressed, all of one HRDF shape."""
    if not objects:
        raise ValueError("the renderer needs at least one object")
    if len({isinstance(v, SurfaceLightField) for v in objects.values()}) != 1:
        raise ValueError("give either compressed (.slfc bytes) or uncompressed objects, not both")
    names = list(objects)
    classes, parts = zip(*(shading_tables(k, v) for k, v in objects.items()))
    ids = sorted({c.codec_id for c in classes})
    if len(ids) != 1:
        raise ValueError(f"one scene, one codec: the objects hold {', '.join(ids)}")
    # Objects whose shading classes differ (EOB files with and without blocks) are all shaded by
    # the one that derives from every other (it takes their files too), each object's tables its.
    widest = [c for c in classes if all(issubclass(c, k) for k in classes)]
    if not widest:
        raise ValueError(f"the objects' files need different shaders ({', '.join(sorted({c.__name__ for c in classes}))})")
    if len(set(classes)) > 1:
        parts = [p if c is widest[0] else shading_tables(k, v, widest[0])[1]
                 for (k, v), c, p in zip(objects.items(), classes, parts)]
        classes = (widest[0],) * len(parts)
    geometries = [t["geometry"] for t in parts]
    obj_rows, atlas, shape = scene_geometry(names, geometries)
    tables = concatenate_tables(classes[0].shader, list(parts))
    per_object = [len(t["records"]) if "records" in t else int(g["mask"].sum()) for t, g in zip(parts, geometries)]
    texel_object = np.repeat(np.arange(len(parts), dtype=np.int32), per_object)
    return SceneTables(names, classes[0], obj_rows, atlas, shape, tables, texel_object)


# The kernels of cells.cl, besides the codec's decode pass.
CELL_KERNELS = ("cells_sample", "cells_need", "cells_place", "cells_atlas", "cells_shade", "cells_finish")


class Renderer:
    """Shades G-buffers of a fixed set of objects (all with the same m1 x m2 x C, all of one codec
    or all uncompressed: ``codec_id`` says which, "raw" for uncompressed).

    objects      {name: content of a .slfc file, or a SurfaceLightField}
    device       as :func:`slfcl.cl.get_runtime`
    cell_cache   run the shader's cell cache where it declares one (else its single pass)
    need_stride  the cell cache samples every need_stride-th pixel in each direction for the
                 cells a frame needs; margin: cells added around each texel's window
    """

    def __init__(self, objects: dict, device=None, cell_cache: bool = True, need_stride: int = 4, margin: int = 1):
        for k, v in (("need_stride", need_stride), ("margin", margin)):
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < (1 if k == "need_stride" else 0):
                raise ValueError(f"{k} must be an int >= {1 if k == 'need_stride' else 0}, not {v!r}")
        self.need_stride, self.margin = int(need_stride), int(margin)
        scene = scene_tables(objects)
        self.rt = rt = get_runtime(device)
        self.names, self.codec_id, self.shader = scene.names, scene.codec_id, scene.shader
        self._source = scene.source
        self.objects, self.atlas, self.tables = scene.objects, scene.atlas, scene.tables
        self.m1, self.m2, self.channels = scene.shape
        self.maxk = scene.bound
        defines = {"M1": self.m1, "M2": self.m2, "NC": self.channels, **self.shader.defines}
        if self.shader.bound:
            defines[self.shader.bound] = self.maxk
        self._defines = defines
        self.kernel = rt.kernel(self.shader.files, self.shader.kernel, defines)
        # footprint.cl's GBUFFER after the pixels: the objects in planes (rows, cols, first entry), the atlas
        self._geometry = [rt.to_device(np.ascontiguousarray(self.objects[:, :3].T)), np.int32(len(self.objects)),
                          rt.to_device(self.atlas)]
        self._device_tables = [rt.to_device(a) for a in self.tables.values()]
        self._kept = rt.kept_buffers()
        self._all_pixels = (-1, None)       # (P, the list 0..P-1 on the device) of the last full frame
        self.cell_cache = bool(cell_cache) and self.shader.cells is not None
        if self.cell_cache:
            files = self.shader.cell_files
            self._cells = {k: rt.kernel(files, k, defines) for k in CELL_KERNELS}
            self._cells["decode"] = rt.kernel(files, self.shader.cells.kernel, defines)
            # the decode pass's tables: a name is the single pass's table, already on the device
            dev = dict(zip(self.tables, self._device_tables))
            self._decode_tables = [dev[a] if isinstance(a, str) else rt.to_device(a)
                                   for a in self._source.cell_tables(self.tables, scene.texel_object)]
            nt = max(len(self.tables["records"]), 1)
            # values the cache holds (grown to what a frame's windows take, for the next frame)
            self._cache_capacity = min(nt * self.m1 * self.m2 * self.channels, 1 << 22)
        self.timing: dict = {}
        self._lock = threading.Lock()

    def _slots(self, gb: GBuffer) -> np.ndarray:
        """(P,) int32 object slot of each pixel (by name), -1 for the background and for objects
        without a light field here (warned about)."""
        slot = np.full(len(gb.objects) + 1, -1, np.int32)
        missing = [o for o in gb.objects if o not in self.names]
        if missing:
            warnings.warn(f"objects {missing} of the G-buffer have no light field here: shaded black", stacklevel=4)
        for i, o in enumerate(gb.objects):
            slot[i] = self.names.index(o) if o in self.names else -1
        if np.array_equal(slot[:-1], np.arange(len(gb.objects))):
            return gb.object_index.ravel()            # the G-buffer's indices are the slots (int32)
        return slot[gb.object_index.ravel()]          # index -1 picks the last entry: -1

    def pixel_arrays(self, gb: GBuffer):
        """The G-buffer by pixel, as the twins read it: object slots (by name), uv (P, 2), view
        directions (P, 3)."""
        return self._slots(gb), gb.uv.reshape(-1, 2), gb.view_dir.reshape(-1, 3)

    def _pixels(self, gb: GBuffer) -> tuple[list, dict, dict]:
        """The G-buffer on the device as the kernels read it (footprint.cl's GBUFFER): object
        slots, uv and view directions as the GBuffer holds them, then the scene's geometry; the
        pixel lists the passes run over (footprint.cl's PIXELS), {name: (buffer, length)}, built on
        the device (pixels.cl): "pixels" the object pixels, and with the cell cache "samples" those
        of them on its sampling grid (every need_stride-th pixel of every need_stride-th row); and
        the events of their launches."""
        rt, kept = self.rt, self._kept
        slots = self._slots(gb)
        if rt.shares_host_memory:           # the device reads the G-buffer's own arrays (no copy)
            self._frame_arrays = [np.ascontiguousarray(a) for a in (slots, gb.uv, gb.view_dir)]  # kept alive
            pix = [rt.wrap(a) for a in self._frame_arrays]
        else:
            pix = [kept.upload("pix_object", slots), kept.upload("pix_uv", gb.uv), kept.upload("pix_dir", gb.view_dir)]
        h, w = gb.shape
        on = (slots >= 0).reshape(h, w)
        strides = {"pixels": 1, **({"samples": self.need_stride} if self.cell_cache else {})}
        lists, events = {}, {}
        for name, s in strides.items():
            n = int(np.count_nonzero(on[::s, ::s]))     # the host knows the launch sizes: no read-back
            if s == 1 and n == h * w:       # objects everywhere: the list of all pixels, kept on the device
                if self._all_pixels[0] != n:
                    self._all_pixels = (n, rt.to_device(np.arange(n, dtype=np.int32)))
                lists[name] = (self._all_pixels[1], n)
                continue
            lists[name] = (kept.device(name, 4 * max(n, 1)), n)
            if n:
                count = kept.device(f"{name}_count", 4)
                events[f"fill_{name}"] = rt.fill(count, np.zeros(1, np.int32), 4)
                events[f"list_{name}"] = kernels.enqueue_list_pixels(rt, pix[0], (h, w), s, count, lists[name][0])
        return pix + self._geometry, lists, events

    def _cap(self, lod) -> int:
        if lod is None:
            return max(self.maxk, 1)
        if self.shader.bound is None:
            raise ValueError(f"lod: {self.codec_id!r} objects have no coefficient lists to cap")
        if isinstance(lod, bool) or not isinstance(lod, (int, np.integer)):
            raise TypeError(f"lod must be an int (coefficients per texel), not {type(lod).__name__}")
        if lod < 0:
            raise ValueError(f"lod must be >= 0 coefficients per texel, not {lod}")
        return int(min(lod, max(self.maxk, 1)))

    def render(self, gb: GBuffer, lod: int | None = None) -> np.ndarray:
        """(H, W, C) float32 radiance of the G-buffer's view; ``lod``: at most that many
        coefficients per texel (a shader with a ``bound``: EOB's, CPCA's), None for all. One frame at a time (the frame's device
        buffers are kept for the next: calls from several threads wait for each other)."""
        with self._lock:
            return self._render(gb, lod)

    def _render(self, gb: GBuffer, lod) -> np.ndarray:
        t0 = time.perf_counter()
        cap = self._cap(lod)
        rt = self.rt
        n = int(np.prod(gb.shape))
        pix, lists, listing = self._pixels(gb)
        d_list, n_list = lists["pixels"]
        if n_list == 0:               # background alone: nothing to shade
            events, img = {}, np.zeros((n, self.channels), np.float32)
            if self.cell_cache:
                self.cache_stats = {"cells": 0, "texels": 0, "missed_pixels": 0, "wanted_cells": 0}
        elif self.cell_cache:
            events, img = self._render_cells(pix, lists, n, cap)
        else:
            nbytes = n * self.channels * 4
            d_out = self._kept.device("out", nbytes)
            kernel = self.kernel
            if cap < self.maxk:       # the single pass takes the cap as its bound (one build per cap)
                kernel = rt.kernel(self.shader.files, self.shader.kernel, {**self._defines, self.shader.bound: cap})
            events = {"fill": rt.fill(d_out, np.zeros(1, np.float32), nbytes),      # the background
                      "shade": rt.launch(kernel, n_list, *pix, d_list, np.int32(n_list), *self._device_tables,
                                         np.int32(n), d_out)}
            img = np.stack(self._kept.download("out", d_out, (self.channels, n), np.float32), axis=-1)  # channel planes
        img = img.reshape(*gb.shape, self.channels)
        ms = {k: 1e-6 * (ev.profile.end - ev.profile.start) for k, ev in {**listing, **events}.items()}
        self.timing = {"kernel_ms": sum(ms.values()), "wall_ms": 1e3 * (time.perf_counter() - t0), "passes_ms": ms}
        return img

    def _render_cells(self, pix, lists, n, cap) -> tuple[dict, np.ndarray]:
        """The launches of cells.cl (its header says the steps), all enqueued at once: the host
        waits once, for the frame -> their events, (P, C) radiance."""
        rt, kept = self.rt, self._kept
        nc = self.channels
        nt = max(len(self.tables["records"]), 1)
        img = np.zeros((n, nc), np.float32)       # the background's zeros (fresh pages: no cost)
        (d_list, n_list), (d_samples, ns) = lists["pixels"], lists["samples"]
        k = self._cells
        need = kept.device("need", nt * 16)
        ev = {"fill": rt.fill(need, np.array([self.m1, -1, self.m2, -1], np.int32), nt * 16)}
        if ns:
            sampled = kept.device("sampled", 6 * ns * 4)
            ev["sample"] = rt.launch(k["cells_sample"], ns, *pix, d_samples, np.int32(ns), sampled)
            ev["need"] = rt.launch(k["cells_need"], ns, sampled, np.int32(ns), need)
        capacity = self._cache_capacity
        rec, live, counts = kept.device("cache_rec", nt * 16), kept.device("live", nt * 4), kept.device("counts", 16)
        ev["place"] = rt.launch(k["cells_place"], 1, need, np.int32(len(self.tables["records"])), np.int32(self.margin),
                                np.int32(capacity), rec, live, counts)
        cache = kept.device("cache", capacity * 4)    # an unused texel reads value 0 of it, masked
        ev["decode"] = rt.launch(k["decode"], nt, live, counts, rec, *self._decode_tables, np.int32(cap), cache)
        na = len(self.atlas)
        at = [kept.device(f"at{i}", na * 4) for i in range(4)]
        ev["atlas"] = rt.launch(k["cells_atlas"], na, self._geometry[2], np.int32(na), rec, *at)
        planes = kept.device("planes", n_list * nc * 4)
        ev["shade"] = rt.launch(k["cells_shade"], n_list, *pix, d_list, np.int32(n_list), *at, cache, planes)
        if rt.shares_host_memory:
            d_img = rt.wrap(img, writable=True)
        else:
            d_img = kept.device("img", img.nbytes)
            ev["fill_frame"] = rt.fill(d_img, np.zeros(1, np.float32), img.nbytes)
        ev["finish"] = rt.launch(k["cells_finish"], n_list, *pix, d_list, np.int32(n_list), *self._device_tables,
                                 np.int32(cap), planes, counts, d_img)
        rt.finish_wrapped(d_img, img)
        c = rt.to_host(counts, 4, np.int32)
        if c[1] > capacity:           # the windows did not all fit: a larger cache from the next frame on
            self._cache_capacity = int(c[1])
        self.cache_stats = {"cells": int(c[2]) // nc, "texels": int(c[0]), "missed_pixels": int(c[3]),
                            "wanted_cells": int(c[1]) // nc}
        return ev, img

    def lod_error_bound(self, lod: int) -> np.ndarray:
        """(n_texels,) the codec's bound on what shading each texel from at most ``lod``
        coefficients changes in its coded values (:meth:`slfcl.codecs.Codec.lod_error_bound`);
        ValueError for objects without one."""
        return self._source.lod_error_bound(self.tables, self._cap(lod), self.channels)

    def reference(self, gb: GBuffer, lod: int | None = None) -> np.ndarray:
        """The float64 numpy twin of :meth:`render` (slow; for tests and checks)."""
        obj, uv, d = self.pixel_arrays(gb)
        extra = {} if lod is None else {"cap": self._cap(lod)}
        out = self.shader.twin(obj, uv, d, self.objects, self.atlas, (self.m1, self.m2, self.channels),
                               **self.tables, **extra)
        return out.reshape(*gb.shape, self.channels)
