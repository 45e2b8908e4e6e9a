"""The GPU tables of a scene: what the page's fragment shader reads, transcoded from the
Renderer's own shading tables (:func:`slfcl.render.shading_tables`, one codec's
``shading_tables``), so the browser shades exactly what ``slfcl render`` shades.

Each table is a flat little-endian array of int32 or float32 values with 1 or 4 components per
element (the page uploads it as an R32F / RGBA32F / R32I / RGBA32I texture, TEXW elements a row,
and fetches element i at (i % TEXW, i / TEXW)):

  objects   int32 x4   per object: atlas rows, cols, first atlas entry, 0
  atlas     int32 x1   the concatenated atlas images: a texel's record, -1 off the charts
  EOB       records int32 x4 (exemplar, first coefficient, count, 0); coefs float32 x4 (values of up
            to three channels, then the direction index r * M2 + c as an exact float: the kernel's
            packed r | c << 16 bits would be a denormal float, which a GPU may flush); U, V float32
            x1 (n_exemplars, M, M); transfer float32 x4 per object (1/g, e^g, e, g)
  raw       radiance float32 x1 (n_texels, C, M1, M2)
  CPCA      records int32 x4 (cluster, first weight, q, first component); weights, means, comps
            float32 x1 (means and comps (rows, M1 * M2 * C), a cell's channels together)
"""
from __future__ import annotations

import numpy as np

from .. import render
from ..codecs import Shader

# The codecs the page shades, by the shader file that holds their GLSL (beside this module).
GLSL = {"eob": "eob.glsl", "raw": "raw.glsl", "cpca": "cpca.glsl"}


def _components(a: np.ndarray) -> int:
    return 4 if a.ndim == 2 and a.shape[1] == 4 else 1


def scene_tables(objects: dict) -> tuple[dict, dict]:
    """(description, {table name: array}) of the scene ``objects`` ({name: .slfc bytes or a
    SurfaceLightField}, one codec), as :class:`slfcl.render.Renderer` builds its tables."""
    if not objects:
        raise ValueError("the viewer needs at least one object")
    names = list(objects)
    classes, parts = zip(*(render.shading_tables(k, v) for k, v in objects.items()))
    ids = sorted({c.codec_id for c in classes})
    if len(ids) != 1:
        raise ValueError(f"one file, one codec: its objects hold {', '.join(ids)}")
    codec = ids[0]
    if codec not in GLSL:
        raise ValueError(f"the viewer has no shader for codec {codec!r} (it shades {', '.join(sorted(GLSL))})")
    shader: Shader = classes[0].shader
    obj_rows, atlas, (m1, m2, nc) = render.scene_geometry(names, [t["geometry"] for t in parts])
    tables = render.concatenate_tables(shader, list(parts))
    if nc not in (1, 3):
        raise ValueError(f"the viewer shades 1 or 3 channels, the objects have {nc}")
    out = {"objects": np.ascontiguousarray(obj_rows, np.int32), "atlas": np.ascontiguousarray(atlas, np.int32)}
    if codec == "eob":
        coefs = np.array(tables["coefs"], np.float32)
        rc = coefs[:, 3].view(np.uint32).astype(np.int64)
        coefs[:, 3] = ((rc & 0xFFFF) * m2 + (rc >> 16)).astype(np.float32)
        out.update(records=tables["records"], coefs=coefs, U=tables["U"], V=tables["V"],
                   transfer=tables["transfer"])
    elif codec == "raw":
        out["radiance"] = tables["radiance"]
    else:
        out.update(records=tables["records"], weights=tables["weights"], means=tables["means"],
                   comps=tables["comps"])
    out = {k: np.ascontiguousarray(v, np.int32 if np.issubdtype(np.asarray(v).dtype, np.integer) else np.float32)
           for k, v in out.items()}
    bound = 0
    if shader.bound:
        rec = out["records"]
        bound = max(int(rec[:, 2].max()) if len(rec) else 0, 1)
    desc = {"codec": codec, "names": names, "m1": int(m1), "m2": int(m2), "nc": int(nc), "bound": bound,
            "glsl": GLSL[codec],
            "tables": {k: {"dtype": "int32" if a.dtype == np.int32 else "float32", "components": _components(a),
                           "count": int(a.size // _components(a))} for k, a in out.items()}}
    return desc, out
