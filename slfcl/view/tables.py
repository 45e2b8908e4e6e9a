"""The GPU tables of a scene: what the page's fragment shader reads, transcoded from the
Renderer's own shading tables (:func:`slfcl.render.scene_tables`, one codec's
``shading_tables``), so the browser shades exactly what ``slfcl render`` shades.

Each table is a flat little-endian array of int32 or float32 values with 1, 2 or 4 components per
element (the page uploads it as an R32F / RG32F / RGBA32F / R32I / RGBA32I texture, TEXW elements a
row, and fetches element i at (i % TEXW, i / TEXW)). Laid out so that a shader reads what it
needs at once (one texture fetch costs about as much as the arithmetic around it):

  objects   int32 x4   per object: atlas rows, cols, first atlas entry, 0
  atlas     int32 x1   the concatenated atlas images: a texel's record, -1 off the charts
  EOB       records int32 x4 (exemplar, first coefficient, count, 0); coefs float32 x4 (values of up
            to three channels, then the direction index r * M2 + c as an exact float: the kernel's
            packed r | c << 16 bits would be a denormal float, which a GPU may flush); U float32 x2
            (n_exemplars, M1 columns r, M1 + 1 cells i = -1 .. M1 - 1): (U[clamp(i), r],
            U[clamp(i + 1), r]), the two rows a pixel interpolates between, in one fetch; V likewise
            with M2; transfer float32 x4 per object (1/g, e^g, e, g); with files coded in blocks
            (the shader's SEGMENTS) records int32 x4 (first segment, segments, largest count, 0) and
            segments int32 x4 (exemplar, first coefficient, count, weight as float bits)
  raw       radiance float32 x4 (n_texels, M1, M2): a cell's channels (a fourth lane of 0)
  CPCA      records int32 x4 (cluster, first weight, q, first component); weights float32 x1;
            means and comps float32 x4 ((rows, M1, M2): a cell's channels, a fourth lane of 0)
"""
from __future__ import annotations

import numpy as np

from .. import render

# The codecs the page shades, by the shader file that holds their GLSL (beside this module).
GLSL = {"eob": "eob.glsl", "raw": "raw.glsl", "cpca": "cpca.glsl"}


def _components(a: np.ndarray) -> int:
    return a.shape[-1] if a.ndim >= 2 and a.shape[-1] in (2, 4) else 1


def row_pairs(B: np.ndarray) -> np.ndarray:
    """(n, M, M) bases -> (n, M, M + 1, 2): for column r and cell i = -1 .. M - 1 the values of
    rows clamp(i) and clamp(i + 1), the two a pixel between cells i and i + 1 interpolates."""
    n, m, _ = B.shape
    i = np.arange(-1, m)
    lo, hi = np.clip(i, 0, m - 1), np.clip(i + 1, 0, m - 1)
    Bt = np.asarray(B, np.float32).transpose(0, 2, 1)         # (n, column r, row)
    return np.ascontiguousarray(np.stack([Bt[:, :, lo], Bt[:, :, hi]], axis=-1))


def cell_channels(a: np.ndarray, nc: int) -> np.ndarray:
    """(rows, ..., cells * nc) with a cell's channels together -> (rows, cells, 4), lane 4 zero."""
    a = np.asarray(a, np.float32).reshape(len(a), -1, nc)
    out = np.zeros((*a.shape[:2], 4), np.float32)
    out[..., :nc] = a
    return out


def scene_tables(objects: dict) -> tuple[dict, dict]:
    """(description, {table name: array}) of the scene ``objects`` ({name: .slfc bytes or a
    SurfaceLightField}, one codec), as :class:`slfcl.render.Renderer` builds its tables."""
    if not objects:
        raise ValueError("the viewer needs at least one object")
    scene = render.scene_tables(objects)
    names, codec, tables = scene.names, scene.codec_id, scene.tables
    if codec not in GLSL:
        raise ValueError(f"the viewer has no shader for codec {codec!r} (it shades {', '.join(sorted(GLSL))})")
    obj_rows, atlas, (m1, m2, nc) = scene.objects, scene.atlas, scene.shape
    if nc not in (1, 3):
        raise ValueError(f"the viewer shades 1 or 3 channels, the objects have {nc}")
    out = {"objects": np.ascontiguousarray(obj_rows, np.int32), "atlas": np.ascontiguousarray(atlas, np.int32)}
    if codec == "eob":
        coefs = np.array(tables["coefs"], np.float32)
        rc = coefs[:, 3].view(np.uint32).astype(np.int64)
        coefs[:, 3] = ((rc & 0xFFFF) * m2 + (rc >> 16)).astype(np.float32)
        out.update(records=tables["records"], coefs=coefs, U=row_pairs(tables["U"]), V=row_pairs(tables["V"]),
                   transfer=tables["transfer"])
        if "segments" in tables:      # files coded in blocks (slfcl.eob.codec.EOBSegments)
            out["segments"] = tables["segments"]
    elif codec == "raw":           # the Renderer's channel planes (n, C, M1, M2) -> a cell's channels
        out["radiance"] = cell_channels(np.asarray(tables["radiance"]).transpose(0, 2, 3, 1), nc)
    else:
        out.update(records=tables["records"], weights=tables["weights"],
                   means=cell_channels(tables["means"], nc), comps=cell_channels(tables["comps"], nc))
    out = {k: np.ascontiguousarray(v, np.int32 if np.issubdtype(np.asarray(v).dtype, np.integer) else np.float32)
           for k, v in out.items()}
    desc = {"codec": codec, "names": names, "m1": int(m1), "m2": int(m2), "nc": int(nc), "bound": scene.bound,
            "glsl": GLSL[codec], "defines": {k: int(v) for k, v in scene.shader.defines.items()},
            "tables": {k: {"dtype": "int32" if a.dtype == np.int32 else "float32", "components": _components(a),
                           "count": int(a.size // _components(a))} for k, a in out.items()}}
    return desc, out
