"""The viewer's geometry: every mesh of a scene as glTF 2.0 binary (.glb, written by trimesh),
with the capture's UVs and what the page needs to rebuild each point's shading frame exactly as
the capture and the G-buffer take it (Mitsuba's ``si.sh_frame``).

Per mesh (world space; vertices not shared between triangles, since a frame's dp/du is constant
per triangle):
  POSITION     the vertices
  NORMAL       the mesh's vertex normals, or the face normal where it has none (Mitsuba's
               shading normal either way: the normalised interpolated normal)
  TEXCOORD_0   (u, 1 - v) of the capture's uv (glTF counts v from the image's top; the page
               flips it back): texel (row, col) is centred at uv ((col + .5) / cols, (row + .5) / rows)
  _DPDU        the triangle's dp/du, unit length (Mitsuba's: from the positions and the uvs; an
               orthonormal basis vector of the face normal where the uvs are degenerate). The frame
               is s = normalise(dpdu - n (n . dpdu)), t = n x s, as Mitsuba's initialize_sh_frame
a mesh's name is its object's; meshes without a light field (the light, occluders) come too, so
the page hides what the G-buffer's rays would not see.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np


def coordinate_system(n: np.ndarray) -> np.ndarray:
    """(..., 3) unit n -> (..., 3) the first vector of Mitsuba's coordinate_system(n) (Duff et al.)."""
    sign = np.where(n[..., 2] >= 0, 1.0, -1.0)
    a = -1.0 / (sign + n[..., 2])
    b = n[..., 0] * n[..., 1] * a
    return np.stack([1.0 + sign * n[..., 0] ** 2 * a, sign * b, -sign * n[..., 0]], axis=-1)


def triangle_frames(v, f, uv, n=None) -> dict:
    """Un-indexed arrays of one mesh ((3 F, k) each): position, normal, uv and dp/du, as the module
    docstring says."""
    v = np.asarray(v, np.float64)
    f = np.asarray(f, np.int64)
    if f.ndim != 2 or f.shape[1] != 3 or len(f) == 0:
        raise ValueError(f"a mesh needs (F, 3) triangles, got {f.shape}")
    p = v[f]                                             # (F, 3, 3)
    e1, e2 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
    fn = np.cross(e1, e2)
    ln = np.linalg.norm(fn, axis=1, keepdims=True)
    fn = np.divide(fn, ln, out=np.tile([0.0, 0.0, 1.0], (len(f), 1)), where=ln > 0)
    if uv is None:
        t = np.zeros((len(f), 3, 2))
    else:
        t = np.asarray(uv, np.float64)[f]
    d1, d2 = t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]
    det = d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]
    ok = det != 0
    inv = np.divide(1.0, det, out=np.zeros_like(det), where=ok)
    dpdu = (d2[:, 1, None] * e1 - d1[:, 1, None] * e2) * inv[:, None]
    dpdu = np.where(ok[:, None], dpdu, coordinate_system(fn))
    ld = np.linalg.norm(dpdu, axis=1, keepdims=True)
    dpdu = np.divide(dpdu, ld, out=coordinate_system(fn), where=ld > 0)
    normals = np.repeat(fn[:, None], 3, axis=1) if n is None else np.asarray(n, np.float64)[f]
    return {"position": p.reshape(-1, 3), "normal": normals.reshape(-1, 3), "uv": t.reshape(-1, 2),
            "dpdu": np.repeat(dpdu[:, None], 3, axis=1).reshape(-1, 3)}


def glb_bytes(meshes: dict) -> bytes:
    """{object name: (vertices, faces, uv or None, normals or None)} -> the .glb's bytes."""
    import trimesh
    from trimesh.visual.texture import TextureVisuals
    scene = trimesh.Scene()
    for name, (v, f, uv, n) in meshes.items():
        a = triangle_frames(v, f, uv, n)
        count = len(a["position"])
        m = trimesh.Trimesh(vertices=a["position"], faces=np.arange(count).reshape(-1, 3),
                            vertex_normals=a["normal"], process=False, validate=False)
        m.visual = TextureVisuals(uv=a["uv"])
        m.vertex_attributes["_DPDU"] = a["dpdu"].astype(np.float32)
        m.metadata["slfcl_object"] = str(name)
        scene.add_geometry(m, geom_name=str(name), node_name=str(name))
    return trimesh.exchange.gltf.export_glb(scene, include_normals=True)


def scene_meshes(scene) -> dict:
    """{shape id: (vertices, faces, uv or None, normals or None)} of every triangle mesh of a
    loaded :class:`slfcl.capture.Scene` (its captured objects with the atlases they were captured
    on), in world space."""
    from ..capture.scenes import mesh_arrays
    out = {}
    for k, s in enumerate(scene.mi_scene.shapes()):
        if not s.is_mesh():
            continue
        name = s.id() or f"shape_{k}"
        out[name] = mesh_arrays(scene.shapes.get(name, s))
    return out


def check_uvs(meshes: dict, names, source) -> None:
    """Every object with a light field needs its mesh's UVs (the atlas it was captured on)."""
    for name in names:
        if name not in meshes:
            raise ValueError(f"{source} has no mesh {name!r} (its meshes: {', '.join(meshes) or 'none'})")
        if meshes[name][2] is None:
            raise ValueError(f"{source}: mesh {name!r} has no UVs: the viewer maps its light field by the "
                             "UV atlas it was captured on")


def mesh_file_scene(path):
    """A plain mesh file (.obj, .ply) as a one-shape Mitsuba scene dict, loaded as the capture would
    load it (Mitsuba's own uv convention), the shape named after the file."""
    path = Path(path)
    kind = {".obj": "obj", ".ply": "ply"}.get(path.suffix.lower())
    if kind is None:
        raise ValueError(f"{path}: a mesh file is .obj or .ply (or give a Mitsuba XML scene)")
    if not path.is_file():
        raise ValueError(f"mesh file {path} does not exist")
    return {"type": "scene", path.stem: {"type": kind, "filename": str(path.resolve())}}
