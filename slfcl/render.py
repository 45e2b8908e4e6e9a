"""Deferred shading of surface light fields from a G-buffer (shade.cl), and ``slfcl render``.

``Renderer(objects)`` takes, per object name, either the content of an EOB .slfc file (shaded
from its sparse codes by ``shade_eob``) or an uncompressed SurfaceLightField (``shade_raw``, the
same interpolation on raw radiance, so image error splits into capture/interpolation error and
codec error). It builds the scene's tables once, keeps them on the device, and shades any
G-buffer of those objects: ``image = renderer.render(gbuffer)``; ``renderer.timing`` then holds the
kernel time (OpenCL profiling) and the wall time including transfers, in milliseconds.
"""
from __future__ import annotations

import time
import warnings
from pathlib import Path

import numpy as np

from .cl import get_runtime
from .gbuffer import GBuffer
from .slf import SurfaceLightField


def atlas_records(geometry_texels, mask, atlas_shape) -> np.ndarray:
    """(rows * cols,) int32: the record (valid-texel number) of each atlas texel, -1 if none."""
    rows, cols = atlas_shape
    img = np.full(rows * cols, -1, np.int32)
    valid = np.flatnonzero(mask)
    if geometry_texels is None:
        img[valid] = np.arange(valid.size)
    else:
        t = geometry_texels[valid]
        img[t[:, 0] * cols + t[:, 1]] = np.arange(valid.size)
    return img


def scene_geometry(names, geometries) -> tuple[np.ndarray, np.ndarray, tuple]:
    """The shared part of every renderer's tables, for objects of one HRDF shape: per object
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
        img = atlas_records(geo["texels"], geo["mask"], (rows, cols))
        atlases.append(np.where(img >= 0, img + rec_base, -1))
        obj_rows.append((rows, cols, atlas_base, 0))
        atlas_base += rows * cols
        rec_base += int(geo["mask"].sum())
    if atlas_base >= 2 ** 31:
        raise ValueError("the scene's atlases exceed 2^31 texels: render it in parts")
    return np.array(obj_rows, np.int32).reshape(-1, 4), np.concatenate(atlases).astype(np.int32), shape


def eob_codes(data) -> dict:
    """The checked tables of an EOB .slfc file (see EOBCodec.read_codes)."""
    from . import container
    from .container import FormatError
    from .eob_codec import EOBCodec
    header, sections = container.unpack(data)
    codec = header.get("codec")
    if not isinstance(codec, dict) or codec.get("id") != EOBCodec.codec_id:
        raise FormatError(f"the renderer shades EOB files; this one holds codec {codec!r}")
    return EOBCodec.read_codes(header, sections)


class Renderer:
    """Shades G-buffers of a fixed set of objects (all with the same m1 x m2 x C)."""

    def __init__(self, objects: dict, device=None):
        if not objects:
            raise ValueError("the renderer needs at least one object")
        self.rt = get_runtime(device)
        kinds = {isinstance(v, SurfaceLightField) for v in objects.values()}
        if len(kinds) != 1:
            raise ValueError("give either compressed (.slfc bytes) or uncompressed objects, not both")
        self.raw = kinds == {True}
        self.names = list(objects)
        if self.raw:
            geos = [{"texels": v.texels, "mask": v.mask, "atlas_shape": v.atlas_shape, "shape": v.radiance.shape}
                    for v in objects.values()]
        else:
            codes = [eob_codes(v) for v in objects.values()]
            geos = [c["geometry"] for c in codes]
        self.objects, self.atlas, shape = scene_geometry(self.names, geos)
        self.m1, self.m2, self.channels = shape
        if self.raw:
            parts = [np.ascontiguousarray(v.radiance[v.mask]) for v in objects.values()]
        else:
            parts, ex_base, coef_base = [], 0, 0
            for c in codes:      # records in scene numbering: exemplar and coefficient offsets shift
                count = np.diff(c["offset"])
                rec = np.stack([c["exemplar"] + ex_base, c["offset"][:-1] + coef_base, count, np.zeros_like(count)], axis=1)
                parts.append((rec, c["idx"], c["val"], c["U"], c["V"]))
                ex_base += len(c["U"])
                coef_base += int(c["offset"][-1])
        # shade.cl indexes with int (see its header): every table must stay below 2^31 elements.
        if sum(int(np.prod(p.shape)) if self.raw else int(p[1].size) * 4 for p in parts) >= 2 ** 31:
            raise ValueError("the scene's tables exceed 2^31 elements: render it in parts")
        rt = self.rt
        defines = {"M1": self.m1, "M2": self.m2, "NC": self.channels}
        if self.raw:
            self.radiance = np.concatenate(parts).astype(np.float32)
            self.kernel = rt.kernel(("shade.cl",), "shade_raw", {**defines, "MAXK": 1})
            self._tables = [rt.to_device(self.objects), rt.to_device(self.atlas), rt.to_device(self.radiance)]
        else:
            self.records = np.concatenate([p[0] for p in parts]).astype(np.int32)
            self.coef_idx = np.concatenate([p[1] for p in parts]).astype(np.int64)
            self.coef_val = np.concatenate([p[2] for p in parts]).astype(np.float32)
            self.U = np.concatenate([p[3] for p in parts]).astype(np.float32)
            self.V = np.concatenate([p[4] for p in parts]).astype(np.float32)
            packed = np.zeros((len(self.coef_idx), 4), np.float32)
            packed[:, :self.channels] = self.coef_val
            r, c = np.divmod(self.coef_idx, self.m2)
            packed[:, 3] = (r | (c << 16)).astype(np.uint32).view(np.float32)
            self.max_count = int(self.records[:, 2].max()) if len(self.records) else 0
            self.kernel = rt.kernel(("shade.cl",), "shade_eob", {**defines, "MAXK": max(self.max_count, 1)})
            self._tables = [rt.to_device(self.objects), rt.to_device(self.atlas), rt.to_device(self.records),
                            rt.to_device(packed), rt.to_device(self.U), rt.to_device(self.V)]
        self.timing: dict = {}

    def pixel_arrays(self, gb: GBuffer):
        """The G-buffer as the kernel reads it: object slots (by name), uv, directions (float4)."""
        slot = np.full(len(gb.objects) + 1, -1, np.int32)
        missing = [o for o in gb.objects if o not in self.names]
        if missing:
            warnings.warn(f"objects {missing} of the G-buffer have no light field here: shaded black", stacklevel=3)
        for i, o in enumerate(gb.objects):
            slot[i] = self.names.index(o) if o in self.names else -1
        obj = slot[gb.object_index.ravel()]          # index -1 picks the last entry: -1
        uv = np.ascontiguousarray(gb.uv.reshape(-1, 2), np.float32)
        d = np.zeros((obj.size, 4), np.float32)
        d[:, :3] = gb.view_dir.reshape(-1, 3)
        return obj, uv, d

    def render(self, gb: GBuffer) -> np.ndarray:
        """(H, W, C) float32 radiance of the G-buffer's view."""
        t0 = time.perf_counter()
        obj, uv, d = self.pixel_arrays(gb)
        rt = self.rt
        n = obj.size
        d_out = rt.empty(n * self.channels * 4)
        g, l = rt.work_group(self.kernel, n, preferred=64)
        ev = self.kernel(rt.queue, (g,), (l,), rt.to_device(obj), rt.to_device(uv), rt.to_device(d),
                         *self._tables, np.int32(n), d_out)
        img = rt.to_host(d_out, (*gb.shape, self.channels), np.float32)
        self.timing = {"kernel_ms": 1e-6 * (ev.profile.end - ev.profile.start),
                       "wall_ms": 1e3 * (time.perf_counter() - t0)}
        return img

    def reference(self, gb: GBuffer) -> np.ndarray:
        """The float64 numpy twin of :meth:`render` (slow; for tests and checks)."""
        from . import reference as ref
        obj, uv, d = self.pixel_arrays(gb)
        if self.raw:
            out = ref.shade_raw(obj, uv, d[:, :3], self.objects, self.atlas, self.radiance)
        else:
            out = ref.shade_eob(obj, uv, d[:, :3], self.objects, self.atlas, self.records, self.coef_idx,
                                self.coef_val, self.U, self.V, self.m1, self.m2)
        return out.reshape(*gb.shape, self.channels)


def _gbuffer_paths(path: Path, orbit):
    if orbit is None:
        return [path]
    if orbit < 1:
        raise ValueError(f"--orbit needs at least 1 view, got {orbit}")
    paths = [path.with_name(f"{path.stem}_{k:03d}{path.suffix}") for k in range(orbit)]
    for p in paths:
        if not p.is_file():
            raise ValueError(f"{p}: no such G-buffer (slfcl gbuffer --orbit {orbit} writes them)")
    return paths


def cmd_render(args) -> int:
    from . import container, io
    from .scene import unpack_scene
    objects = {}
    for f in args.input:
        for name, data in unpack_scene(container.load(f)).items():
            if name in objects:
                raise ValueError(f"{f}: object {name!r} is given twice")
            objects[name] = data
    renderer = Renderer(objects)
    out = Path(args.output)
    if out.suffix.lower() not in (".exr", ".png"):
        raise ValueError(f"{out}: render writes .exr (with a .png beside it)")
    views = _gbuffer_paths(Path(args.gbuffer), args.orbit)
    gbs = [io.load_gbuffer(p) for p in views]
    frames, kernel_ms, wall_ms = [], [], []
    for k, gb in enumerate(gbs):
        renderer.render(gb)                 # a first run per view size pays the driver's set-up
        img = renderer.render(gb)
        frames.append(img if img.shape[2] == 3 else np.repeat(img, 3, axis=2))
        kernel_ms.append(renderer.timing["kernel_ms"])
        wall_ms.append(renderer.timing["wall_ms"])
        print(f"frame {k}: {gb.shape[1]}x{gb.shape[0]}, kernel {kernel_ms[-1]:.2f} ms, "
              f"wall {wall_ms[-1]:.2f} ms (with transfers)")
    for k, img in enumerate(frames):
        p = out.with_suffix(".exr") if len(frames) == 1 else out.with_name(f"{out.stem}_{k:03d}.exr")
        io.save_frame(p, img, exposure=args.exposure)
    print(f"mean fps: {1e3 / np.mean(kernel_ms):.1f} (kernel), {1e3 / np.mean(wall_ms):.1f} (wall)")
    return 0


def register(sub) -> None:
    """Add the ``render`` sub-command to the slfcl command line."""
    p = sub.add_parser("render", help="shade compressed SLFs per pixel of a G-buffer (OpenCL)")
    p.add_argument("input", nargs="+", help=".slfc files (one object each, or scene files)")
    p.add_argument("--gbuffer", required=True, help="G-buffer .exr of `slfcl gbuffer`")
    p.add_argument("--orbit", type=int, default=None, help="render GBUFFER_000.exr ... of `slfcl gbuffer --orbit N`")
    p.add_argument("-o", "--output", required=True, help="frame .exr (a tone-mapped .png is written beside it)")
    p.add_argument("--exposure", type=float, default=1.0, help="exposure of the .png (default 1)")
    p.set_defaults(func=cmd_render)
