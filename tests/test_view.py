"""slfcl view in a real headless Chromium (Debian's chromium driven by Playwright; WebGL2 through
its software rasteriser where there is no GPU): the deferred mode against the OpenCL Renderer on
the same G-buffer (relative L2), the orbit view against `slfcl render`'s frame of Mitsuba's
G-buffer from the same camera (image PSNR over object pixels), the exported folder served by
another server, and the errors a user sees. Never skipped: a missing browser is a failure."""
import json
import os
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest

import slfcl
from slfcl import io, metrics
from slfcl.cli import main
from slfcl.gbuffer import GBuffer
from slfcl.render import Renderer
from slfcl.scene import pack_scene, unpack_scene
from slfcl.synthetic import glossy_slf
from slfcl.view import browser, export
from slfcl.view.server import ViewServer

EOB = dict(n_clusters=2, n_exemplars=4, train_sparsity=8, tolerance=0.03, max_iter=4, random_state=0)


@pytest.fixture(scope="module")
def chromium():
    with browser.browser() as b:
        yield b


def _slfs(rng, shapes, m=(8, 8), channels=3):
    """Synthetic SLFs of awkward atlas sizes, a tenth of their texels off the charts."""
    return {name: glossy_slf(rows=r, cols=c, m1=m[0], m2=m[1], channels=channels, seed=int(rng.integers(1 << 30)),
                             invalid_fraction=0.1) for name, (r, c) in shapes.items()}


def _encode(kind, slfs):
    if kind == "raw":
        return dict(slfs)
    if kind.startswith("eob-blocks"):       # the lid in 2 x 2 blocks beside a body of texels alone
        gamma = 1.0 if kind.endswith("-linear") else 1 / 3
        return {k: slfcl.EOBCodec(**EOB, gamma=gamma, block=2 if k == "lid" else 1).encode(s) for k, s in slfs.items()}
    codec = {"eob": slfcl.EOBCodec(**EOB), "eob-linear": slfcl.EOBCodec(**EOB, gamma=1.0),
             "cpca": slfcl.get_codec({"id": "cpca", "n_clusters": 2, "n_components": 3})}[kind]
    return {k: codec.encode(s) for k, s in slfs.items()}


def _rel_l2(out, ref):
    ref = np.asarray(ref, np.float64)
    assert np.linalg.norm(ref) > 0
    return float(np.linalg.norm(np.asarray(out, np.float64) - ref) / np.linalg.norm(ref))


def _open(chromium, files, query="", **kw):
    srv = ViewServer(files).start()
    try:
        page = browser.open_view(chromium, srv.url + "index.html" + query, **kw)
    except BaseException:
        srv.stop()
        raise
    return srv, page


@pytest.mark.parametrize("kind", ["eob", "eob-linear", "cpca", "raw", "eob-gray", "raw-gray", "eob-blocks",
                                  "eob-blocks-linear", "eob-blocks-gray"])
def test_deferred_matches_the_renderer(chromium, rng, random_gbuffer, runtime, kind):
    """Per pixel of a random G-buffer (texel edges, atlas corners, grazing, below-horizon and pole
    directions, background, an object the file lacks): the page's frame is the Renderer's within
    float32 rounding; for EOB and CPCA also at a level of detail; a file coded in blocks beside one
    of texels alone too (the shader's SEGMENTS)."""
    gray = kind.endswith("-gray")
    objects = _encode(kind.removesuffix("-gray"), _slfs(rng, {"lid": (11, 13), "body": (7, 5)}, (7, 9) if gray else (8, 8),
                                                      channels=1 if gray else 3))
    gb = random_gbuffer(rng, 23, 37, ["body", "lid", "absent"])
    renderer = Renderer(objects)
    with pytest.warns(UserWarning, match="absent"):
        ref = renderer.render(gb)
    if kind.startswith("eob-blocks"):
        assert renderer.shader.defines == {"SEGMENTS": 1}
    srv, page = _open(chromium, export.build([("a.slfc", objects, None)], gbuffer=gb), "?hud=0")
    try:
        img = browser.read_linear(page)
        assert img.shape == (23, 37, 4) and ref.shape[2] == (1 if gray else 3)
        assert _rel_l2(img[..., :ref.shape[2]], ref) < 1e-3
        if gray:                                            # one channel shows grey
            np.testing.assert_array_equal(img[..., 1], img[..., 0])
        # alpha: the pane's object slot + 1 where the G-buffer sees one of its objects
        slot = np.array([renderer.names.index(o) if o in renderer.names else -1 for o in gb.objects] + [-1])
        np.testing.assert_array_equal(img[..., 3], slot[gb.object_index] + 1)
        if not kind.startswith("raw"):
            page.evaluate("window.slfcl.setLod(2)")
            with pytest.warns(UserWarning):
                ref2 = renderer.render(gb, lod=2)
            assert _rel_l2(ref2, ref) > 1e-2             # the level of detail changes the frame
            assert _rel_l2(browser.read_linear(page)[..., :ref.shape[2]], ref2) < 1e-3
    finally:
        page.close()
        srv.stop()


def test_atlas_preview(chromium, rng, runtime):
    """mode=atlas: an object's atlas, each pixel its uv's light field towards one direction, is
    the Renderer's frame of the G-buffer that says so (uv at the pixel centres, one direction)."""
    objects = _encode("eob", _slfs(rng, {"a": (5, 4), "b": (7, 6)}))
    d = rng.normal(size=3)
    d[2] = abs(d[2])
    d /= np.linalg.norm(d)
    scale = 4          # even: no pixel centre on a texel centre, where an off-chart texel's weight-0
                       # neighbours (left out) and weight-1e-8 ones (renormalised to all) part ways
    srv, page = _open(chromium, export.build([("a.slfc", objects, None)], gbuffer=None, glb=_tiny_glb()),
                      f"?hud=0&mode=atlas&object=b&scale={scale}&dir={','.join(map(str, d))}")
    try:
        img = browser.read_linear(page)
        h, w = 7 * scale, 6 * scale
        assert img.shape == (h, w, 4)
        uv = np.stack(np.meshgrid((np.arange(w) + 0.5) / w, (np.arange(h) + 0.5) / h), axis=-1)
        gb = GBuffer(np.ones((h, w), int), uv, np.tile(d, (h, w, 1)), ["a", "b"])
        assert _rel_l2(img[..., :3], Renderer(objects).render(gb)) < 1e-3
        np.testing.assert_array_equal(img[..., 3], 2)
        page.mouse.move(5, 5)                  # dragging turns the direction: another slice
        page.mouse.down()
        page.mouse.move(15, 12, steps=2)
        page.mouse.up()
        page.evaluate("window.slfcl.render()")
        assert np.abs(browser.read_linear(page)[..., :3] - img[..., :3]).max() > 1e-3
    finally:
        page.close()
        srv.stop()


def _tiny_glb():
    import trimesh
    from slfcl.view import gltf
    m = trimesh.creation.box()
    return gltf.glb_bytes({"a": (m.vertices, m.faces, np.zeros((len(m.vertices), 2)), None)})


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_http(url, timeout=20):
    t0 = time.time()
    while True:
        try:
            return urllib.request.urlopen(url, timeout=2).read()
        except OSError:
            if time.time() - t0 > timeout:
                raise
            time.sleep(0.1)


def test_export_served_by_another_server(chromium, rng, random_gbuffer, runtime, tmp_path):
    """`slfcl view --export DIR --gbuffer view.exr`: `python -m http.server` in DIR serves it as it
    is, and index.html?hud=0 shows only the canvas, at the G-buffer's size, with the deferred frame."""
    objects = _encode("eob", _slfs(rng, {"obj": (9, 10)}))
    slfcl.save(tmp_path / "a.slfc", pack_scene(objects))
    gb = random_gbuffer(rng, 19, 29, ["obj"])
    io.save_gbuffer(tmp_path / "view.exr", gb)
    out = tmp_path / "site"
    assert main(["view", str(tmp_path / "a.slfc"), "--gbuffer", str(tmp_path / "view.exr"), "--export", str(out)]) == 0
    assert (out / "index.html").is_file() and (out / "data" / "view.json").is_file()
    port = _free_port()
    proc = subprocess.Popen([sys.executable, "-m", "http.server", str(port), "--bind", "127.0.0.1"], cwd=out,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        _wait_http(f"http://127.0.0.1:{port}/index.html")
        page = browser.open_view(chromium, f"http://127.0.0.1:{port}/index.html?hud=0")
        assert browser.page_error(page) is None
        assert page.evaluate("[...document.querySelectorAll('canvas')].map(c => [c.width, c.height])") == [[29, 19]]
        box = page.locator("canvas").bounding_box()
        assert (box["x"], box["y"], box["width"], box["height"]) == (0, 0, 29, 19)
        assert not page.locator("#hud").is_visible()
        ref = Renderer(objects).render(gb)
        assert _rel_l2(browser.read_linear(page)[..., :3], ref) < 1e-3
        page.close()
    finally:
        proc.terminate()
        proc.wait(10)


def test_codec_without_shader_shows_decoded(chromium, rng, random_gbuffer, runtime, tmp_path):
    """A file of a codec without a shader (SH) is decoded and shaded raw, and says so."""
    slfs = _slfs(rng, {"obj": (7, 6)})
    sh = {k: slfcl.get_codec({"id": "sh", "order": 3}).encode(s) for k, s in slfs.items()}
    slfcl.save(tmp_path / "sh.slfc", pack_scene(sh))
    gb = random_gbuffer(rng, 9, 14, ["obj"])
    site = export.view_files([tmp_path / "sh.slfc"], gbuffer=gb)
    manifest = json.loads(site["data/view.json"])
    assert manifest["panes"][0]["codec"] == "raw" and "(sh, decoded)" in manifest["panes"][0]["label"]
    ref = Renderer({k: slfcl.decode(b) for k, b in sh.items()}).render(gb)
    srv, page = _open(chromium, site, "?hud=0")
    try:
        assert _rel_l2(browser.read_linear(page)[..., :3], ref) < 1e-3
    finally:
        page.close()
        srv.stop()


def test_command_serves_the_page(rng, random_gbuffer, tmp_path):
    """Without --export the command serves the page on 127.0.0.1 until stopped."""
    objects = _encode("eob", _slfs(rng, {"obj": (6, 7)}))
    slfcl.save(tmp_path / "a.slfc", pack_scene(objects))
    io.save_gbuffer(tmp_path / "view.exr", random_gbuffer(rng, 5, 6, ["obj"]))
    proc = subprocess.Popen([sys.executable, "-c", "import sys; from slfcl.cli import main; sys.exit(main())", "view", str(tmp_path / "a.slfc"), "--gbuffer",
                             str(tmp_path / "view.exr"), "--port", "0"], stdout=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline()
        assert "serving on http://127.0.0.1:" in line, line
        url = line.split("serving on ")[1].split()[0]
        assert b"viewer.js" in _wait_http(url)
        manifest = json.loads(_wait_http(url.rsplit("/", 1)[0] + "/data/view.json"))
        assert manifest["gbuffer"]["width"] == 6 and manifest["panes"][0]["codec"] == "eob"
    finally:
        proc.terminate()
        proc.wait(10)
        proc.stdout.close()


def test_orbit_view_matches_render(chromium, mitsuba_extra, rng, runtime, tmp_path):
    """The rasterised view of builtin:spheres (an xatlas-unwrapped sphere with vertex normals, a
    plane without) from the G-buffer's camera against `slfcl render`'s frame of Mitsuba's
    G-buffer, EOB and CPCA side by side: >= 40 dB image PSNR over the object pixels; then the
    orbit camera moves."""
    from slfcl.capture import Camera, capture_gbuffer, load_scene
    scene = load_scene("builtin:spheres", texels=12)
    slfs = _slfs(rng, scene.atlas_shapes)
    files = {}
    for kind in ("eob", "cpca"):
        files[kind] = tmp_path / f"{kind}.slfc"
        slfcl.save(files[kind], pack_scene(_encode(kind, slfs)))
    cam = Camera((2.2, -2.6, 1.6), (0, 0, 0.4), (0, 0, 1), 40, 320, 240)
    gb = capture_gbuffer(scene, cam, objects=list(slfs))
    site = export.view_files([files["eob"], files["cpca"]], scene="builtin:spheres", texels=12)
    q = f"?mode=orbit&w=320&h=240&camera={','.join(str(x) for x in (*cam.origin, *cam.target, cam.fov))}"
    srv, page = _open(chromium, site, q, width=1000, height=500)
    try:
        assert browser.page_error(page) is None
        frames = []
        io.save_gbuffer(tmp_path / "view.exr", gb)
        for k, kind in enumerate(("eob", "cpca")):
            assert main(["render", str(files[kind]), "--gbuffer", str(tmp_path / "view.exr"),
                         "-o", str(tmp_path / f"{kind}_frame.exr")]) == 0
            ref = io.load_frame(tmp_path / f"{kind}_frame.exr")
            img = browser.read_linear(page, k)
            frames.append(img)
            slot = np.where(img[..., 3] >= 1, img[..., 3] - 1, -1).astype(int)
            seen = (gb.object_index >= 0) | (slot >= 0)
            assert seen.mean() > 0.3
            # the rasteriser's fixed-point coverage disagrees with ray casting at a few silhouette pixels
            assert np.mean(slot[seen] != gb.object_index[seen]) < 2e-3
            psnr = metrics.psnr_db(metrics.tonemap(ref)[seen], metrics.tonemap(img[..., :3])[seen])
            print(f"{kind}: {psnr:.2f} dB over {seen.sum()} object pixels")
            assert psnr >= 40
        labels = page.locator(".label").all_inner_texts()
        assert len(labels) == 2 and all("fps" in t and "ms" in t for t in labels), labels
        before = page.evaluate("window.slfcl.camera.origin")
        page.mouse.move(200, 150)
        page.mouse.down()
        page.mouse.move(260, 170, steps=3)
        page.mouse.up()
        page.evaluate("window.slfcl.render()")
        after = page.evaluate("window.slfcl.camera.origin")
        assert np.linalg.norm(np.subtract(after, before)) > 1e-2
        assert np.abs(browser.read_linear(page, 0)[..., :3] - frames[0][..., :3]).max() > 1e-2
    finally:
        page.close()
        srv.stop()


# ------------------------------------------------------------------------------------- errors

def _cli(argv, capsys):
    code = main([str(a) for a in argv])
    err = capsys.readouterr().err
    return code, err


def test_command_errors(rng, random_gbuffer, tmp_path, capsys, mitsuba_extra):
    """A corrupt file, a mesh without UVs, a scene at the wrong --texels, nothing to show: one line
    on stderr, exit code 2, no folder written."""
    objects = _encode("eob", _slfs(rng, {"obj": (6, 7)}))
    good = tmp_path / "a.slfc"
    slfcl.save(good, pack_scene(objects))
    io.save_gbuffer(tmp_path / "view.exr", random_gbuffer(rng, 5, 6, ["obj"]))
    raw = bytearray(good.read_bytes())
    raw[len(raw) // 2] ^= 0x5A
    bad = tmp_path / "bad.slfc"
    bad.write_bytes(bytes(raw))
    out = tmp_path / "site"
    code, err = _cli(["view", bad, "--gbuffer", tmp_path / "view.exr", "--export", out], capsys)
    assert code == 2 and err.count("\n") == 1 and "slfcl view: error:" in err and "Traceback" not in err
    assert not out.exists()
    (tmp_path / "nouv.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    code, err = _cli(["view", good, "--scene", tmp_path / "nouv.obj", "--export", out], capsys)
    assert code == 2 and "no UVs" in err and err.count("\n") == 1, err
    assert not out.exists()
    code, err = _cli(["view", good, "--export", out], capsys)
    assert code == 2 and "--gbuffer" in err
    code, err = _cli(["view", good, "--gbuffer", tmp_path / "view.exr", "--camera", "1,2,3", "--export", out], capsys)
    assert code == 2 and "7 numbers" in err
    sph = _encode("eob", _slfs(rng, {"sphere": (3, 4)}))
    slfcl.save(tmp_path / "s.slfc", pack_scene(sph))
    code, err = _cli(["view", tmp_path / "s.slfc", "--scene", "builtin:spheres", "--texels", "12", "--export", out], capsys)
    assert code == 2 and "3x4 atlas" in err and "--texels" in err, err
    code, err = _cli(["view", good, "--scene", "builtin:spheres", "--texels", "12", "--export", out], capsys)
    assert code == 2 and "'obj'" in err and "sphere" in err, err
    assert not out.exists()


def test_page_errors(chromium, rng, random_gbuffer):
    """No WebGL2, a damaged table, a mesh without UVs, a lost context: one clear message on the
    page, no canvas."""
    objects = _encode("eob", _slfs(rng, {"obj": (6, 7)}))
    files = export.build([("a.slfc", objects, None)], gbuffer=random_gbuffer(rng, 5, 6, ["obj"]))
    no_webgl2 = "HTMLCanvasElement.prototype.getContext = function () { return null; };"
    cases = [(files, no_webgl2, "no WebGL2")]
    damaged = dict(files)
    damaged["data/pane0/coefs.bin"] = files["data/pane0/coefs.bin"][:-16]
    cases.append((damaged, None, "data/pane0/coefs.bin"))
    import trimesh
    glb = trimesh.Scene({"obj": trimesh.creation.box()}).export(file_type="glb")
    cases.append((export.build([("a.slfc", objects, None)], glb=glb), None, "has no UVs"))
    lose = ("const t = setInterval(() => { if (window.slfcl && window.slfcl.ready) { clearInterval(t);"
            " document.querySelector('canvas').getContext('webgl2').getExtension('WEBGL_lose_context').loseContext(); } }, 50);")
    cases.append((files, lose, "dropped this page's WebGL2 context"))
    for site, init, message in cases:
        srv, page = _open(chromium, site, init_script=init)
        try:
            page.wait_for_function("window.slfcl.error !== null", timeout=20000)
            err = browser.page_error(page)
            assert err is not None and message in err, err
            assert page.locator("#error").is_visible() and message in page.locator("#error").inner_text()
            assert all(not c.is_visible() for c in page.locator("canvas").all())
        finally:
            page.close()
            srv.stop()


def test_mesh_file_and_uncompressed_slf(chromium, mitsuba_extra, rng, runtime, tmp_path):
    """`slfcl view coded.slfc raw.npz --scene tent.obj`: a plain OBJ with UVs (Mitsuba's uv
    convention, as a capture of it) and an uncompressed SLF file shaded raw, side by side; each
    pane's orbit view against the Renderer on Mitsuba's G-buffer of the same mesh."""
    from slfcl.capture import Camera, capture_gbuffer, load_scene
    from slfcl.view import gltf
    obj = tmp_path / "tent.obj"
    obj.write_text("v -1 -1 0\nv 1 -1 0\nv 1 1 0.6\nv -1 1 0.6\nv 0 0 0.9\n"
                   "vt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\nvt 0.45 0.55\n"
                   "f 1/1 2/2 5/5\nf 2/2 3/3 5/5\nf 3/3 4/4 5/5\nf 4/4 1/1 5/5\n")
    slfs = {"tent": _slfs(rng, {"tent": (9, 11)})["tent"]}
    io.save_slfs(tmp_path / "raw.npz", slfs)
    slfcl.save(tmp_path / "coded.slfc", pack_scene(_encode("eob", slfs)))
    out = tmp_path / "site"
    assert main(["view", str(tmp_path / "coded.slfc"), str(tmp_path / "raw.npz"), "--scene", str(obj),
                 "--camera", "0.5,-2,1.5,0,0,0.2,35", "--export", str(out)]) == 0
    manifest = json.loads((out / "data" / "view.json").read_text())
    assert [p["codec"] for p in manifest["panes"]] == ["eob", "raw"] and manifest["geometry"]
    assert manifest["camera"] == {"origin": [0.5, -2, 1.5], "target": [0, 0, 0.2], "up": [0, 0, 1], "fov": 35}
    scene = load_scene(gltf.mesh_file_scene(obj))
    cam = Camera((0.4, -3.0, 2.5), (0, 0, 0.3), (0, 0, 1), 45, 320, 240)
    gb = capture_gbuffer(scene, cam, objects=["tent"])
    files = {str(p.relative_to(out)): p.read_bytes() for p in out.rglob("*") if p.is_file()}
    q = f"?mode=orbit&w=320&h=240&camera={','.join(str(x) for x in (*cam.origin, *cam.target, cam.fov))}"
    srv, page = _open(chromium, files, q, width=700, height=300)
    try:
        for k, objects in enumerate((unpack_scene(slfcl.load(tmp_path / "coded.slfc")), slfs)):
            ref = Renderer(objects).render(gb)
            img = browser.read_linear(page, k)
            seen = (gb.object_index >= 0) | (img[..., 3] >= 1)
            both = (gb.object_index >= 0) & (img[..., 3] >= 1)
            assert both.mean() > 0.2
            # The bright tent on black: the few silhouette pixels the rasteriser's coverage gives
            # to the other side weigh ~40 dB here, so they are bounded apart and the shading is
            # judged where both frames see the tent.
            assert (seen & ~both).sum() / seen.sum() < 1e-3
            psnr = metrics.psnr_db(metrics.tonemap(ref)[both], metrics.tonemap(img[..., :3])[both])
            print(f"pane {k}: {psnr:.2f} dB over the {both.sum()} pixels both see ({(seen & ~both).sum()} others)")
            assert psnr >= 45
    finally:
        page.close()
        srv.stop()
