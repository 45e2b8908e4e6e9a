"""shade.cl against its float64 twins, seams, and the whole chain against a path-traced frame."""
import numpy as np
import pytest

import slfcl
from slfcl import container, io
from slfcl.gbuffer import GBuffer
from slfcl.metrics import psnr_db, tonemap
from slfcl.render import Renderer
from slfcl.scene import decode_scene, pack_scene, unpack_scene
from slfcl.synthetic import glossy_slf
from test_lod import smooth_gbuffer


def rel(a, b):
    return np.linalg.norm(np.asarray(a, np.float64) - b) / max(np.linalg.norm(b), 1e-300)


@pytest.fixture(scope="module")
def scene_objects():
    a = glossy_slf(13, 17, 7, 9, seed=1, invalid_fraction=0.25)
    b = glossy_slf(5, 3, 7, 9, seed=2, invalid_fraction=0.1)
    b.name = "small"
    return {"big": a, "small": b}


@pytest.mark.parametrize("h,w,gamma", [(37, 53, 0.5), (1, 1, 0.5), (61, 7, 0.5), (37, 53, 1.0), (29, 31, 0.3)])
def test_shade_eob_and_raw_match_twins(runtime, rng, scene_objects, h, w, random_gbuffer, gamma):
    codec = slfcl.EOBCodec(n_clusters=3, n_exemplars=3, train_sparsity=5, max_iter=3, gamma=gamma)
    enc = {k: codec.encode(v, progress=False) for k, v in scene_objects.items()}
    gb = random_gbuffer(rng, h, w, list(scene_objects))
    for objs in (enc, scene_objects):
        r = Renderer(objs, device=runtime)
        img = r.render(gb)
        ref = r.reference(gb)
        assert img.shape == (h, w, 3) and np.all(np.isfinite(img))
        assert np.all(img[gb.object_index < 0] == 0)
        # Relative to the twin; where the twin is all zero (a 1x1 view of background) the image must be too.
        assert np.linalg.norm(img - ref) <= 1e-5 * np.linalg.norm(ref), rel(img, ref)
        # a frame of background alone launches nothing (the passes run over the object pixels)
        assert (r.timing["kernel_ms"] > 0) == bool(np.any(gb.object_index >= 0))
        assert r.timing["wall_ms"] >= r.timing["kernel_ms"]


@pytest.mark.parametrize("gamma", [1.0, 0.5])
def test_eob_shading_is_bilinear_of_the_decoded_hrdf(runtime, rng, scene_objects, random_gbuffer, gamma):
    """Linear files: separable interpolation of U and V rows equals bilinear interpolation of the
    decoded HRDF. With a transfer (gamma < 1) each direction cell's coded value is taken back
    before interpolating, which equals it too (the decoder takes every cell back the same way)."""
    codec = slfcl.EOBCodec(n_clusters=2, n_exemplars=2, train_sparsity=4, max_iter=2, gamma=gamma)
    enc = {k: codec.encode(v, progress=False) for k, v in scene_objects.items()}
    dec = {k: slfcl.decode(v) for k, v in enc.items()}
    gb = random_gbuffer(rng, 29, 31, list(scene_objects))
    a = Renderer(enc, device=runtime).render(gb)
    b = Renderer(dec, device=runtime).render(gb)
    assert np.any(a > 0)
    assert rel(a, b) <= 1e-5, rel(a, b)


def test_direction_lookup_hits_cell_centres(runtime):
    """At a cell centre's direction the shader returns that cell's value exactly."""
    from slfcl.hemisphere import directions
    slf = glossy_slf(1, 1, 6, 5, black_fraction=0)
    d = directions(6, 5).reshape(1, -1, 3)
    gb = GBuffer(np.zeros((1, 30), int), np.full((1, 30, 2), 0.5), d, ["synthetic"])
    img = Renderer({"synthetic": slf}, device=runtime).render(gb)
    assert rel(img[0], slf.radiance[0].reshape(30, 3)) <= 2e-5


def test_no_bleeding_at_chart_edges(runtime):
    """Walking uv from a chart's interior to its edge (beyond lie off-chart texels), and from the
    edge of the next chart inwards: no darkening, no step larger than the neighbouring texels' own
    difference, the edge texel's value held up to the chart's border."""
    rows, cols, m = 4, 12, 4
    n = rows * cols
    col = np.arange(n) % cols
    mask = (col != 5) & (col != 6)                       # two charts, a gap of two texels
    base = glossy_slf(1, 1, m, m, black_fraction=0).radiance[0]
    radiance = np.zeros((n, m, m, 3), np.float32)
    radiance[mask] = base * (1.0 + 0.05 * col[mask])[:, None, None, None]
    slf = slfcl.SurfaceLightField(radiance, atlas_shape=(rows, cols), mask=mask)
    view = [0.3, 0.2, 0.93]
    r = Renderer({"o": slf}, device=runtime)

    def along(tx):
        uv = np.stack([(np.asarray(tx) + 0.5) / cols, np.full(len(tx), 1.5 / rows)], axis=-1)[None]
        return r.render(GBuffer(np.zeros((1, len(tx)), int), uv, np.tile(view, (1, len(tx), 1)), ["o"]))[0].sum(axis=1)
    centres = along(np.arange(cols, dtype=float))
    for lo, hi, edge in ((0.0, 4.5, 4), (6.5, 11.0, 7)):
        line = along(np.linspace(lo, hi, 1001))
        chart = centres[(np.arange(cols) >= np.floor(lo + 0.5)) & (np.arange(cols) <= np.ceil(hi - 0.5))]
        assert np.max(np.abs(np.diff(line))) <= np.max(np.abs(np.diff(chart))) * 1.0001
        assert line.min() >= 0.9999 * chart.min()
        near_edge = line[:50] if edge == 7 else line[-50:]
        assert np.allclose(near_edge, centres[edge], rtol=1e-6)


def test_scene_file_round_trip_and_errors(runtime, scene_objects):
    codec = slfcl.EOBCodec(n_clusters=2, n_exemplars=2, train_sparsity=4, max_iter=2)
    parts = {k: codec.encode(v, progress=False) for k, v in scene_objects.items()}
    data = pack_scene(parts)
    assert unpack_scene(data) == parts
    dec = decode_scene(data)
    assert list(dec) == ["big", "small"] and dec["small"].radiance.shape == scene_objects["small"].radiance.shape
    assert list(unpack_scene(parts["big"])) == ["synthetic"]      # a plain file is a scene of one
    with pytest.raises(slfcl.FormatError):
        unpack_scene(data[:-9])
    with pytest.raises(ValueError, match="unique"):
        pack_scene({"": b"x"})


def test_renderer_rejects_mixed_shapes(runtime):
    with pytest.raises(ValueError, match="one scene, one shape"):
        Renderer({"a": glossy_slf(2, 2, 4, 4), "b": glossy_slf(2, 2, 4, 5)}, device=runtime)
    with pytest.raises(ValueError, match="not both"):
        Renderer({"a": glossy_slf(2, 2, 4, 4), "b": b"x"}, device=runtime)


def test_forged_codes_are_refused_by_the_decoder_and_the_renderer_alike(runtime, scene_objects):
    """Forged content in a valid container: what slfcl.decode refuses, the renderer refuses too
    (FormatError, before anything is shaded) -- never inf or NaN pixels."""
    from slfcl.eob.quant import step_exponent_max
    data = slfcl.EOBCodec(n_clusters=2, n_exemplars=2, train_sparsity=4, max_iter=2,   # float bases: forged below
                          basis_dtype="float16", gamma=1.0).encode(scene_objects["small"], progress=False)
    header, sec = container.unpack(data)
    live = int(np.argmax(sec["count"] > 0))
    first = int(np.sum(sec["count"][:live]))

    def forged(head=None, **changes):
        return container.pack(head or header, {**sec, **changes})
    gb = GBuffer(np.zeros((3, 4), int), np.random.default_rng(0).random((3, 4, 2)),
                 np.tile([0.3, 0.1, 0.95], (3, 4, 1)), ["o"])
    # A step exponent shifted by 2^10 (47 -> 1071 in the file the forged fuzzing found): |q| 2^(e/8)
    # is beyond float32; one step past the largest allowed exponent, whatever the values.
    big = sec["step"].copy()
    big[live] += 1024
    edge = sec["step"].copy()
    edge[live] = step_exponent_max(3) + 1
    huge = {k: sec[k].astype(np.float32) * 1e20 for k in ("U", "V")}      # finite: orthonormal x 1e20
    cases = [(forged(step=big), "step"), (forged(step=edge), "step"), (forged(**huge), "finite|float32"),
             (forged(dict(header, mapping="octahedral")), "mapping")]
    for bad, what in cases:
        with pytest.raises(slfcl.FormatError, match=what):
            slfcl.decode(bad)
        with pytest.raises(slfcl.FormatError, match=what):
            Renderer({"o": bad}, device=runtime)
    # The largest allowed exponent itself, with values that fit: decoded and shaded, finite.
    edge[live] = step_exponent_max(3)
    val = np.zeros_like(sec["coef_val"])
    val[first, 0] = 1
    ok = forged(step=edge, coef_val=val)
    assert np.all(np.isfinite(slfcl.decode(ok).radiance))
    img = Renderer({"o": ok}, device=runtime).render(gb)
    assert np.all(np.isfinite(img)) and img.max() > 1e30
    # Through a transfer (gamma < 1) that value leaves float32: refused by both; so are forged
    # transfer entries.
    t = {"gamma": 0.5, "offset": 0.01}
    cases = [(forged(dict(header, transfer=t), step=edge, coef_val=val), "float32"),
             (forged(dict(header, transfer={"gamma": 0.05, "offset": 0.01})), "gamma"),
             (forged(dict(header, transfer={"gamma": 0.5, "offset": -1.0})), "offset"),
             (forged(dict(header, transfer={"gamma": 0.5})), "transfer"),
             (forged(dict(header, transfer={"gamma": "x", "offset": 1.0})), "gamma")]
    for bad, what in cases:
        with pytest.raises(slfcl.FormatError, match=what):
            slfcl.decode(bad)
        with pytest.raises(slfcl.FormatError, match=what):
            Renderer({"o": bad}, device=runtime)
    fine = forged(dict(header, transfer=t))
    assert np.all(np.isfinite(slfcl.decode(fine).radiance))
    assert np.all(np.isfinite(Renderer({"o": fine}, device=runtime).render(gb)))


def test_object_slots_follow_names_not_gbuffer_order(runtime, rng, scene_objects, random_gbuffer):
    """The G-buffer's object indices are mapped to the renderer's objects by name: listing them in
    another order (the renderer's slow path) shades the same image as the renderer's own order
    (its fast path, where the indices are the slots)."""
    r = Renderer(scene_objects, device=runtime)
    gb = random_gbuffer(rng, 23, 41, list(scene_objects))
    names = list(scene_objects)[::-1]
    lut = np.array([names.index(o) for o in gb.objects] + [-1])
    swapped = GBuffer(lut[gb.object_index], gb.uv, gb.view_dir, names)
    a, b = r.render(gb), r.render(swapped)
    assert np.any(a > 0) and np.array_equal(a, b)
    assert np.linalg.norm(b - r.reference(swapped)) <= 1e-5 * np.linalg.norm(r.reference(gb))


@pytest.mark.parametrize("cell_cache", [True, False])
def test_kept_frame_buffers_carry_nothing_between_frames(runtime, rng, scene_objects, random_gbuffer, cell_cache):
    """A Renderer keeps its frame buffers (G-buffer, cell cache, output) from one frame to the next:
    frames of other sizes and caps in between change no image (bit for bit a fresh renderer's)."""
    codec = slfcl.EOBCodec(n_clusters=2, n_exemplars=2, train_sparsity=4, max_iter=2)
    enc = {k: codec.encode(v, progress=False) for k, v in scene_objects.items()}
    views = [(random_gbuffer(rng, 3, 5, list(enc)), 1), (random_gbuffer(rng, 41, 59, list(enc)), None),
             (random_gbuffer(rng, 17, 13, list(enc)), None)]
    r = Renderer(enc, device=runtime, cell_cache=cell_cache)
    for gb, lod in views + views[::-1]:
        fresh = Renderer(enc, device=runtime, cell_cache=cell_cache).render(gb, lod=lod)
        assert np.array_equal(r.render(gb, lod=lod), fresh)


def test_missing_object_warns_and_shades_black(runtime, scene_objects):
    gb = GBuffer(np.zeros((2, 2), int), np.full((2, 2, 2), 0.5), np.tile([0, 0, 1.0], (2, 2, 1)), ["ghost"])
    with pytest.warns(UserWarning, match="ghost"):
        img = Renderer({"big": scene_objects["big"]}, device=runtime).render(gb)
    assert np.all(img == 0)


def test_whole_chain_against_path_traced_frame(runtime, tmp_path, mitsuba_extra):
    """Capture a small built-in scene, encode, render a view: the compressed render's PSNR against
    the path-traced reference is within 1 dB of the uncompressed-SLF render's."""
    from slfcl.capture import capture_gbuffer, capture_slf, load_scene, orbit_cameras, render_reference
    scene = load_scene("builtin:spheres", texels=16)
    slfs = capture_slf(scene, angular=(8, 8), spp=16, progress=False)
    cam = orbit_cameras(scene, n=1, width=96, height=72)[0]
    gb = capture_gbuffer(scene, cam, objects=list(slfs))
    ref = render_reference(scene, cam, spp=64)
    codec = slfcl.EOBCodec(n_clusters=4, n_exemplars=4, max_iter=5, tolerance=0.03)
    enc = {k: codec.encode(v, progress=False) for k, v in slfs.items()}
    fg = gb.object_index >= 0
    p_raw = psnr_db(tonemap(ref)[fg], tonemap(Renderer(slfs, device=runtime).render(gb))[fg])
    p_eob = psnr_db(tonemap(ref)[fg], tonemap(Renderer(enc, device=runtime).render(gb))[fg])
    assert p_raw > 25.0, p_raw            # capture + interpolation error of this tiny setting
    assert p_eob >= p_raw - 1.0, (p_eob, p_raw)
    # Seams: where neighbouring pixels of one object jump between charts (uv far apart), the
    # shading agrees about as well as neighbouring pixels inside a chart.
    img = Renderer(slfs, device=runtime).render(gb).sum(axis=2)
    same = (gb.object_index[:, 1:] == gb.object_index[:, :-1]) & fg[:, 1:]
    duv = np.abs(gb.uv[:, 1:] - gb.uv[:, :-1]).max(axis=2)
    diff = np.abs(img[:, 1:] - img[:, :-1])
    seam = same & (duv > 0.1)
    inner = same & (duv < 0.05)
    assert seam.sum() >= 3, "the view crosses no seam"
    assert np.median(diff[seam]) <= 3 * np.median(diff[inner]) + 1e-3, (np.median(diff[seam]), np.median(diff[inner]))
    # Not the maxima: at 16 spp the largest difference is Monte-Carlo noise (seam/inner maxima
    # 1.76/0.81, 1.49/1.48, 0.87/0.91 at seeds 0, 1, 2; 0.71/0.72 at 64 spp), while a broken seam
    # moves most seam pixels. Measured q90(seam) / q99(inner): 0.63-0.77 at those settings.
    q_seam, q_inner = np.quantile(diff[seam], 0.9), np.quantile(diff[inner], 0.99)
    assert q_seam <= 1.5 * q_inner, (q_seam, q_inner)
    # The command line does the same from files.
    from slfcl.cli import main
    container.save(tmp_path / "scene.slfc", pack_scene(enc))
    io.save_gbuffer(tmp_path / "view.exr", gb)
    assert main(["render", str(tmp_path / "scene.slfc"), "--gbuffer", str(tmp_path / "view.exr"),
                 "-o", str(tmp_path / "frame.exr")]) == 0
    frame = io.load_frame(tmp_path / "frame.exr")
    assert (tmp_path / "frame.png").is_file()
    assert rel(frame, Renderer(enc, device=runtime).render(gb)) <= 1e-6


def test_a_file_without_coefficients_shades_black(runtime, rng, random_gbuffer):
    """At tolerance 2 (relative) nothing is stored: the file still shades, to zero, like its decode."""
    data = slfcl.EOBCodec(n_clusters=2, n_exemplars=2, tolerance=2.0, threshold="relative").encode(
        glossy_slf(11, 7, 8, 8, seed=1), progress=False)
    assert not slfcl.decode(data).radiance.any()
    img = Renderer({"o": data}, device=runtime).render(random_gbuffer(rng, 13, 17, ["o"]))
    assert img.shape == (13, 17, 3) and not img.any()


@pytest.mark.parametrize("channels", [3, 1])
def test_stand_in_texel_never_leaks(runtime, rng, random_gbuffer, channels):
    """The per-pixel passes are branch-free: an invalid neighbour (off the charts, outside the atlas,
    the background) reads atlas entry 0, texel 0 or cache value 0 and masks it. Texel 0 here is 1e7
    times brighter than the rest and an object has no valid texel at all: neither may show."""
    a = glossy_slf(11, 13, 5, 7, channels=channels, seed=4, invalid_fraction=0.4)
    a.radiance[:] = np.minimum(a.radiance, 1.0)
    first = int(np.flatnonzero(a.mask)[0])
    a.radiance[first] = 1e7                              # record 0 of the scene
    empty = glossy_slf(3, 4, 5, 7, channels=channels, seed=5)
    empty.mask[:] = False
    empty.name = "empty"
    objs = {"a": a, "empty": empty}
    gb = random_gbuffer(rng, 41, 43, list(objs))
    r = Renderer(objs, device=runtime)
    img, ref = r.render(gb), r.reference(gb)
    assert np.all(img[gb.object_index == 1] == 0)          # the object without texels shades black
    # pixels whose 2 x 2 texels do not include texel 0 stay at the scale of the rest
    from slfcl import reference
    obj, uv, _ = r.pixel_arrays(gb)
    tex, _ = reference.footprint(r.objects, r.atlas, obj, uv)
    away = ~np.any(tex == 0, axis=1).reshape(gb.shape)
    assert away.sum() > 100 and img[away].max() <= 1.0 + 1e-5
    assert np.linalg.norm(img - ref) <= 1e-5 * np.linalg.norm(ref)
    enc = {"a": slfcl.EOBCodec(n_clusters=2, n_exemplars=2, train_sparsity=4, max_iter=2).encode(a, progress=False)}
    gb1 = GBuffer(gb.object_index.clip(max=0), gb.uv, gb.view_dir, ["a"])
    for cells in (True, False):
        e = Renderer(enc, device=runtime, cell_cache=cells)
        img, ref = e.render(gb1), e.reference(gb1)
        tex, _ = reference.footprint(e.objects, e.atlas, *e.pixel_arrays(gb1)[:2])
        away = ~np.any(tex == 0, axis=1).reshape(gb1.shape)
        assert np.linalg.norm(img - ref) <= 1e-5 * np.linalg.norm(ref), cells
        assert np.abs(img[away] - ref[away]).max() <= 1e-4 * max(np.abs(ref[away]).max(), 1.0), cells


def cached_codec(name):
    from slfcl.baselines import CPCACodec
    if name == "eob":
        return slfcl.EOBCodec(n_clusters=3, n_exemplars=3, train_sparsity=5, max_iter=3, gamma=1 / 3)
    return CPCACodec(n_clusters=3, n_components=4, allocation="uniform", iterations=1)


@pytest.mark.parametrize("codec", ["eob", "cpca"])
def test_cell_cache_gives_each_codec_its_single_pass_image(runtime, rng, scene_objects, codec):
    """The cell cache (cells.cl) with each codec's decode pass shades the image of that codec's
    single-pass shader up to float32 rounding: from the cache, through its fallback (pixels whose
    cells no sample asked for, texels a full cache left out), and at a level of detail."""
    c = cached_codec(codec)
    enc = {k: (c.encode(v, progress=False) if codec == "eob" else c.encode(v)) for k, v in scene_objects.items()}
    gb = smooth_gbuffer(rng, 67, 89, list(enc))
    single = Renderer(enc, device=runtime, cell_cache=False)
    cached = Renderer(enc, device=runtime)
    assert cached.cell_cache and not single.cell_cache
    a, ref = single.render(gb), single.reference(gb)
    fg = gb.object_index >= 0

    def same(b, lod=None):
        a_ = a if lod is None else single.render(gb, lod=lod)
        assert np.all(b[~fg] == 0) and np.any(b > 0)
        assert rel(b, a_) <= 1e-5, rel(b, a_)
        assert np.abs(b - a_).max() <= 1e-5 * np.abs(a_).max(), np.abs(b - a_).max()
    assert rel(a, ref) <= 1e-5
    same(cached.render(gb))
    st = cached.cache_stats
    assert 0 < st["texels"] <= len(cached.tables["records"]) and st["missed_pixels"] < 0.2 * fg.sum(), st
    # Texels no sample sees go to the fallback: sparser sampling until some pixel does (a random
    # G-buffer may have every texel seen at one stride), each stride the single-pass image.
    for stride in (7, 13, 29, 61):
        sparse = Renderer(enc, device=runtime, need_stride=stride, margin=0)
        same(sparse.render(gb))
        if sparse.cache_stats["missed_pixels"] > 0:
            break
    assert sparse.cache_stats["missed_pixels"] > 0, sparse.cache_stats
    full = Renderer(enc, device=runtime, need_stride=1)
    same(full.render(gb))
    assert full.cache_stats["missed_pixels"] == 0, full.cache_stats     # every pixel from the cells
    same(cached.render(gb, lod=1), lod=1)
    # A cache too small for the frame's windows: the texels left out are shaded from their codes,
    # the same image; the next frame has a cache of the size the windows took.
    small = Renderer(enc, device=runtime, need_stride=1)
    wanted = full.cache_stats["wanted_cells"] * small.channels
    small._cache_capacity = wanted // 3
    same(small.render(gb))
    st = small.cache_stats
    assert st["cells"] * small.channels <= wanted // 3 and st["missed_pixels"] > 0.2 * fg.sum(), st
    assert small._cache_capacity == wanted
    same(small.render(gb))
    assert small.cache_stats["missed_pixels"] == 0 and small.cache_stats["cells"] == full.cache_stats["cells"]


@pytest.mark.parametrize("codec", ["eob", "raw"])
def test_frames_alike_with_and_without_host_shared_buffers(runtime, rng, scene_objects, random_gbuffer, monkeypatch, codec):
    """On a CPU device the kernels read the G-buffer's arrays and write the returned frame in
    place (USE_HOST_PTR); a device without shared memory gets copies: bit for bit the same frames,
    and each frame a fresh array (an earlier frame is not overwritten by the next)."""
    from slfcl import cl as slcl
    objs = scene_objects if codec == "raw" else {k: cached_codec("eob").encode(v, progress=False)
                                                 for k, v in scene_objects.items()}
    gbs = [random_gbuffer(rng, 31, 43, list(objs)), random_gbuffer(rng, 17, 11, list(objs))]
    shared = Renderer(objs, device=runtime)
    assert shared.rt.shares_host_memory == (runtime.device.type & runtime.cl.device_type.CPU != 0
                                            and bool(runtime.device.host_unified_memory))
    first = [shared.render(gb) for gb in gbs]
    keep = first[0].copy()
    second = shared.render(gbs[0])
    assert np.array_equal(first[0], keep) and second is not first[0]
    monkeypatch.setattr(slcl.Runtime, "shares_host_memory", property(lambda self: False))
    copied = Renderer(objs, device=runtime)
    for gb, a in zip(gbs, first):
        assert np.array_equal(copied.render(gb), a)


@pytest.mark.parametrize("codec", ["eob", "cpca"])
def test_the_renderer_runs_the_passes_the_shader_declares(runtime, rng, scene_objects, monkeypatch, codec):
    """The cell cache is the shader's declaration, not the renderer's knowledge of a codec: the
    same files, their shader declaring no cell cache, are shaded by the single pass (bit for bit
    the image of cell_cache=False), and with it by the cache."""
    from dataclasses import replace
    c = cached_codec(codec)
    enc = {k: (c.encode(v, progress=False) if codec == "eob" else c.encode(v)) for k, v in scene_objects.items()}
    gb = smooth_gbuffer(rng, 29, 31, list(enc))
    cached, single = Renderer(enc, device=runtime), Renderer(enc, device=runtime, cell_cache=False)
    assert cached.cell_cache and cached.codec_id == codec and not single.cell_cache
    cls = type(c)
    monkeypatch.setattr(cls, "shader", replace(cls.shader, cells=None))
    plain = Renderer(enc, device=runtime)
    assert not plain.cell_cache
    a = plain.render(gb)
    assert np.array_equal(a, single.render(gb)) and np.any(a > 0) and not hasattr(plain, "cache_stats")
    assert rel(cached.render(gb), a) <= 1e-5 and cached.cache_stats["cells"] > 0      # decoded by the cache


@pytest.mark.parametrize("cell_cache", [True, False])
@pytest.mark.parametrize("shared_memory", [True, False])
def test_background_is_black_after_a_frame_that_covered_it(runtime, rng, scene_objects, random_gbuffer, monkeypatch,
                                                           cell_cache, shared_memory):
    """Every pass runs over the frame's object pixels only (footprint.cl's PIXELS): a frame's
    background is exactly zero even where the buffers kept from the last frame of that size hold
    its objects, the object pixels are those a fresh renderer shades, and a frame of background
    alone launches no shading."""
    from slfcl import cl as slcl
    if not shared_memory:
        monkeypatch.setattr(slcl.Runtime, "shares_host_memory", property(lambda self: False))
    enc = {k: cached_codec("eob").encode(v, progress=False) for k, v in scene_objects.items()}
    full = random_gbuffer(rng, 19, 41, list(enc))
    full.object_index[:] = rng.integers(0, len(enc), full.object_index.shape)      # no background
    holed = GBuffer(np.where(rng.random(full.object_index.shape) < 0.6, -1, full.object_index), full.uv,
                    full.view_dir, full.objects)
    r = Renderer(enc, device=runtime, cell_cache=cell_cache)
    before = r.render(full)
    img = r.render(holed)
    bg = holed.object_index < 0
    assert np.mean(before[bg] > 0) > 0.5                # what the kept buffers held there
    assert rel(before, r.reference(full)) <= 1e-5        # a frame of objects alone: the list of all pixels
    assert np.all(img[bg] == 0) and np.any(img[~bg] > 0)
    assert np.array_equal(img, Renderer(enc, device=runtime, cell_cache=cell_cache).render(holed))
    empty = GBuffer(np.full_like(full.object_index, -1), full.uv, full.view_dir, full.objects)
    assert np.all(r.render(empty) == 0) and r.timing["passes_ms"] == {}


@pytest.mark.parametrize("h,w", [(1, 1), (37, 53), (61, 7), (3, 203)])
@pytest.mark.parametrize("stride", [1, 3, 4])
def test_list_pixels_matches_its_twin(runtime, rng, h, w, stride):
    """pixels.cl's list: the object pixels of every stride-th row and column, each once, whatever
    the coverage (none, some, all), across runs of its work-items and ragged row ends."""
    from slfcl import kernels, reference
    for cover in (0.0, rng.uniform(0.2, 0.8), 1.0):
        slots = np.where(rng.random((h, w)) < cover, rng.integers(0, 3, (h, w)), -1).astype(np.int32)
        want = reference.list_pixels(slots, stride)
        got = kernels.list_pixels(slots, stride, runtime=runtime)
        assert len(got) == len(want) and np.array_equal(np.sort(got), want) and np.all(slots.ravel()[want] >= 0)
