"""Capture from Mitsuba 3: physics, frame agreement, hemisphere map, scenes, CLI and bad input.

Sizes are tiny (texels 10, 8x8 directions, low spp) so the file runs in well under a minute."""
import argparse
import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from slfcl.capture import (Camera, capture_gbuffer, capture_slf, load_scene, orbit_cameras, render_reference,
                           uv_to_texel, texel_centre_uv)
from slfcl.capture._mitsuba import mitsuba
from slfcl.hemisphere import hemisphere_to_square, square_to_hemisphere

# Without Mitsuba: a skip here, a failure in CI (tests/conftest.py).
pytestmark = pytest.mark.usefixtures("mitsuba_extra")

M = 8


@pytest.fixture(scope="module")
def spheres():
    return load_scene("builtin:spheres", texels=10)


@pytest.fixture(scope="module")
def captured(spheres):
    return capture_slf(spheres, angular=(M, M), spp=48, seed=1, progress=False)


@pytest.fixture(scope="module")
def view(spheres):
    cam = Camera.from_scene(spheres)
    cam = Camera(cam.origin, cam.target, cam.up, cam.fov, 96, 72)
    return cam


def test_import_without_mitsuba():
    code = textwrap.dedent("""
        import sys
        sys.modules['mitsuba'] = None
        import slfcl, slfcl.capture, slfcl.io
        try:
            slfcl.capture.load_scene('builtin:spheres')
        except RuntimeError as e:
            print(e)
    """)
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert "pip install slfcl[capture]" in r.stdout


def test_hemisphere_map_equals_mitsuba(rng):
    mi = mitsuba()
    u = rng.random((4096, 2))
    u[:4] = [[0.5, 0.5], [0.0, 0.0], [1.0, 0.25], [0.5, 1.0]]
    ours = square_to_hemisphere(u)
    if mi.variant().startswith("scalar"):
        theirs = np.array([np.array(mi.warp.square_to_uniform_hemisphere(mi.Point2f(*p))) for p in u])
        back = np.array([np.array(mi.warp.uniform_hemisphere_to_square(mi.Vector3f(*w))) for w in theirs])
    else:
        w = mi.warp.square_to_uniform_hemisphere(mi.Point2f(mi.Float(u[:, 0]), mi.Float(u[:, 1])))
        theirs = np.array(w).reshape(3, -1).T
        back = np.array(mi.warp.uniform_hemisphere_to_square(w)).reshape(2, -1).T
    assert np.max(np.abs(ours - theirs)) < 2e-6
    assert np.max(np.abs(hemisphere_to_square(theirs) - back)) < 5e-5
    assert np.max(np.abs(hemisphere_to_square(ours) - u)) < 1e-6


def test_uv_texel_convention():
    t = np.array([[0, 0], [2, 5], [6, 9]])
    uv = texel_centre_uv(t, (7, 10))
    assert np.allclose(uv[1], [(5 + 0.5) / 10, (2 + 0.5) / 7])
    assert np.array_equal(uv_to_texel(uv, (7, 10)), t)


def test_captured_slf_shape(captured, spheres):
    assert list(captured) == spheres.objects == ["sphere", "plane"]
    s = captured["sphere"]
    rows, cols = spheres.atlas_shapes["sphere"]
    assert s.radiance.shape == (rows * cols, M, M, 3) and s.radiance.dtype == np.float32
    assert 0.2 < s.mask.mean() < 1.0  # xatlas charts leave gaps
    assert np.all(s.radiance[~s.mask] == 0)
    assert captured["plane"].mask.all()  # the plane's UV square covers its atlas
    assert s.radiance[s.mask].mean() > 0.01
    assert "sphere" in spheres.unwrapped  # the icosphere has no UVs: xatlas gave it an atlas


def _lookup(slf, gb, oi):
    m = gb.object_index == oi
    tex = uv_to_texel(gb.uv[m], slf.atlas_shape)
    h = slf.atlas_index()[tex[:, 0], tex[:, 1]]
    sq = hemisphere_to_square(gb.view_dir[m])
    i = np.minimum((sq[:, 0] * M).astype(int), M - 1)
    j = np.minimum((sq[:, 1] * M).astype(int), M - 1)
    return m, h, i, j


def test_physics_slf_matches_camera_trace(spheres, captured, view):
    """SLF radiance towards the camera = the camera-traced pixel, for visible object points."""
    gb = capture_gbuffer(spheres, view, objects=list(captured))
    ref = render_reference(spheres, view, spp=256, seed=3)
    assert ref.shape == (view.height, view.width, 3)
    assert ref[gb.object_index < 0].mean() > 0  # background sees the environment
    for oi, name in enumerate(gb.objects):
        s = captured[name]
        m, h, i, j = _lookup(s, gb, oi)
        assert m.sum() > 300 and (h >= 0).mean() > 0.99  # every visible point lies on a valid texel
        ok = h >= 0
        pred, pix = s.radiance[h[ok], i[ok], j[ok]], ref[m][ok]
        # Means over the object agree to MC noise + the cell/footprint averaging (1-2 % measured).
        assert np.allclose(pred.mean(0), pix.mean(0), rtol=0.05), (name, pred.mean(0), pix.mean(0))
        if name != "sphere":
            # The plane is nearly view independent: per-cell Monte-Carlo noise makes its correct
            # lookup no better than a broken one (measured 0.168 against 0.096-0.143), so only
            # its mean is checked. The glossy gold sphere is strongly view dependent:
            continue

        def err_of(pred):
            return np.sqrt(np.mean((pred - pix) ** 2)) / pix.mean()
        R, hh, ii, jj = s.radiance, h[ok], i[ok], j[ok]
        err = err_of(pred)
        assert err < 0.4, err                          # measured 0.34 (MC noise of 48 and 256 spp)
        # The same lookup with the direction convention broken must be clearly worse (measured
        # 0.68, 1.31, 1.19, 1.00).
        for what, wrong in (("transposed", R[hh, jj, ii]), ("mirrored in i", R[hh, M - 1 - ii, jj]),
                            ("mirrored in j", R[hh, ii, M - 1 - jj]), ("view independent", R[hh].mean(axis=(1, 2)))):
            assert err_of(wrong) > 1.5 * err, (what, err, err_of(wrong))


def test_capture_and_gbuffer_frames_agree(spheres, view):
    """Same surface point + same world direction -> same local direction, across seams too."""
    mi = mitsuba()
    gb = capture_gbuffer(spheres, view, objects=["sphere"])
    m = gb.object_index == 0
    uv = gb.uv[m]
    # Capture evaluates frames with eval_parameterization at a uv; the G-buffer takes the camera hit.
    shape = spheres.shapes["sphere"]
    if mi.variant().startswith("scalar"):
        sis = [shape.eval_parameterization(mi.Point2f(*map(float, p))) for p in uv]
        P = np.array([np.array(s.p).ravel() for s in sis])
        fr = [np.array([np.array(getattr(s.sh_frame, a)).ravel() for a in "stn"]) for s in sis]
        F = np.stack(fr)
    else:
        si = shape.eval_parameterization(mi.Point2f(mi.Float(uv[:, 0]), mi.Float(uv[:, 1])))
        assert np.array(si.is_valid()).all()
        P = np.array(si.p).reshape(3, -1).T
        F = np.stack([np.array(getattr(si.sh_frame, a)).reshape(3, -1).T for a in "stn"], 1)
    w = np.asarray(view.origin) - P
    w /= np.linalg.norm(w, axis=1, keepdims=True)
    local = np.einsum("pkc,pc->pk", F, w)
    ang = np.degrees(np.arccos(np.clip(np.sum(local * gb.view_dir[m], 1), -1, 1)))
    assert np.max(ang) < 0.1, np.max(ang)
    # Pixels next to a chart seam (uv jumps between horizontal neighbours on the sphere).
    both = m[:, 1:] & m[:, :-1]
    jump = np.linalg.norm(gb.uv[:, 1:] - gb.uv[:, :-1], axis=-1) > 0.1
    seam = np.zeros_like(m)
    seam[:, 1:] |= both & jump
    seam[:, :-1] |= both & jump
    assert seam.sum() >= 10  # the view crosses several seams
    assert np.max(ang[seam[m]]) < 0.1


def test_orbit_and_scene_camera(spheres):
    cams = orbit_cameras(spheres, n=4, width=40, height=30)
    assert len(cams) == 4
    for c in cams:
        gb = capture_gbuffer(spheres, c, objects=["sphere"])
        assert 0.05 < gb.coverage < 0.9  # the sphere is framed, not missed, not filling the view
    cam = Camera.from_scene(spheres)
    assert (cam.width, cam.height) == (160, 120) and abs(cam.fov - 40) < 1e-4


def test_teapot_builtins():
    from slfcl.capture.mesh import uv_problem
    from slfcl.capture.scenes import mesh_arrays
    s = load_scene("builtin:teapot", texels=48)
    assert "teapot" in s.objects and "light" not in s.objects and s.unwrapped == []
    v, f, uv, n = mesh_arrays(s.shapes["teapot"])
    assert uv_problem(uv, f, grid=512) is None  # 32 charts, packed without overlap
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    assert np.mean(np.sum(fn * n[f].mean(1), 1) > 0) > 0.99  # winding agrees with the outward normals
    rows, cols = s.atlas_shapes["teapot"]
    # Texels touched by the charts: ~2-4k at texels=48 (area 52.7 at 7.5 texels per unit).
    cover = np.zeros((rows, cols), bool)
    t = uv_to_texel(uv, (rows, cols))
    cover[t[:, 0], t[:, 1]] = True
    assert cover.sum() > 1000
    mi = mitsuba()
    assert s.shapes["teapot"].bsdf().__class__.__name__ != "" and mi.variant()
    g = load_scene("builtin:teapot-glossy", texels=(40, 40))
    assert g.atlas_shapes["teapot"] == (40, 40)
    _, f2, uv2, _ = mesh_arrays(g.shapes["teapot"])
    assert uv_problem(uv2, f2) is None and uv2.max() <= 1
    # A tiny capture of the teapot alone runs and sees light.
    slfs = capture_slf(g, objects=["teapot"], angular=(2, 2), spp=2, progress=False)
    assert slfs["teapot"].radiance[slfs["teapot"].mask].mean() > 0


def test_xml_scene_with_mesh_without_uvs(tmp_path):
    import trimesh
    trimesh.creation.box(extents=(1, 1, 1)).export(tmp_path / "box.ply")
    (tmp_path / "s.xml").write_text(textwrap.dedent("""
        <scene version="3.0.0">
          <integrator type="path"><integer name="max_depth" value="4"/></integrator>
          <emitter type="constant"><rgb name="radiance" value="1.0"/></emitter>
          <shape type="ply" id="box"><string name="filename" value="box.ply"/>
            <bsdf type="diffuse"/></shape>
          <shape type="sphere" id="ball"><point name="center" x="3" y="0" z="0"/></shape>
        </scene>"""))
    s = load_scene(tmp_path / "s.xml", texels=6)
    # The box is unwrapped (no UVs); the analytic sphere is tessellated on its own uv chart.
    assert s.objects == ["box", "ball"] and s.unwrapped == ["box"]
    slfs = capture_slf(s, objects=["box"], angular=(2, 2), spp=2, progress=False)
    b = slfs["box"]
    # A diffuse box under a white environment of radiance 1: outgoing radiance < 1, near 0.5..1.
    assert 0.3 < b.radiance[b.mask].mean() < 1.0
    assert load_scene(tmp_path / "s.xml", objects=["ball"]).objects == ["ball"]


def _bad_dict_zero_area():
    mi = mitsuba()
    from slfcl.capture.scenes import make_mesh
    v = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0]], float)  # collinear: zero area
    return {"type": "scene", "flat": make_mesh("flat", v, np.array([[0, 1, 2]]), None, None, {"type": "diffuse"}),
            "env": {"type": "constant"}} if mi else None


def test_bad_input_clear_errors(tmp_path, spheres):
    with pytest.raises(ValueError, match="does not exist"):
        load_scene(tmp_path / "nope.xml")
    bad = tmp_path / "bad.xml"
    bad.write_text("<scene version='3.0.0'><shape type='nosuchplugin'/>")
    with pytest.raises(ValueError, match="bad.xml could not be loaded"):
        load_scene(bad)
    with pytest.raises(ValueError, match="unknown object id 'teapot'"):
        capture_slf(spheres, objects=["teapot"], angular=(2, 2), spp=1, progress=False)
    with pytest.raises(ValueError, match="unknown built-in"):
        load_scene("builtin:nothing")
    with pytest.raises(ValueError, match="zero surface area"):
        load_scene(_bad_dict_zero_area())
    for kw in ({"angular": (0, 8)}, {"angular": (8, 0)}, {"spp": 0}):
        with pytest.raises(ValueError):
            capture_slf(spheres, progress=False, **{"angular": (2, 2), "spp": 1, **kw})
    with pytest.raises(ValueError, match="texels"):
        load_scene("builtin:spheres", texels=0)
    with pytest.raises(ValueError, match="fixed atlas"):
        load_scene("builtin:spheres", texels=(0, 4))
    with pytest.raises(ValueError, match="width"):
        Camera(width=0)
    with pytest.raises(ValueError, match="coincide"):
        Camera(origin=(0, 0, 0), target=(0, 0, 0))


def _cli(argv):
    from slfcl.cli.capture import register
    p = argparse.ArgumentParser()
    register(p.add_subparsers(dest="cmd"))
    a = p.parse_args(argv)
    return a.func(a)


def test_cli_capture_and_gbuffer(tmp_path):
    from slfcl.io import load_frame, load_gbuffer, load_slfs
    out = tmp_path / "slf.exr"
    assert _cli(["capture", "builtin:spheres", "-o", str(out), "--texels", "6", "--angular", "4x4", "--spp", "2",
                 "--quiet"]) == 0
    slfs = load_slfs(out)
    assert list(slfs) == ["sphere", "plane"] and slfs["sphere"].angular_shape == (4, 4)
    assert slfs["sphere"].meta["spp"] == 2
    g = tmp_path / "view.exr"
    assert _cli(["gbuffer", "builtin:spheres", "-o", str(g), "--texels", "6", "--orbit", "2", "--size", "24x16",
                 "--reference-spp", "4"]) == 0
    gb = load_gbuffer(tmp_path / "view_000.exr")
    assert gb.objects == list(slfs) and gb.shape == (16, 24) and gb.coverage > 0
    assert load_frame(tmp_path / "view_001_reference.exr").shape == (16, 24, 3)
    assert (tmp_path / "view_001_reference.png").exists()
    assert _cli(["gbuffer", "builtin:spheres", "-o", str(tmp_path / "c.exr"), "--texels", "6",
                 "--camera", "2,-2,1.5,0,0,0.4,40", "--size", "8x6"]) == 0
    assert json.loads(json.dumps(load_gbuffer(tmp_path / "c.exr").camera))["fov"] == 40


@pytest.mark.parametrize("argv", [
    ["capture", "builtin:spheres", "--angular", "0x8"],
    ["capture", "builtin:spheres", "--texels", "0"],
    ["capture", "builtin:spheres", "--objects", "nope"],
    ["capture", "missing.xml"],
    ["gbuffer", "builtin:spheres", "--size", "0x10"],
    ["gbuffer", "builtin:spheres", "--camera", "1,2,3"],
    ["gbuffer", "builtin:spheres", "--orbit", "0"],
])
def test_cli_bad_input_writes_nothing(tmp_path, argv):
    out = tmp_path / ("o.exr")
    with pytest.raises(ValueError):
        _cli(argv[:2] + ["-o", str(out)] + argv[2:])
    assert list(tmp_path.iterdir()) == []


def test_scalar_variant_agrees(tmp_path, captured):
    """The scalar_rgb fallback (no libLLVM 19) captures the same radiance within MC noise."""
    code = textwrap.dedent(f"""
        import numpy as np
        from slfcl.capture import load_scene, capture_slf
        s = load_scene('builtin:spheres', texels=(4, 4), objects=['plane'])
        slf = capture_slf(s, angular=(2, 2), spp=24, progress=False)['plane']
        np.save({str(tmp_path / 'scalar.npy')!r}, slf.radiance)
    """)
    env = dict(os.environ, SLFCL_MITSUBA_VARIANT="scalar_rgb")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, env=env)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "variant scalar_rgb" in r.stderr
    a = np.load(tmp_path / "scalar.npy")
    s = load_scene("builtin:spheres", texels=(4, 4), objects=["plane"])
    b = capture_slf(s, angular=(2, 2), spp=96, progress=False)["plane"].radiance
    assert a.shape == b.shape == (16, 2, 2, 3)
    assert np.allclose(a.mean((0, 1, 2)), b.mean((0, 1, 2)), rtol=0.1)
