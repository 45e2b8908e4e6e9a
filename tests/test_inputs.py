"""Every input gets a clear answer (issue 22): SLF files (.exr, .npz, .npy), G-buffers, chunked SLF
folders and the command line's arguments, each malformed the way the issue's probe found them
failing, must give a ValueError / FormatError naming the file and what is wrong (the CLI: one line,
exit 2, nothing left behind), never a traceback, a hang, an unbounded allocation or silence.
The tests are numbered by the issue's points."""
import io as pyio
import json
import os
import subprocess
import sys
import textwrap
import threading
import zipfile

import numpy as np
import pytest

from slfcl import SurfaceLightField, io
from slfcl.chunked import ChunkedSLF, ChunkedWriter, write_chunked
from slfcl.eob import encode_chunked
from slfcl.cli import main
from slfcl.container import FormatError
from slfcl import gbuffer as gbuffer_mod
from slfcl.gbuffer import GBuffer
from slfcl.synthetic import glossy_slf

FAST = ["-q", "--clusters", "2", "--exemplars", "2", "--sparsity", "4", "--max-iter", "2"]


def _slf(rng, n=6, m1=3, m2=4, atlas=(3, 4), name="obj", variance=False):
    pos = rng.choice(atlas[0] * atlas[1], n, replace=False)
    r = rng.random((n, m1, m2, 3)).astype(np.float32)
    var = (rng.random(r.shape) * 0.01).astype(np.float32) if variance else None
    return SurfaceLightField(r, np.stack(np.divmod(pos, atlas[1]), 1), atlas, name=name, meta={"spp": 4},
                             variance=var)


def _run(argv, capsys):
    try:
        rc = main([str(a) for a in argv])
    except SystemExit as e:
        rc = e.code
    out, err = capsys.readouterr()
    return rc, out, err


def _one_line(rc, err, *words):
    assert rc == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    for w in words:
        assert w in lines[0], (w, lines[0])


def _refused(fn, *words):
    with pytest.raises(ValueError) as e:
        fn()
    for w in words:
        assert w in str(e.value), (w, str(e.value))
    return e.value


def _in_child(code, timeout=60, mem=2 << 30):
    """(returncode, stdout + stderr) of ``code`` in a child Python under a memory cap."""
    import resource

    def cap():
        resource.setrlimit(resource.RLIMIT_AS, (mem, mem))
    try:
        r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=timeout,
                           preexec_fn=cap)
    except subprocess.TimeoutExpired:
        return None, "timed out"
    return r.returncode, r.stdout + r.stderr


def _exr_parts(slfs):
    return [io._slf_to_part(k, s) for k, s in slfs.items()]


# 1. Truncated EXR, a data window of 10^6 x 10^6 pixels ------------------------------------------

def test_1_truncated_and_huge_exr(tmp_path, rng, capsys):
    p = tmp_path / "s.exr"
    io.save_slfs(p, {"a": _slf(rng, name="a")})
    data = p.read_bytes()
    t = tmp_path / "t.exr"
    t.write_bytes(data[:len(data) * 2 // 3])
    _refused(lambda: io.load_slfs(t), str(t), "could not be read")
    _refused(lambda: io.load_gbuffer(t), str(t))
    rc, out, err = _run(["encode", t, "-o", tmp_path / "x.slfc"] + FAST, capsys)
    _one_line(rc, err, str(t))
    key = b"dataWindow\x00box2i\x00\x10\x00\x00\x00"
    at = data.index(key) + len(key)
    huge = bytearray(data)
    huge[at + 8:at + 16] = np.array([999_999, 999_999], "<i4").tobytes()
    h = tmp_path / "huge.exr"
    h.write_bytes(bytes(huge))
    code = (f"from slfcl import io\ntry:\n    io.load_slfs({str(h)!r})\nexcept ValueError as e:\n    print('refused', e)\n")
    rc, text = _in_child(code)
    assert rc == 0 and "refused" in text and "data windows" in text, text
    assert not (tmp_path / "x.slfc").exists()


# 2. Non-integer sizes: inf, 8.9, Infinity in JSON ------------------------------------------------

@pytest.mark.parametrize("value", [float("inf"), 8.9, "8"])
def test_2_exr_size_attribute_must_be_an_integer(tmp_path, rng, value):
    (name, header, chans), = _exr_parts({"a": _slf(rng, name="a")})
    header["slfcl_m1"] = value
    p = tmp_path / "s.exr"
    io._write_exr_parts(p, [(name, header, chans)])
    _refused(lambda: io.load_slfs(p), str(p), "slfcl_m1", "not an integer")


def test_2_npz_atlas_infinity(tmp_path, rng):
    p = tmp_path / "s.npz"
    io.save_slfs(p, {"a": _slf(rng, name="a")})
    z = dict(np.load(p))
    z["0_info"] = np.array('{"atlas_shape": [Infinity, 8], "mapping": "concentric", "name": "a", "meta": {}}')
    np.savez_compressed(p, **z)
    _refused(lambda: io.load_slfs(p), str(p), "0_info")


# 3. One flipped byte in an npz member --------------------------------------------------------------

def test_3_flipped_byte_in_npz_member(tmp_path, rng, capsys):
    p = tmp_path / "s.npz"
    io.save_slfs(p, {"a": _slf(rng, n=12, m1=8, m2=8, name="a")})
    with zipfile.ZipFile(p) as z:
        info = z.getinfo("0_radiance.npy")
    data = bytearray(p.read_bytes())
    head = 30 + int.from_bytes(data[info.header_offset + 26:info.header_offset + 28], "little") \
        + int.from_bytes(data[info.header_offset + 28:info.header_offset + 30], "little")
    data[info.header_offset + head + info.compress_size // 2] ^= 0x5A
    p.write_bytes(bytes(data))
    e = _refused(lambda: io.load_slfs(p), str(p), "0_radiance")
    assert isinstance(e, FormatError)
    rc, out, err = _run(["info", "--help"], capsys)   # the parser still works; then the CLI:
    rc, out, err = _run(["encode", p, "-o", tmp_path / "x.slfc"] + FAST, capsys)
    _one_line(rc, err, str(p))


# 4. Deeply nested JSON ------------------------------------------------------------------------------

DEEP = "[" * 100_000 + "]" * 100_000


def test_4_deep_json_everywhere(tmp_path, rng):
    (name, header, chans), = _exr_parts({"a": _slf(rng, name="a")})
    header["slfcl_meta"] = DEEP
    p = tmp_path / "s.exr"
    io._write_exr_parts(p, [(name, header, chans)])
    _refused(lambda: io.load_slfs(p), "slfcl_meta", "nested deeper")
    n = tmp_path / "s.npz"
    io.save_slfs(n, {"a": _slf(rng, name="a")})
    z = dict(np.load(n))
    z["0_info"] = np.array(DEEP)
    np.savez_compressed(n, **z)
    _refused(lambda: io.load_slfs(n), "0_info", "nested deeper")
    g = tmp_path / "g.exr"
    gb = GBuffer(np.zeros((2, 3), int), np.full((2, 3, 2), 0.5), np.tile([0, 0, 1.0], (2, 3, 1)), ["a"])
    io.save_gbuffer(g, gb)
    (gname, gh, gc), = io._read_exr_parts(g)
    gh["slfcl_objects"] = DEEP
    io._write_exr_parts(g, [(gname, {k: v for k, v in gh.items() if k.startswith("slfcl")}, gc)])
    _refused(lambda: io.load_gbuffer(g), "slfcl_objects", "nested deeper")
    c = tmp_path / "c.slfd"
    write_chunked(c, _slf(rng, name="a"))
    (c / "info.json").write_text(DEEP)
    _refused(lambda: ChunkedSLF(c), "info.json", "nested deeper")


# 5. Wrong JSON types --------------------------------------------------------------------------------

@pytest.mark.parametrize("field,value,words", [
    ("info", [1, 2], "not a JSON object"),
    ("info", 7, "not a JSON object"),
    ("atlas_shape", 5, "atlas_shape"),
    ("meta", [1, 2], "meta"),
    ("name", 5, "name"),
    ("mapping", ["concentric"], "mapping"),
])
def test_5_npz_info_types(tmp_path, rng, field, value, words):
    p = tmp_path / "s.npz"
    io.save_slfs(p, {"a": _slf(rng, name="a")})
    z = dict(np.load(p))
    info = json.loads(str(z["0_info"]))
    info = value if field == "info" else {**info, field: value}
    z["0_info"] = np.array(json.dumps(info))
    np.savez_compressed(p, **z)
    _refused(lambda: io.load_slfs(p), str(p), words)


def test_5_npz_names_2d_and_exr_meta_list(tmp_path, rng):
    p = tmp_path / "s.npz"
    io.save_slfs(p, {"a": _slf(rng, name="a")})
    z = dict(np.load(p))
    z["names"] = np.array([["a"]])
    np.savez_compressed(p, **z)
    _refused(lambda: io.load_slfs(p), "names")
    (name, header, chans), = _exr_parts({"a": _slf(rng, name="a")})
    for key, value in (("slfcl_meta", "[1, 2]"), ("slfcl_name", 5)):
        h = dict(header, **{key: value})
        e = tmp_path / "s.exr"
        io._write_exr_parts(e, [(name, h, chans)])
        _refused(lambda: io.load_slfs(e), str(e), key)


# 6. A header that claims 10^12 elements -------------------------------------------------------------

def _npy_bytes(shape, payload=16):
    b = pyio.BytesIO()
    np.lib.format.write_array_header_1_0(b, {"descr": "<f4", "fortran_order": False, "shape": shape})
    return b.getvalue() + b"\0" * payload


def test_6_npy_and_npz_claiming_a_trillion_elements(tmp_path, rng):
    p = tmp_path / "big.npy"
    p.write_bytes(_npy_bytes((10**12, 1, 1, 1)))
    z = tmp_path / "big.npz"
    io.save_slfs(z, {"a": _slf(rng, name="a")})
    members = dict(np.load(z))
    with zipfile.ZipFile(z, "w", zipfile.ZIP_DEFLATED) as f:
        for k, v in members.items():
            b = pyio.BytesIO()
            np.save(b, v)
            f.writestr(k + ".npy", _npy_bytes((10**12, 3, 4, 3)) if k == "0_radiance" else b.getvalue())
    code = ("from slfcl import io\nfor p in ({!r}, {!r}):\n    try:\n        io.load_slfs(p)\n"
            "    except ValueError as e:\n        print('refused', type(e).__name__, e)\n").format(str(p), str(z))
    rc, text = _in_child(code, mem=1 << 30)
    assert rc == 0 and text.count("refused FormatError") == 2 and "MemoryError" not in text, text
    assert "0_radiance" in text and "big.npy" in text


# 7. info.json a link to /dev/zero, or a FIFO --------------------------------------------------------

@pytest.mark.parametrize("kind", ["zero", "fifo"])
def test_7_chunked_info_json_not_a_regular_file(tmp_path, rng, kind):
    c = tmp_path / "c.slfd"
    write_chunked(c, _slf(rng, name="a"))
    (c / "info.json").unlink()
    if kind == "zero":
        os.symlink("/dev/zero", c / "info.json")
    else:
        os.mkfifo(c / "info.json")
    code = (f"from slfcl.chunked import ChunkedSLF\ntry:\n    ChunkedSLF({str(c)!r})\n"
            f"except ValueError as e:\n    print('refused', e)\n")
    rc, text = _in_child(code, timeout=30, mem=1 << 30)
    assert rc == 0 and "refused" in text and "not a regular file" in text, text


# 8. Duplicate names and texels; a NaN mask ---------------------------------------------------------

def test_8_duplicate_exr_part_names(tmp_path, rng):
    p = tmp_path / "s.exr"
    io.save_slfs(p, {"x": _slf(rng, name="x"), "y": _slf(rng, name="y")})
    data = p.read_bytes()
    key = b"name\x00string\x00\x01\x00\x00\x00y"
    at = [i for i in range(len(data)) if data.startswith(key, i) and data[i - 6:i] != b"slfcl_"]
    assert len(at) == 1                 # the part name (not the slfcl_name attribute)
    p.write_bytes(data[:at[0] + len(key) - 1] + b"x" + data[at[0] + len(key):])
    _refused(lambda: io.load_slfs(p), str(p), "'x'", "twice")


def test_8_duplicate_npz_names_and_texels(tmp_path, rng):
    p = tmp_path / "s.npz"
    io.save_slfs(p, {"x": _slf(rng, name="x"), "y": _slf(rng, name="y")})
    z = dict(np.load(p))
    z["names"] = np.array(["x", "x"])
    np.savez_compressed(p, **z)
    _refused(lambda: io.load_slfs(p), "'x'", "twice")
    z["names"] = np.array(["x", "y"])
    t = z["0_texels"].copy()
    t[3] = t[1]
    z["0_texels"] = t
    np.savez_compressed(p, **z)
    _refused(lambda: io.load_slfs(p), str(p), "texels 1 and 3")


def test_8_duplicate_chunked_texels(tmp_path, rng):
    s = _slf(rng, name="a")
    c = tmp_path / "c.slfd"
    t = s.texels.copy()
    t[4] = t[0]
    with ChunkedWriter(c, s.n_texels, s.angular_shape, 3, s.atlas_shape) as w:
        w.write(s.radiance, s.mask, t)
    _refused(lambda: encode_chunked(c, _small_codec()), "texels 0 and 4")


def test_8_nan_mask_refused(tmp_path, rng):
    (name, header, chans), = _exr_parts({"a": _slf(rng, name="a")})
    a = chans["A"].copy()
    a[chans["texel"] > 0] = np.nan
    chans["A"] = a
    p = tmp_path / "s.exr"
    io._write_exr_parts(p, [(name, header, chans)])
    _refused(lambda: io.load_slfs(p), str(p), "mask", "nan")


# 9. G-buffer objects, view directions, another scene's G-buffer --------------------------------------

def _gbuffer_file(tmp_path, objects_json=None, view=(0.0, 0.0, 1.0), camera=None):
    g = tmp_path / "g.exr"
    gb = GBuffer(np.zeros((2, 3), int), np.full((2, 3, 2), 0.5), np.tile([0, 0, 1.0], (2, 3, 1)), ["ab"],
                 camera or {})
    io.save_gbuffer(g, gb)
    (name, h, chans), = io._read_exr_parts(g)
    h = {k: v for k, v in h.items() if k.startswith("slfcl")}
    if objects_json is not None:
        h["slfcl_objects"] = objects_json
    for i, k in enumerate(("view.x", "view.y", "view.z")):
        chans[k] = np.full_like(chans[k], view[i])
    io._write_exr_parts(g, [(name, h, chans)])
    return g


@pytest.mark.parametrize("objects", ['"ab"', '{"ab": 0}', '[["ab"]]', '["ab", "ab"]'])
def test_9_gbuffer_objects_must_be_a_list_of_names(tmp_path, objects):
    g = _gbuffer_file(tmp_path, objects)
    _refused(lambda: io.load_gbuffer(g), str(g), "slfcl_objects")
    with pytest.raises((TypeError, ValueError)):
        GBuffer(np.zeros((2, 3), int), np.full((2, 3, 2), 0.5), np.tile([0, 0, 1.0], (2, 3, 1)), json.loads(objects))


@pytest.mark.parametrize("scale", [1e38, 1e-30, 2.0])
def test_9_view_directions_unit(tmp_path, scale):
    g = _gbuffer_file(tmp_path, view=(0.0, 0.6 * scale, 0.8 * scale))
    _refused(lambda: io.load_gbuffer(g), str(g), "view direction", "length")
    gb = GBuffer(np.zeros((2, 3), int), np.full((2, 3, 2), 0.5), np.tile([0, 0.6 * scale, 0.8 * scale], (2, 3, 1)),
                 ["ab"])
    assert np.allclose(gb.view_dir, [0, 0.6, 0.8], atol=1e-6)


def _small_codec():
    from slfcl import EOBCodec
    return EOBCodec(n_clusters=2, n_exemplars=2, train_sparsity=4, max_iter=2)


@pytest.fixture(scope="module")
def coded(tmp_path_factory, runtime):
    """An .slfc file of one object 'ab' (atlas 4x6) and its SLF."""
    rng = np.random.default_rng(7)
    d = tmp_path_factory.mktemp("coded")
    s = _slf(rng, n=20, m1=4, m2=4, atlas=(4, 6), name="ab")
    io.save_slfs(d / "ab.npz", {"ab": s})
    assert main(["encode", str(d / "ab.npz"), "-o", str(d / "ab.slfc")] + FAST) == 0
    return d, s


def test_9_gbuffer_of_another_scene_or_atlas_is_refused(tmp_path, coded, capsys):
    d, s = coded
    gb = GBuffer(np.zeros((2, 3), int), np.full((2, 3, 2), 0.5), np.tile([0, 0, 1.0], (2, 3, 1)), ["ab"],
                 {"atlases": {"ab": [8, 12]}})
    _refused(lambda: gbuffer_mod.check_matches(gb, {"ab": (4, 6)}), "8x12", "4x6")
    other = GBuffer(np.zeros((2, 3), int), np.full((2, 3, 2), 0.5), np.tile([0, 0, 1.0], (2, 3, 1)), ["teapot"])
    _refused(lambda: gbuffer_mod.check_matches(other, {"ab": (4, 6)}), "teapot")
    for bad, words in ((gb, "atlas"), (other, "teapot")):
        io.save_gbuffer(tmp_path / "v.exr", bad)
        rc, out, err = _run(["render", d / "ab.slfc", "--gbuffer", tmp_path / "v.exr", "-o", tmp_path / "f.exr"], capsys)
        _one_line(rc, err, words)
        assert sorted(p.name for p in tmp_path.iterdir()) == ["v.exr"]


# 10. render --exposure nan / -2, --lod 0; info --original with another mask --------------------------

@pytest.mark.parametrize("opts,words", [(["--exposure", "nan"], "--exposure"), (["--exposure", "-2"], "--exposure"),
                                        (["--lod", "0"], "--lod")])
def test_10_render_arguments(tmp_path, coded, capsys, opts, words):
    d, s = coded
    gb = GBuffer(np.zeros((2, 3), int), np.full((2, 3, 2), 0.5), np.tile([0, 0, 1.0], (2, 3, 1)), ["ab"])
    io.save_gbuffer(tmp_path / "v.exr", gb)
    rc, out, err = _run(["render", d / "ab.slfc", "--gbuffer", tmp_path / "v.exr", "-o", tmp_path / "f.exr"] + opts,
                        capsys)
    _one_line(rc, err, words)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["v.exr"]


def test_10_info_original_with_another_mask(tmp_path, coded, capsys):
    d, s = coded
    mask = s.mask.copy()
    mask[:5] = False
    io.save_slfs(tmp_path / "o.npz", {"ab": SurfaceLightField(s.radiance, s.texels, s.atlas_shape, mask, name="ab")})
    rc, out, err = _run(["info", d / "ab.slfc", "--original", tmp_path / "o.npz"], capsys)
    _one_line(rc, err, "valid texels")
    rc, out, err = _run(["info", d / "ab.slfc", "--original", d / "ab.npz"], capsys)
    assert rc == 0 and "SNR" in out and f"{s.n_valid} valid texels" in out


# 11. Nothing left behind; the output path checked first ----------------------------------------------

def test_11_report_leaves_no_folder(tmp_path, capsys):
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip file")
    rc, out, err = _run(["report", bad, "-o", tmp_path / "rep", "--codecs", "eob"], capsys)
    _one_line(rc, err, str(bad))
    assert not (tmp_path / "rep").exists()


def test_11_encode_output_checked_before_the_encode(tmp_path, rng, capsys, monkeypatch):
    io.save_slfs(tmp_path / "s.npz", {"a": _slf(rng, name="a")})
    from slfcl.eob import codec as eob_codec
    called = []
    monkeypatch.setattr(eob_codec.EOBCodec, "encode", lambda *a, **k: called.append(1))
    for out, words in ((tmp_path / "missing" / "x.slfc", "missing"), (tmp_path / "p.exr", ".slfc")):
        for extra in ([], ["--workers", "1"]):
            rc, _, err = _run(["encode", tmp_path / "s.npz", "-o", out] + extra + FAST, capsys)
            _one_line(rc, err, words)
            assert ".tmp" not in err and "slfcl-chunks" not in err
    assert called == []
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.npz"]


# 12. Sizes bounded before the long work ------------------------------------------------------------------

@pytest.mark.parametrize("argv,words", [
    (["gbuffer", "builtin:spheres", "--size", "100000x100000"], "--size"),
    (["capture", "builtin:spheres", "--angular", "300x300"], "65536"),
    (["capture", "builtin:spheres", "--texels", "1000000"], "--texels"),
])
def test_12_capture_sizes_bounded_before_tracing(tmp_path, capsys, argv, words):
    import time
    t = time.perf_counter()
    rc, out, err = _run(argv[:2] + ["-o", tmp_path / "o.exr"] + argv[2:], capsys)
    _one_line(rc, err, words)
    assert time.perf_counter() - t < 20
    assert list(tmp_path.iterdir()) == []


def test_12_max_iter_bounded(tmp_path, rng, capsys):
    io.save_slfs(tmp_path / "s.npz", {"a": _slf(rng, name="a")})
    rc, out, err = _run(["encode", tmp_path / "s.npz", "-o", tmp_path / "x.slfc", "--max-iter", "1000000000",
                         "--tol", "0", "--sparsity", "4", "-q"], capsys)
    _one_line(rc, err, "--max-iter")
    rc, out, err = _run(["report", tmp_path / "s.npz", "-o", tmp_path / "rep", "--codecs", "eob",
                         "--set", "eob.max_iter=1000000000", "--set", "eob.tol=0"], capsys)
    _one_line(rc, err, "max_iter")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.npz"]


# 13. Analytic Mitsuba shapes ------------------------------------------------------------------------------

@pytest.mark.usefixtures("mitsuba_extra")
def test_13_analytic_shapes_are_captured_with_their_own_uv(tmp_path, capsys):
    """A rectangle, a sphere, a disk and a cylinder (transformed) are captured as meshes tessellated
    on their own (u, v) chart: the G-buffer's uv of the mesh equals Mitsuba's uv of the analytic
    shape at the same pixels (to the tessellation's error), and the CLI captures them."""
    from slfcl.capture import Camera, capture_gbuffer, capture_slf, load_scene
    from slfcl.capture._mitsuba import mitsuba
    from slfcl.capture.camera import _pixel_rays
    (tmp_path / "s.xml").write_text(textwrap.dedent("""
        <scene version="3.0.0">
          <emitter type="constant"><rgb name="radiance" value="1.0"/></emitter>
          <shape type="rectangle" id="floor"><transform name="to_world"><scale value="3"/></transform>
            <bsdf type="diffuse"/></shape>
          <shape type="sphere" id="ball"><point name="center" x="0" y="0" z="1"/><float name="radius" value="0.7"/></shape>
          <shape type="disk" id="disk"><transform name="to_world"><translate x="2" y="0" z="0.01"/></transform></shape>
          <shape type="cylinder" id="cyl"><point name="p0" x="-2" y="0" z="0"/><point name="p1" x="-2" y="0" z="1"/>
            <float name="radius" value="0.3"/></shape>
        </scene>"""))
    s = load_scene(tmp_path / "s.xml", texels=8)
    assert s.objects == ["floor", "ball", "disk", "cyl"] and s.unwrapped == []
    cam = Camera((0, -6, 4), (0, 0, 0.5), (0, 0, 1), 50, 64, 48)
    gb = capture_gbuffer(s, cam)
    mi = mitsuba()
    analytic = mi.load_file(str(tmp_path / "s.xml"))
    X, Y = _pixel_rays(cam)
    ray, _ = cam.sensor().sample_ray(0.0, 0.0, mi.Point2f(mi.Float(X), mi.Float(Y)), mi.Point2f(0.5, 0.5))
    si = analytic.ray_intersect(ray)
    uv = np.array(si.uv).reshape(2, -1).T.reshape(48, 64, 2)
    hit = np.array(si.is_valid()).reshape(48, 64)
    for i, o in enumerate(gb.objects):
        m = (gb.object_index == i) & hit
        assert m.sum() > 20, o
        err = np.abs(gb.uv[m] - uv[m])
        err = np.minimum(err, 1 - err)                 # a sphere's or a cylinder's seam: u = 0 is u = 1
        assert np.percentile(err, 99) < (1e-5 if o == "floor" else 0.01), (o, np.percentile(err, 99))
    slfs = capture_slf(s, angular=(2, 2), spp=2, progress=False)
    assert list(slfs) == s.objects and all(v.n_valid > 0 for v in slfs.values())
    rc, out, err = _run(["capture", tmp_path / "s.xml", "-o", tmp_path / "o.exr", "--texels", "4", "--angular", "2x2",
                         "--spp", "1", "--quiet"], capsys)
    assert rc == 0, err
    assert list(io.load_slfs(tmp_path / "o.exr")) == s.objects


# 14. The variance survives the chunked path ------------------------------------------------------------

def test_14_chunked_folders_keep_the_variance_and_streaming_uses_it(tmp_path, runtime):
    slf = glossy_slf(rows=16, cols=16, m1=8, m2=8, seed=3)
    rng = np.random.default_rng(3)
    var = (slf.radiance ** 2 * 0.05 * rng.random(slf.radiance.shape) + 1e-6).astype(np.float32)
    noisy = SurfaceLightField(slf.radiance, slf.texels, slf.atlas_shape, slf.mask, name="g", variance=var)
    c = write_chunked(tmp_path / "c.slfd", noisy, block_texels=97)
    back = ChunkedSLF(c)
    assert back.has_variance and np.array_equal(back.read_variance(0, back.n_texels), var)
    plain = write_chunked(tmp_path / "p.slfd", noisy.with_radiance(noisy.radiance))
    assert ChunkedSLF(plain).read_variance(0, 5) is None and not ChunkedSLF(plain).has_variance
    codec = _small_codec()
    with_var = encode_chunked(c, codec, chunk_texels=97)
    st = dict(codec.stats_)
    without = encode_chunked(plain, codec, chunk_texels=97)
    assert st["noise"] == "variance" and codec.stats_["noise"] == "off (no variance)"
    assert 0 < st["noise_support"] < 1          # the support leaves positions out
    assert st["mean_count"] < codec.stats_["mean_count"] and with_var != without
    # The in-memory encoder's support of the same capture: left out where it leaves out.
    mem = _small_codec()
    mem.encode(noisy)
    assert mem.stats_["noise"] == "variance" and 0 < mem.stats_["noise_support"] < 1


def test_14_cli_streaming_encode_of_an_slf_file_uses_its_variance(tmp_path, runtime, capsys):
    """``slfcl encode x.npz --workers``-style streaming (here --chunk-texels, in this process) of a
    capture with variance codes with the noise support, as the in-memory encode does."""
    slf = glossy_slf(rows=12, cols=12, m1=8, m2=8, seed=4)
    var = (slf.radiance ** 2 * 0.05 + 1e-6).astype(np.float32)
    io.save_slfs(tmp_path / "c.npz", {"g": SurfaceLightField(slf.radiance, slf.texels, slf.atlas_shape, slf.mask,
                                                            name="g", variance=var)})
    for extra in ([], ["--chunk-texels", "50"]):
        rc, out, err = _run(["encode", tmp_path / "c.npz", "-o", tmp_path / "c.slfc"] + FAST + extra, capsys)
        assert rc == 0, err
        assert "noise variance" in out, out


# The fuzzer: a few hundred structure-aware cases in capped child processes ----------------------

def test_fuzz_inputs_finds_nothing(rng):
    """tools/fuzz_inputs.py on 280 cases (40 of each input kind and of the command line), a fresh
    seed each run: no traceback, hang, allocation beyond the cap, crash, silent acceptance of an
    invalid input or file left behind."""
    import importlib.util
    from pathlib import Path
    path = Path(__file__).resolve().parent.parent / "tools" / "fuzz_inputs.py"
    spec = importlib.util.spec_from_file_location("fuzz_inputs", path)
    fz = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(fz)
    seed = int(rng.integers(2**31))
    res = fz.fuzz(280, seed=seed, jobs=2, per_child=140, mem_mb=3072, timeout=20, progress=False)
    assert res["cases"] == 280
    assert all(res["counts"][k]["refused"] > 0 for k in fz.KINDS), res["counts"]   # the mutations bite
    assert {o: res["total"][o] for o in fz.BAD} == dict.fromkeys(fz.BAD, 0), (seed, res["bad"][:5])


def test_5_json_key_given_twice(tmp_path, rng):
    p = tmp_path / "s.npz"
    io.save_slfs(p, {"a": _slf(rng, name="a")})
    z = dict(np.load(p))
    z["0_info"] = np.array('{"atlas_shape": [3, 4], "atlas_shape": [9, 9], "mapping": "concentric", "name": "a", '
                           '"meta": {}}')
    np.savez_compressed(p, **z)
    _refused(lambda: io.load_slfs(p), str(p), "'atlas_shape' appears twice")


@pytest.mark.parametrize("number", ["1e999", "-1e999", "NaN", "-Infinity"])
def test_5_json_number_beyond_float_range(tmp_path, rng, number):
    """A number that overflows to infinity is refused like the Infinity constant (the .slfc header's
    rule: both readers share slfcl.strict_json)."""
    p = tmp_path / "s.npz"
    io.save_slfs(p, {"a": _slf(rng, name="a")})
    z = dict(np.load(p))
    z["0_info"] = np.array('{"atlas_shape": [3, 4], "mapping": "concentric", "name": "a", "meta": {"x": %s}}' % number)
    np.savez_compressed(p, **z)
    _refused(lambda: io.load_slfs(p), str(p), "0_info", f"non-finite number {number!r}")
