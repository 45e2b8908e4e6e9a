"""Scenes in: Mitsuba XML files, Mitsuba scene dicts, and the built-ins (``builtin:teapot``,
``builtin:teapot-glossy``, ``builtin:spheres``), wrapped with what capture needs per object.

Every captured object must be a Mitsuba mesh with a usable UV atlas: meshes without UVs, or with
overlapping / out-of-range UVs, are replaced by a copy with a fresh xatlas atlas. Shapes are kept
apart (``optimize=False``): merging would also merge their atlases. Scenes are z-up in the built-ins.
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import mesh as meshlib
from ._mitsuba import mitsuba

DEFAULT_TEXELS = 32
BUILTINS = ("teapot", "teapot-glossy", "spheres")


@dataclass(eq=False)
class Scene:
    """A loaded scene: the Mitsuba scene plus, per capturable object id, its mesh and atlas."""

    mi_scene: object
    integrator: object  # the scene's own integrator (kept: a rebuilt scene cannot reuse it)
    source: str
    texels: object  # int (texels along each object's longest side) or (rows, cols)
    objects: list  # capturable object ids, in scene order
    atlas_shapes: dict  # id -> (rows, cols)
    shapes: dict  # id -> mitsuba Mesh
    unwrapped: list = field(default_factory=list)  # ids that got a fresh xatlas atlas
    focus: list = field(default_factory=list)  # objects orbit cameras look at (default: all)
    up: tuple = (0.0, 0.0, 1.0)
    inside: tuple | None = None  # (min, max) box cameras must stay in (closed rooms), or None
    spec: object = None  # what load_scene was given ("builtin:NAME", absolute XML path or dict): workers reload it

    @property
    def variant(self) -> str:
        return mitsuba().variant()

    def check_objects(self, objects) -> list:
        """Validated list of object ids (default: every capturable object)."""
        if objects is None:
            return list(self.objects)
        if isinstance(objects, str):
            objects = [objects]
        objects = list(objects)
        if not objects:
            raise ValueError("no objects chosen")
        all_ids = {s.id() for s in self.mi_scene.shapes()}
        for o in objects:
            if o not in self.shapes:
                if o in all_ids:
                    raise ValueError(f"object {o!r} cannot be captured (an emitter or not a mesh); "
                                     f"capturable: {', '.join(self.objects)}")
                raise ValueError(f"unknown object id {o!r} in {self.source}; capturable: {', '.join(self.objects)}")
        if len(set(objects)) != len(objects):
            raise ValueError(f"object ids repeat: {objects}")
        return objects

    def bbox(self, objects=None):
        objs = self.check_objects(objects or self.focus or None)
        lo = np.full(3, np.inf)
        hi = np.full(3, -np.inf)
        for o in objs:
            b = self.shapes[o].bbox()
            lo = np.minimum(lo, np.array(b.min, np.float64).ravel()[:3])
            hi = np.maximum(hi, np.array(b.max, np.float64).ravel()[:3])
        return lo, hi

    def __repr__(self):
        parts = ", ".join(f"{o} {r}x{c}" for o, (r, c) in self.atlas_shapes.items())
        return f"Scene({self.source}: {parts}; variant {self.variant})"


def _check_texels(texels):
    if isinstance(texels, (tuple, list)):
        if len(texels) != 2 or any(int(t) != t or t < 1 for t in texels):
            raise ValueError(f"a fixed atlas size must be two integers >= 1 (rows, cols), got {texels}")
        return (int(texels[0]), int(texels[1]))
    if isinstance(texels, bool) or not isinstance(texels, (int, float, np.integer, np.floating)) \
            or not np.isfinite(texels) or texels < 1:
        raise ValueError(f"texels must be >= 1 (texels along the longest side) or (rows, cols), got {texels!r}")
    return int(texels) if float(texels).is_integer() else float(texels)


def make_mesh(name, v, f, uv=None, n=None, bsdf=None):
    """A Mitsuba mesh from numpy arrays (positions in world space)."""
    mi = mitsuba()
    props = mi.Properties()
    if bsdf is not None:
        props["bsdf"] = bsdf if isinstance(bsdf, mi.BSDF) else mi.load_dict(bsdf)
    m = mi.Mesh(name, len(v), len(f), props=props, has_vertex_normals=n is not None,
                has_vertex_texcoords=uv is not None)
    p = mi.traverse(m)
    for key, arr, dt in (("vertex_positions", v, np.float32), ("faces", f, np.uint32),
                         ("vertex_texcoords", uv, np.float32), ("vertex_normals", n, np.float32)):
        if arr is not None:  # the buffer's own type: mi.Float under JIT, a dynamic array in scalar
            p[key] = type(p[key])(np.ascontiguousarray(arr, dt).ravel())
    p.update()
    return m


def is_triangle_mesh(shape) -> bool:
    """A mesh with vertex positions (Mitsuba's rectangle says is_mesh() but holds none)."""
    return bool(shape.is_mesh()) and "vertex_positions" in mitsuba().traverse(shape).keys()


def shape_kind(shape) -> str:
    """The shape's Mitsuba class (Sphere, Rectangle, ...) for messages."""
    return str(shape).split("[", 1)[0].strip() or type(shape).__name__


ANALYTIC_SEGMENTS = 64    # around a sphere, disk or cylinder (half as many rings along a sphere)


def analytic_kind(shape) -> str | None:
    """"sphere", "rectangle", "disk" or "cylinder" for those analytic shapes, else None."""
    k = shape_kind(shape).lower()
    return k if k in ("sphere", "rectangle", "disk", "cylinder") else None


def tessellate_analytic(shape, segments: int = ANALYTIC_SEGMENTS):
    """(vertices, faces, uv, normals) in world space of an analytic shape, its own (u, v) chart
    kept (Mitsuba's, so a G-buffer of the mesh reads the uv the shape has): rectangle
    ((x + 1) / 2, (y + 1) / 2) of [-1, 1]^2; disk (r, phi / 2 pi); sphere (phi / 2 pi, theta / pi);
    cylinder (phi / 2 pi, z) of radius 1, z in [0, 1]; each a grid in (u, v) mapped through the
    shape's to_world (seams get their own vertices, so the chart never wraps)."""
    kind = analytic_kind(shape)
    if kind is None:
        raise ValueError(f"{shape.id()!r} ({shape_kind(shape)}) is not an analytic shape slfcl tessellates")
    nu, nv = {"rectangle": (1, 1), "disk": (16, segments), "sphere": (segments, segments // 2),
              "cylinder": (segments, 1)}[kind]
    u, v = np.meshgrid(np.linspace(0, 1, nu + 1), np.linspace(0, 1, nv + 1), indexing="ij")
    u, v = u.ravel(), v.ravel()
    if kind == "rectangle":
        p = np.stack([2 * u - 1, 2 * v - 1, np.zeros_like(u)], 1)
        n = np.tile([0.0, 0.0, 1.0], (len(u), 1))
    elif kind == "disk":
        phi = 2 * np.pi * v
        p = np.stack([u * np.cos(phi), u * np.sin(phi), np.zeros_like(u)], 1)
        n = np.tile([0.0, 0.0, 1.0], (len(u), 1))
    elif kind == "sphere":
        phi, theta = 2 * np.pi * u, np.pi * v
        p = np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)], 1)
        n = p.copy()
    else:
        phi = 2 * np.pi * u
        p = np.stack([np.cos(phi), np.sin(phi), v], 1)
        n = np.stack([np.cos(phi), np.sin(phi), np.zeros_like(u)], 1)
    grid = np.arange((nu + 1) * (nv + 1)).reshape(nu + 1, nv + 1)
    a, b, c, d = grid[:-1, :-1].ravel(), grid[1:, :-1].ravel(), grid[1:, 1:].ravel(), grid[:-1, 1:].ravel()
    f = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    # Keep the triangles the chart does not collapse (a sphere's poles, a disk's centre).
    pf = p[f]
    area = np.linalg.norm(np.cross(pf[:, 1] - pf[:, 0], pf[:, 2] - pf[:, 0]), axis=1)
    f = f[area > 1e-12]
    # Faces wound so that their normal agrees with the shape's outward normal.
    pf = p[f]
    fn = np.cross(pf[:, 1] - pf[:, 0], pf[:, 2] - pf[:, 0])
    flip = np.sum(fn * n[f].mean(axis=1), axis=1) < 0
    f[flip] = f[flip][:, ::-1]
    M = np.array(mitsuba().traverse(shape)["to_world"].matrix, np.float64).reshape(4, 4)
    pw = p @ M[:3, :3].T + M[:3, 3]
    nw = n @ np.linalg.inv(M[:3, :3])
    nw /= np.maximum(np.linalg.norm(nw, axis=1, keepdims=True), 1e-300)
    if np.linalg.det(M[:3, :3]) < 0:          # a mirroring transform turns the winding inside out
        f = f[:, ::-1]
    return pw, f.astype(np.int64), np.stack([u, v], 1), nw


def mesh_arrays(shape):
    """(vertices, faces, uv or None, normals or None) of a Mitsuba mesh, in world space."""
    mi = mitsuba()
    p = mi.traverse(shape)
    v = np.array(p["vertex_positions"], np.float64).reshape(-1, 3)
    f = np.array(p["faces"], np.int64).reshape(-1, 3)
    uv = np.array(p["vertex_texcoords"], np.float64).reshape(-1, 2) if "vertex_texcoords" in p.keys() \
        and shape.has_vertex_texcoords() else None
    n = np.array(p["vertex_normals"], np.float64).reshape(-1, 3) if "vertex_normals" in p.keys() \
        and shape.has_vertex_normals() else None
    return v, f, uv, n


# Built-in scenes ----------------------------------------------------------------------------

def _quad(c, a, b):
    """Rectangle centre c, edge vectors a (along u) and b (along v); normal = a x b."""
    c, a, b = (np.asarray(x, np.float64) for x in (c, a, b))
    v = np.array([c - a / 2 - b / 2, c + a / 2 - b / 2, c + a / 2 + b / 2, c - a / 2 + b / 2])
    f = np.array([[0, 1, 2], [0, 2, 3]])
    uv = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], np.float64)
    return v, f, uv


def _uv_sphere_free(radius, centre, subdiv=3):
    import trimesh  # icosphere: no UVs, so the generic path gives it an xatlas atlas
    m = trimesh.creation.icosphere(subdivisions=subdiv, radius=radius)
    v = m.vertices + np.asarray(centre)
    return v, m.faces, m.vertex_normals


def _builtin_dict(name, texels):
    mi = mitsuba()
    from .teapot import tessellate
    d = {"type": "scene"}
    if name == "spheres":
        d["integrator"] = {"type": "path", "max_depth": 6}
        v, f, n = _uv_sphere_free(0.5, (0, 0, 0.5))
        d["sphere"] = make_mesh("sphere", v, f, None, n,
                                {"type": "roughconductor", "material": "Au", "alpha": 0.3})
        v, f, uv = _quad((0, 0, 0), (3, 0, 0), (0, 3, 0))
        d["plane"] = make_mesh("plane", v, f, uv, None,
                               {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.6, 0.6, 0.6]}})
        v, f, uv = _quad((0.8, -0.6, 2.0), (0.6, 0, 0), (0, -0.6, 0))  # faces down
        d["light"] = make_mesh("light", v, f, uv, None, {"type": "diffuse"})
        d["light_emitter"] = 12.0
        d["env"] = {"type": "constant", "radiance": {"type": "rgb", "value": [0.15, 0.2, 0.3]}}
        d["sensor"] = _sensor_dict(mi, (2.2, -2.6, 1.6), (0, 0, 0.4), (0, 0, 1), 40, 160, 120)
        return d, ["sphere"], None
    glossy = name == "teapot-glossy"
    d["integrator"] = {"type": "path", "max_depth": 6 if glossy else 8}
    half, height = 12.0, 14.0
    diffuse = lambda rgb: {"type": "diffuse", "reflectance": {"type": "rgb", "value": rgb}}  # noqa: E731
    walls = {
        "floor": ((0, 0, 0), (2 * half, 0, 0), (0, 2 * half, 0),
                  {"type": "roughplastic", "alpha": 0.08, "diffuse_reflectance": {"type": "rgb", "value": [0.45, 0.43, 0.4]}}),
        "ceiling": ((0, 0, height), (2 * half, 0, 0), (0, -2 * half, 0), diffuse([0.75, 0.75, 0.75])),
        "wall_left": ((-half, 0, height / 2), (0, 2 * half, 0), (0, 0, height), diffuse([0.63, 0.07, 0.05])),
        "wall_right": ((half, 0, height / 2), (0, -2 * half, 0), (0, 0, height), diffuse([0.12, 0.45, 0.09])),
        "wall_back": ((0, half, height / 2), (2 * half, 0, 0), (0, 0, height), diffuse([0.75, 0.75, 0.75])),
        "wall_front": ((0, -half, height / 2), (-2 * half, 0, 0), (0, 0, height), diffuse([0.75, 0.75, 0.75])),
    }
    # A raw teapot sits on z = 0 and is 6.4 long; lift it off the floor to avoid coincident faces.
    from .mesh import longest_side
    v0, *_ = tessellate(1.0, grid=2)
    density = texels / longest_side(v0) if not isinstance(texels, tuple) else None
    if density is None:  # fixed atlas: pick the density that fills it, then the charts scale to it
        density = 1.0
        for _ in range(30):
            *_, shape_ = tessellate(density)
            s = min(texels[0] / shape_[0], texels[1] / shape_[1])
            if 0.97 < s <= 1.0:
                break
            density *= s ** 0.5 if s > 1 else s
    v, f, uv, n, atlas = tessellate(density, grid=12, offset=(0, 0, 0.01))
    if isinstance(texels, tuple):
        uv = uv * np.array([atlas[1] / texels[1], atlas[0] / texels[0]])
        atlas = texels
    bsdf = ({"type": "roughplastic", "alpha": 0.12, "diffuse_reflectance": {"type": "rgb", "value": [0.1, 0.2, 0.55]}}
            if glossy else
            {"type": "roughdielectric", "alpha": 0.12, "int_ior": 1.5, "ext_ior": 1.0,
             "specular_transmittance": {"type": "rgb", "value": [0.9, 0.75, 0.5]}})
    d["teapot"] = make_mesh("teapot", v, f, uv, n, bsdf)
    d["_teapot_atlas"] = atlas
    for k, (c, a, b, m) in walls.items():
        vv, ff, uu = _quad(c, a, b)
        d[k] = make_mesh(k, vv, ff, uu, None, m)
    v, f, uv = _quad((0, 0, height - 1e-3), (3, 0, 0), (0, -3, 0))  # faces down
    d["light"] = make_mesh("light", v, f, uv, None, {"type": "diffuse"})
    d["light_emitter"] = 60.0
    d["sensor"] = _sensor_dict(mi, (7.5, -9.0, 5.5), (0.2, 0, 1.4), (0, 0, 1), 45, 320, 240)
    return d, ["teapot"], (np.array([-half, -half, 0.0]), np.array([half, half, height]))


def _sensor_dict(mi, origin, target, up, fov, w, h):
    return {"type": "perspective", "fov": float(fov), "fov_axis": "x",
            "to_world": mi.ScalarTransform4f().look_at(origin=list(origin), target=list(target), up=list(up)),
            "film": {"type": "hdrfilm", "width": int(w), "height": int(h), "rfilter": {"type": "box"},
                     "pixel_format": "rgb"}}


def _load_builtin(name, texels):
    mi = mitsuba()
    if name not in BUILTINS:
        raise ValueError(f"unknown built-in scene 'builtin:{name}'; known: {', '.join('builtin:' + b for b in BUILTINS)}")
    d, focus, inside = _builtin_dict(name, texels)
    # Area light: rebuild the light mesh with an emitter attached.
    radiance = d.pop("light_emitter")
    lv, lf, luv, _ = mesh_arrays(d["light"])
    props = mi.Properties()
    props["emitter"] = mi.load_dict({"type": "area", "radiance": {"type": "rgb", "value": [radiance, radiance * 0.92, radiance * 0.8]}})
    props["bsdf"] = mi.load_dict({"type": "diffuse"})
    light = mi.Mesh("light", len(lv), len(lf), props=props, has_vertex_normals=False, has_vertex_texcoords=False)
    p = mi.traverse(light)
    p["vertex_positions"] = type(p["vertex_positions"])(lv.astype(np.float32).ravel())
    p["faces"] = type(p["faces"])(lf.astype(np.uint32).ravel())
    p.update()
    d["light"] = light
    fixed = {"teapot": d.pop("_teapot_atlas")} if "_teapot_atlas" in d else {}
    scene = mi.load_dict(d, optimize=False)
    return scene, focus, inside, fixed


def load_scene(source, texels=DEFAULT_TEXELS, objects=None) -> Scene:
    """Load a scene: ``"builtin:NAME"``, a Mitsuba XML path, or a Mitsuba scene dict.

    texels: texels along each object's longest side (int), or a fixed atlas size (rows, cols).
    objects: ids to prepare (default: every shape that is not an emitter; analytic spheres,
    rectangles, disks and cylinders tessellated on their own uv chart). Bad input raises ValueError.
    """
    mi = mitsuba()
    texels = _check_texels(texels)
    focus, inside, fixed = [], None, {}
    spec = source
    if isinstance(source, dict):
        label = "<scene dict>"
        try:
            scene = mi.load_dict(source, optimize=False)
        except Exception as e:
            raise ValueError(f"invalid Mitsuba scene dict: {e}") from e
    elif isinstance(source, (str, os.PathLike)) and str(source).startswith("builtin:"):
        label = spec = str(source)
        scene, focus, inside, fixed = _load_builtin(label.split(":", 1)[1], texels)
    elif isinstance(source, (str, os.PathLike)):
        path = Path(source)
        label = str(path)
        if not path.is_file():
            raise ValueError(f"scene file {path} does not exist")
        spec = str(path.resolve())
        try:
            scene = mi.load_file(str(path), optimize=False)
        except Exception as e:
            msg = str(e).strip().splitlines()
            raise ValueError(f"scene file {path} could not be loaded: {msg[-1] if msg else type(e).__name__}") from e
    else:
        raise ValueError(f"a scene is 'builtin:NAME', an XML path or a dict, got {type(source).__name__}")
    if not isinstance(scene, mi.Scene):
        raise ValueError(f"{label} describes a {type(scene).__name__}, not a scene")
    out = _prepare(scene, label, texels, objects, focus, inside, fixed)
    out.spec = spec
    return out


def _prepare(scene, label, texels, objects, focus, inside, fixed) -> Scene:
    mi = mitsuba()
    integrator = scene.integrator()
    if integrator is None:  # a dict without one (XML files get Mitsuba's default): the same default
        integrator = mi.load_dict({"type": "path"})
    atlas, order, unwrapped = {}, [], []
    replaced = {}
    # By default every shape that is not an emitter: triangle meshes as they are, the analytic
    # sphere, rectangle, disk and cylinder tessellated with their own uv chart; other analytic
    # shapes (curves, SDF grids, ...) are refused by name.
    shapes = [s for s in scene.shapes() if not s.is_emitter() and not s.is_sensor()]
    candidates = list(shapes)
    by_id = {s.id(): s for s in scene.shapes()}
    if objects is not None:
        want = [objects] if isinstance(objects, str) else list(objects)
        for o in want:
            if o not in by_id:
                raise ValueError(f"unknown object id {o!r} in {label}; shapes: {', '.join(by_id) or 'none'}")
            if by_id[o].is_emitter():
                raise ValueError(f"object {o!r} in {label} cannot be captured: it is an emitter")
        candidates = [by_id[o] for o in want]
    other = [s for s in candidates if not is_triangle_mesh(s) and analytic_kind(s) is None]
    if other:
        kinds = ", ".join(f"{s.id()!r} ({shape_kind(s)})" for s in other)
        raise ValueError(f"{label}: shape(s) {kinds} are neither triangle meshes nor an analytic sphere, rectangle, "
                         "disk or cylinder, so they have no uv chart to capture: give them as meshes (type=\"obj\" or "
                         "\"ply\") or leave them out with --objects")
    analytic = {}
    for s in candidates:
        if not is_triangle_mesh(s):
            v, f, uv, n = tessellate_analytic(s)
            analytic[s.id()] = make_mesh(s.id(), v, f, uv, n, s.bsdf())
    for s in candidates:
        name = s.id()
        if name in analytic:
            replaced[name] = s = analytic[name]
        v, f, uv, n = mesh_arrays(s)
        if len(f) == 0 or meshlib.surface_area(v, f) <= 1e-12 * max(meshlib.longest_side(v), 1e-30) ** 2:
            raise ValueError(f"object {name!r} in {label} has zero surface area; nothing to capture")
        if name in fixed:
            atlas[name] = fixed[name]
        else:
            why = meshlib.uv_problem(uv, f)
            if why is not None:
                nv, nf, nuv, nn, shape = meshlib.xatlas_unwrap(v, f, texels, n)
                replaced[name] = make_mesh(name, nv, nf, nuv, nn, s.bsdf())
                atlas[name] = shape
                unwrapped.append(name)
            else:
                atlas[name] = meshlib.atlas_shape_for(v, f, uv, texels)
        order.append(name)
    if replaced:  # rebuild: same objects, the unwrapped meshes swapped in
        d = {"type": "scene"}
        for i, sen in enumerate(scene.sensors()):
            d[f"sensor_{i}"] = sen
        for i, e in enumerate(scene.emitters()):
            if not (int(e.flags()) & int(mi.EmitterFlags.Surface)):  # area lights come with their shapes
                d[f"emitter_{i}"] = e
        for i, s in enumerate(scene.shapes()):
            d[s.id() or f"shape_{i}"] = replaced.get(s.id(), s)
        try:
            scene = mi.load_dict(d, optimize=False)
        except Exception as e:  # pragma: no cover - reusing loaded objects is expected to work
            raise RuntimeError(f"could not rebuild {label} with fresh atlases: {e}") from e
    meshes = {s.id(): s for s in scene.shapes() if s.id() in atlas}
    for name, (r, c) in atlas.items():
        if r < 1 or c < 1:
            raise ValueError(f"object {name!r}: atlas resolution {r}x{c} is empty")
    return Scene(scene, integrator, label, texels, order, atlas, meshes, unwrapped,
                 list(focus) or list(order), (0.0, 0.0, 1.0),
                 None if inside is None else (tuple(inside[0]), tuple(inside[1])))
