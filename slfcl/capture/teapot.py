"""The Utah teapot (Newell, 1975) from its 32 bicubic Bezier patches, tessellated patch by patch.

Each patch keeps its natural (s, t) parameterisation as its own UV chart; chart sizes follow the
patch's arc lengths so the texel density is uniform, and the charts are packed into one atlas
with a padding of ``PAD`` texels (more than 1.5 texels, so a bilinear lookup at a chart edge never
reaches a texel that belongs to another chart). Pure numpy: no Mitsuba needed.
"""
from __future__ import annotations

import json
from importlib import resources

import numpy as np

from .mesh import PAD  # texels of empty atlas around every chart


def load_patches() -> np.ndarray:
    """(32, 4, 4, 3) Bezier control points, z up."""
    data = json.loads(resources.files("slfcl.capture").joinpath("data/utah_teapot.json").read_text())
    v = np.asarray(data["vertices"], np.float64)
    p = np.asarray(data["patches"], np.int64)
    return v[p].reshape(-1, 4, 4, 3)


def _bernstein(t):
    t = np.asarray(t, np.float64)[..., None]
    k = np.arange(4)
    c = np.array([1, 3, 3, 1])
    return c * t ** k * (1 - t) ** (3 - k)


def _dbernstein(t):
    t = np.asarray(t, np.float64)
    return np.stack([-3 * (1 - t) ** 2, 3 * (1 - t) ** 2 - 6 * t * (1 - t), 6 * t * (1 - t) - 3 * t ** 2, 3 * t ** 2], -1)


def eval_patch(cp, s, t):
    """Point and partial derivatives of patch ``cp`` (4, 4, 3) at parameter grids s, t (same shape)."""
    bs, bt, ds, dt = _bernstein(s), _bernstein(t), _dbernstein(s), _dbernstein(t)
    p = np.einsum("...i,...j,ijk->...k", bs, bt, cp)
    ps = np.einsum("...i,...j,ijk->...k", ds, bt, cp)
    pt = np.einsum("...i,...j,ijk->...k", bs, dt, cp)
    return p, ps, pt


def _normal(cp, s, t, sign):
    # At the lid's and bottom's poles one partial vanishes: step inwards a little.
    s2 = np.clip(s, 1e-3, 1 - 1e-3)
    t2 = np.clip(t, 1e-3, 1 - 1e-3)
    _, ps, pt = eval_patch(cp, s2, t2)
    n = np.cross(ps, pt) * sign
    return n / np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-30)


def _orientation(patches) -> np.ndarray:
    """+1 or -1 per patch so that normals point away from the teapot's interior.

    Judged at the patch centre against the patch's own axis of curvature: the body, lid and
    bottom are surfaces of revolution about z, the spout and handle tubes curve around their
    own centre lines; comparing the normal with (centre - mean of the patch boundary) points
    outward for a convex-ish patch, which every teapot patch is along at least one direction.
    """
    signs = np.ones(len(patches))
    for k, cp in enumerate(patches):
        p, ps, pt = eval_patch(cp, np.array(0.5), np.array(0.5))
        n = np.cross(ps, pt)
        # Centroid of the whole closed part this patch belongs to (patches come in groups of 4
        # that go round one part: rim, body x2, handle, spout, lid x2, bottom).
        grp = patches[(k // 4) * 4:(k // 4) * 4 + 4].reshape(-1, 3)
        c = grp.mean(0)
        if k // 4 in (2, 3):  # handle, spout: tubes; their centre line lies in the y = 0 plane
            c = np.array([p[0], 0.0, p[2]])
        signs[k] = 1.0 if np.dot(n, p - c) >= 0 else -1.0
    return signs


def tessellate(density: float, grid: int = 10, scale: float = 1.0, offset=(0.0, 0.0, 0.0)):
    """Triangle mesh of the teapot with one packed UV chart per patch.

    density: texels per unit length (after ``scale``); grid: quads per patch side.
    Returns (vertices (V, 3), faces (F, 3) uint32, uv (V, 2), normals (V, 3), atlas_shape (rows, cols)).
    """
    if not density > 0:
        raise ValueError(f"texel density must be positive, got {density}")
    patches = load_patches() * scale + np.asarray(offset, np.float64)
    signs = _orientation(patches)
    g = np.linspace(0.0, 1.0, grid + 1)
    S, T = np.meshgrid(g, g, indexing="ij")  # s along rows of the control grid
    charts = []
    for k, cp in enumerate(patches):
        p, _, _ = eval_patch(cp, S, T)
        len_s = np.linalg.norm(np.diff(p, axis=0), axis=-1).sum(0).max()  # arc length along s
        len_t = np.linalg.norm(np.diff(p, axis=1), axis=-1).sum(1).max()
        # Chart: t along atlas columns (u), s along rows (v); at least 2 texels a side.
        w = max(2, int(np.ceil(len_t * density)))
        h = max(2, int(np.ceil(len_s * density)))
        charts.append((k, p, w, h))
    # Shelf packing, tallest first, into a roughly square atlas.
    total = sum((w + 2 * PAD) * (h + 2 * PAD) for _, _, w, h in charts)
    width = max(max(w for _, _, w, _ in charts) + 2 * PAD, int(np.ceil(np.sqrt(total) * 1.1)))
    order = sorted(range(len(charts)), key=lambda i: -charts[i][3])
    x = y = shelf = 0
    place = {}
    for i in order:
        _, _, w, h = charts[i]
        if x + w + 2 * PAD > width:
            x, y, shelf = 0, y + shelf, 0
        place[i] = (x + PAD, y + PAD)
        x += w + 2 * PAD
        shelf = max(shelf, h + 2 * PAD)
    rows, cols = y + shelf, width
    verts, uvs, norms, faces = [], [], [], []
    base = 0
    for i, (k, p, w, h) in enumerate(charts):
        x0, y0 = place[i]
        u = (x0 + T * w) / cols
        v = (y0 + S * h) / rows
        n = _normal(patches[k], S, T, signs[k])
        idx = np.arange((grid + 1) ** 2).reshape(grid + 1, grid + 1) + base
        a, b, c, d = idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]
        # Winding so that the geometric normal agrees with the outward shading normal.
        tri = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
        if signs[k] < 0:
            tri = tri[:, [0, 2, 1]]
        verts.append(p.reshape(-1, 3))
        uvs.append(np.stack([u, v], -1).reshape(-1, 2))
        norms.append(n.reshape(-1, 3))
        faces.append(tri)
        base += (grid + 1) ** 2
    V = np.concatenate(verts)
    F = np.concatenate(faces)
    # Drop triangles that collapse at the poles (zero area).
    e = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    F = F[np.linalg.norm(e, axis=1) > 1e-12 * max(1.0, scale) ** 2]
    return (V.astype(np.float32), F.astype(np.uint32), np.concatenate(uvs).astype(np.float32),
            np.concatenate(norms).astype(np.float32), (int(rows), int(cols)))
