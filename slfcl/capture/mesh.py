"""UV atlases for capture: checks a mesh's own UVs, makes a fresh xatlas atlas where needed,
and sizes the atlas from the texel setting. Pure numpy + xatlas (no Mitsuba).

uv convention (the one place it is defined; capture and G-buffer both use it): texel (row, col)
of an atlas of shape (rows, cols) covers uv in [col/cols, (col+1)/cols) x [row/rows, (row+1)/rows)
and is centred at uv = ((col + 0.5) / cols, (row + 0.5) / rows): u runs along columns, v along
rows (downwards in the atlas image). uv here is Mitsuba's ``si.uv`` as stored in the mesh, which
for OBJ files is already 1 - v of the file (Mitsuba flips on load), so the atlas image shows like
the OBJ's texture image. Nothing else is flipped anywhere.
"""
from __future__ import annotations

import numpy as np

PAD = 2  # texels between charts: > 1.5 so bilinear lookups never reach another chart


def uv_to_texel(uv, atlas_shape):
    """(..., 2) uv -> (..., 2) int (row, col) of the texel containing it (clamped to the atlas)."""
    rows, cols = atlas_shape
    uv = np.asarray(uv, np.float64)
    col = np.clip(np.floor(uv[..., 0] * cols), 0, cols - 1).astype(np.int64)
    row = np.clip(np.floor(uv[..., 1] * rows), 0, rows - 1).astype(np.int64)
    return np.stack([row, col], axis=-1)


def texel_centre_uv(texels, atlas_shape):
    """(..., 2) (row, col) -> (..., 2) uv of the texel centres."""
    rows, cols = atlas_shape
    t = np.asarray(texels, np.float64)
    return np.stack([(t[..., 1] + 0.5) / cols, (t[..., 0] + 0.5) / rows], axis=-1)


def surface_area(v, f) -> float:
    v = np.asarray(v, np.float64)
    return float(0.5 * np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1).sum())


def longest_side(v) -> float:
    v = np.asarray(v, np.float64)
    return float((v.max(0) - v.min(0)).max())


def uv_problem(uv, f, grid: int = 256) -> str | None:
    """Why a mesh's UVs cannot serve as an atlas (None when they can): missing, outside [0, 1],
    degenerate or overlapping (checked on a grid of sample points: a point strictly inside two
    triangles means overlap, e.g. mirrored or tiled UVs)."""
    if uv is None or len(uv) == 0:
        return "has no UVs"
    uv = np.asarray(uv, np.float64)
    if not np.all(np.isfinite(uv)):
        return "has non-finite UVs"
    if uv.min() < -1e-6 or uv.max() > 1 + 1e-6:
        return "has UVs outside [0, 1]"
    t = uv[f]
    area2 = (t[:, 1, 0] - t[:, 0, 0]) * (t[:, 2, 1] - t[:, 0, 1]) - (t[:, 2, 0] - t[:, 0, 0]) * (t[:, 1, 1] - t[:, 0, 1])
    if np.abs(area2).sum() < 1e-12:
        return "has degenerate (zero-area) UVs"
    cover = np.zeros((grid, grid), np.int32)
    p = t * grid - 0.5  # sample points at integer positions (cell centres)
    lo = np.clip(np.ceil(p.min(1)), 0, grid - 1).astype(int)
    hi = np.clip(np.floor(p.max(1)), 0, grid - 1).astype(int)
    for k in np.flatnonzero((np.abs(area2) > 0) & np.all(hi >= lo, axis=1)):
        xs = np.arange(lo[k, 0], hi[k, 0] + 1)
        ys = np.arange(lo[k, 1], hi[k, 1] + 1)
        X, Y = np.meshgrid(xs, ys, indexing="ij")
        a, b, c = p[k]
        d = (b[0] - a[0]) * (c[1] - a[1]) - (c[0] - a[0]) * (b[1] - a[1])
        w1 = ((X - a[0]) * (c[1] - a[1]) - (c[0] - a[0]) * (Y - a[1])) / d
        w2 = ((b[0] - a[0]) * (Y - a[1]) - (X - a[0]) * (b[1] - a[1])) / d
        inside = (w1 > 1e-6) & (w2 > 1e-6) & (1 - w1 - w2 > 1e-6)
        cover[X[inside], Y[inside]] += 1
    if (cover > 1).any():
        return "has overlapping UVs"
    return None


def atlas_shape_for(v, f, uv, texels) -> tuple[int, int]:
    """Atlas (rows, cols) for a mesh with usable UVs: a fixed (rows, cols), or ``texels`` texels
    along the longest side, split between u and v by the mesh's mean stretch along each."""
    if isinstance(texels, (tuple, list)):
        return int(texels[0]), int(texels[1])
    density = float(texels) / longest_side(v)
    v = np.asarray(v, np.float64)
    uv = np.asarray(uv, np.float64)
    e1, e2 = v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]
    d1, d2 = uv[f[:, 1]] - uv[f[:, 0]], uv[f[:, 2]] - uv[f[:, 0]]
    det = d1[:, 0] * d2[:, 1] - d2[:, 0] * d1[:, 1]
    ok = np.abs(det) > 1e-20
    inv = 1.0 / det[ok]
    dpdu = (d2[ok, 1, None] * e1[ok] - d1[ok, 1, None] * e2[ok]) * inv[:, None]
    dpdv = (-d2[ok, 0, None] * e1[ok] + d1[ok, 0, None] * e2[ok]) * inv[:, None]
    w = np.abs(det[ok])  # uv area weights
    su = np.sum(np.linalg.norm(dpdu, axis=1) * w) / w.sum()
    sv = np.sum(np.linalg.norm(dpdv, axis=1) * w) / w.sum()
    return max(1, int(round(sv * density))), max(1, int(round(su * density)))


def xatlas_unwrap(v, f, texels, normals=None):
    """Fresh atlas with xatlas. Returns (vertices, faces, uv, normals or None, (rows, cols))."""
    try:
        import xatlas
    except ImportError as e:
        raise RuntimeError("a mesh without usable UVs needs xatlas: pip install slfcl[capture]") from e
    v = np.ascontiguousarray(v, np.float32)
    f = np.ascontiguousarray(f, np.uint32)
    atlas = xatlas.Atlas()
    if normals is not None:
        atlas.add_mesh(v, f, np.ascontiguousarray(normals, np.float32))
    else:
        atlas.add_mesh(v, f)
    po = xatlas.PackOptions()
    po.padding = PAD
    po.bilinear = True
    if isinstance(texels, (tuple, list)):
        po.resolution = int(min(texels))
    else:
        po.texels_per_unit = float(texels) / longest_side(v)
    atlas.generate(xatlas.ChartOptions(), po)
    vmap, faces, uv = atlas[0]
    w, h = atlas.width, atlas.height
    if isinstance(texels, (tuple, list)):
        rows, cols = int(texels[0]), int(texels[1])
        uv = uv * np.array([w / cols, h / rows])  # keep xatlas texels = our texels
    else:
        rows, cols = h, w
    return (v[vmap], faces.astype(np.uint32), uv.astype(np.float32),
            None if normals is None else np.asarray(normals, np.float32)[vmap], (int(rows), int(cols)))
