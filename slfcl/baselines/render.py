"""Deferred shading of CPCA-coded surface light fields (cl_kernels/cpca_shade.cl).

``CPCARenderer(objects)`` takes, per object name, the content of a CPCA .slfc file and shades
G-buffers of those objects straight from the codes, with the G-buffer interface, the texel
footprint, the direction interpolation and the timing of :class:`slfcl.render.Renderer` (it is
one: ``render`` and ``pixel_arrays`` are inherited, only the tables and the kernel differ), so
shading speeds of EOB and CPCA compare like for like: ``image = renderer.render(gbuffer)``,
``renderer.timing`` (kernel and wall milliseconds), ``renderer.reference(gbuffer)`` (float64 twin).

The tables go to the device in real units, float32 (as the EOB renderer's bases and values):
per texel (cluster, first weight, q, first component row), the weights, the cluster means and
the components, decoded once from the file's float16 mantissas and power-of-two exponents.
"""
from __future__ import annotations

import numpy as np

from ..cl import get_runtime
from ..render import Renderer, check_shadeable, scene_geometry
from ..slf import SurfaceLightField

_INT_MAX = (1 << 31) - 1


def cpca_codes(data) -> dict:
    """The checked tables of a CPCA .slfc file, in real units: geometry, means (K, D) and
    components (R, D) float32, per valid texel its cluster, its first weight and q, the weights."""
    from .. import container
    from ..codecs import FormatError
    from .cpca import CPCACodec
    header, sections = container.unpack(data)
    codec = header.get("codec")
    if not isinstance(codec, dict) or codec.get("id") != CPCACodec.codec_id:
        raise FormatError(f"the CPCA renderer shades CPCA files; this one holds codec {codec!r}")
    t = CPCACodec.read_tables(header, sections)
    geo, q, cluster = t["geometry"], t["q"], t["cluster"]
    nv = cluster.size
    mean, weight, comp, comp_off = t["mean"], t["weight"], t["components"], t["comp_off"]
    mean_e = t["mean_exponent"].astype(np.int64)
    w_e = t["weight_exponent"].astype(np.int64)
    w_cnt = q[cluster] if nv else np.zeros(0, np.int64)
    w_off = t["w_off"]
    with np.errstate(over="ignore", invalid="ignore"):
        means = np.ldexp(mean.astype(np.float64), mean_e[:, None]).astype(np.float32)
        w = np.ldexp(weight.astype(np.float64), np.repeat(w_e, w_cnt)).astype(np.float32)
    comps = comp.astype(np.float32)
    if not (np.all(np.isfinite(means)) and np.all(np.isfinite(comps)) and np.all(np.isfinite(w))):
        raise FormatError("means, components or weights are not finite (in float32)")
    # |H| <= max|mean_k| + sum_j |w_j| max|component_j| per texel: the renderer refuses what the
    # decoder would (a decode that is not finite), before anything is shaded.
    comp_peak = np.abs(comps.astype(np.float64)).max(axis=1, initial=0.0)
    mean_peak = np.abs(means.astype(np.float64)).max(axis=1, initial=0.0)
    owner = np.repeat(np.arange(nv), w_cnt)
    first_comp = comp_off[:-1][cluster] if nv else np.zeros(0, np.int64)
    j = np.arange(owner.size) - w_off[:-1][owner]
    bound = mean_peak[cluster] + np.bincount(owner, np.abs(w.astype(np.float64)) * comp_peak[first_comp[owner] + j],
                                             minlength=nv)
    check_shadeable(geo, bound)
    return {"geometry": geo, "means": means, "comps": comps, "cluster": cluster, "w_off": w_off[:-1],
            "q": w_cnt, "comp_off": comp_off[:-1][cluster] if nv else np.zeros(0, np.int64), "weights": w}


class CPCARenderer(Renderer):
    """Shades G-buffers of a fixed set of CPCA-coded objects (all with the same m1 x m2 x C).

    objects   {name: content of a CPCA .slfc file}
    device    as :func:`slfcl.cl.get_runtime`
    """

    def __init__(self, objects: dict, device=None):   # noqa: D107 - the tables differ, not the interface
        if not objects:
            raise ValueError("the renderer needs at least one object")
        if any(isinstance(v, SurfaceLightField) for v in objects.values()):
            raise ValueError("CPCARenderer shades CPCA .slfc contents; shade uncompressed SLFs with slfcl.render.Renderer")
        self.rt = get_runtime(device)
        self.raw = False
        self.names = list(objects)
        codes = [cpca_codes(data) for data in objects.values()]
        self.objects, self.atlas, shape = scene_geometry(self.names, [c["geometry"] for c in codes])
        recs, weights, means, comps = [], [], [], []
        cl_base = comp_base = w_base = 0
        for c in codes:          # records in scene numbering: cluster, weight and component offsets shift
            recs.append(np.stack([c["cluster"] + cl_base, c["w_off"] + w_base, c["q"], c["comp_off"] + comp_base], axis=1))
            weights.append(c["weights"])
            means.append(c["means"])
            comps.append(c["comps"])
            cl_base += len(c["means"])
            comp_base += len(c["comps"])
            w_base += len(c["weights"])
        self.m1, self.m2, self.channels = shape
        D = self.m1 * self.m2 * self.channels
        self.records = np.concatenate(recs).astype(np.int64).reshape(-1, 4)
        self.weights = np.concatenate(weights).astype(np.float32)
        self.means = np.concatenate(means).reshape(-1, self.m1, self.m2, self.channels)
        self.comps = np.concatenate(comps).reshape(-1, self.m1, self.m2, self.channels)
        for what, size in (("weights", self.weights.size),
                           ("mean values", self.means.size), ("component values", self.comps.size)):
            if size > _INT_MAX:
                raise ValueError(f"the scene's {what} ({size}) exceed the shader's 2^31 - 1 limit")
        self.records = self.records.astype(np.int32)
        self.max_q = int(self.records[:, 2].max()) if len(self.records) else 0
        rt = self.rt
        defines = {"M1": self.m1, "M2": self.m2, "NC": self.channels, "MAXK": 1, "MAXQ": max(self.max_q, 1)}
        self.kernel = rt.kernel(("shade.cl", "cpca_shade.cl"), "shade_cpca", defines)
        self._tables = [rt.to_device(self.objects), rt.to_device(self.atlas), rt.to_device(self.records),
                        rt.to_device(self.weights), rt.to_device(self.means.reshape(-1, D)),
                        rt.to_device(self.comps.reshape(-1, D))]
        self.timing: dict = {}

    def reference(self, gb) -> np.ndarray:
        """The float64 numpy twin of :meth:`render` (slow; for tests and checks)."""
        from .reference import shade_cpca
        obj, uv, d = self.pixel_arrays(gb)
        out = shade_cpca(obj, uv, d[:, :3], self.objects, self.atlas, self.records, self.weights,
                         self.means, self.comps, self.m1, self.m2)
        return out.reshape(*gb.shape, self.channels)
