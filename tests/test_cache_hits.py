"""The EOB cell cache's hit rate (slfcl.render, eob_cells.cl): its windows are those the
footprint of the sampled pixels implies, widened by the margin, and every pixel whose cells fall
outside its texels' windows, and only those, falls back. The image is exact either way (the
fallback), so only these counts can tell a wrong window from a right one.

The windows are recomputed here from the float64 twins of the footprint and the direction cells
(slfcl.reference): per texel, the least and largest cell rows and columns over the sampled pixels
(every stride-th pixel of every stride-th row) that see it, widened by the margin and clipped to
the HRDF's cells."""
import numpy as np
import pytest

from slfcl import reference
from slfcl.render import Renderer
from test_lod import encoded, smooth_gbuffer
from slfcl.synthetic import glossy_slf


@pytest.fixture(scope="module")
def files():
    objs = {"big": glossy_slf(13, 17, 7, 9, seed=3, invalid_fraction=0.25),
            "small": glossy_slf(5, 3, 7, 9, seed=4, invalid_fraction=0.1)}
    return encoded(objs, 1 / 3)


def expected(r, gb, stride, margin):
    """(cells cached, texels cached, pixels that fall back) the footprint implies."""
    h, w = gb.shape
    obj, uv, d = r.pixel_arrays(gb)
    tex, wt = reference.footprint(r.objects, r.atlas, obj, uv)
    (i0, i1, j0, j1), _, _ = reference.direction_cells(d, r.m1, r.m2)
    nt = len(r.tables["records"])
    ys, xs = np.meshgrid(np.arange(0, h, stride), np.arange(0, w, stride), indexing="ij")
    samp = (ys * w + xs).ravel()
    lo_i, hi_i = np.full(nt, r.m1), np.full(nt, -1)
    lo_j, hi_j = np.full(nt, r.m2), np.full(nt, -1)
    for k in range(4):
        t = tex[samp, k]
        ok = t >= 0
        np.minimum.at(lo_i, t[ok], i0[samp][ok])
        np.maximum.at(hi_i, t[ok], i1[samp][ok])
        np.minimum.at(lo_j, t[ok], j0[samp][ok])
        np.maximum.at(hi_j, t[ok], j1[samp][ok])
    live = hi_i >= lo_i
    lo_i, lo_j = np.maximum(lo_i - margin, 0), np.maximum(lo_j - margin, 0)
    hi_i, hi_j = np.minimum(hi_i + margin, r.m1 - 1), np.minimum(hi_j + margin, r.m2 - 1)
    cells = int(np.sum(((hi_i - lo_i + 1) * (hi_j - lo_j + 1))[live]))
    miss = np.zeros(h * w, bool)
    for k in range(4):
        t = tex[:, k]
        on = t >= 0
        tt = np.where(on, t, 0)
        hit = live[tt] & (i0 >= lo_i[tt]) & (i1 <= hi_i[tt]) & (j0 >= lo_j[tt]) & (j1 <= hi_j[tt])
        miss |= on & ~hit
    return cells, int(live.sum()), int(miss.sum())


@pytest.mark.parametrize("stride,margin", [(4, 1), (3, 0), (8, 0), (1, 0)])
def test_cache_windows_and_fallbacks_are_what_the_footprint_implies(runtime, rng, files, stride, margin):
    gb = smooth_gbuffer(rng, 61, 83, list(files))
    r = Renderer(files, device=runtime, need_stride=stride, margin=margin)
    r.render(gb)
    cells, texels, missed = expected(r, gb, stride, margin)
    st = r.cache_stats
    fg = int((gb.object_index >= 0).sum())
    # Exact: the float32 kernels and the float64 twins put every pixel of these views in the same
    # texels and cells (measured over 12 views x 4 settings).
    assert (st["cells"], st["texels"], st["missed_pixels"]) == (cells, texels, missed), (st, cells, texels, missed)
    if stride == 1:
        assert missed == 0                            # every pixel's cells were gathered
    if stride == 8:
        assert missed > 0 and texels < len(r.tables["records"])   # texels no sample saw: the fallback's case
    if (stride, margin) == (4, 1):
        # The defaults: a smooth view is shaded almost wholly from the cache.
        d = Renderer(files, device=runtime)
        assert (d.need_stride, d.margin) == (4, 1)
        assert missed <= 0.02 * fg, (st, fg)
