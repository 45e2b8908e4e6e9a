"""`slfcl demo --quick`: the README's main job, end to end on the small built-in scene."""
import json
import os

import numpy as np
import pytest

import slfcl
from slfcl import container, io
from slfcl.cli import main
from slfcl.metrics import psnr_db, snr_db, tonemap
from slfcl.render import Renderer
from slfcl.scene import unpack_scene


def test_demo_quick_writes_everything_and_reuses_its_cache(runtime, tmp_path, capsys, mitsuba_extra):
    out = tmp_path / "demo"
    assert main(["demo", "--quick", "-q", "-o", str(out)]) == 0
    text = capsys.readouterr().out
    figures = json.loads((out / "figures.json").read_text())
    for name in ("compression_ratio", "snr_db", "psnr_vs_reference_db", "psnr_uncompressed_vs_reference_db",
                 "encode_s", "fps_kernel", "fps_wall"):
        assert f"{name}: " in text and np.isfinite(figures[name]), name
    assert figures["compression_ratio"] > 1 and figures["fps_kernel"] >= figures["fps_wall"] > 0
    head = next(i for i, ln in enumerate(text.splitlines()) if ln.split()[:2] == ["object", "texels"])
    row = text.splitlines()[head + 1].split()
    assert len(row) == 7 and row[3].endswith(":1") and float(row[3][:-2]) > 1, row   # the whole ratio, "43.9:1"
    # The compressed render is close to the uncompressed one, both against the path-traced frame.
    assert figures["psnr_vs_reference_db"] >= figures["psnr_uncompressed_vs_reference_db"] - 1.0
    rederive(out, figures)
    assert (out / "scene.slfc").is_file() and (out / "frame_000.exr").is_file() and (out / "frame_000.png").is_file()
    side = out / "side_by_side_000.png"
    assert side.is_file() and side.stat().st_size > 1000
    from matplotlib.image import imread
    from slfcl.demo import MIN_PANEL_WIDTH
    h, w = imread(side).shape[:2]                 # three labelled panels of a readable size (96x72 upscaled)
    assert w >= 3 * 0.9 * MIN_PANEL_WIDTH and h >= 0.9 * MIN_PANEL_WIDTH * 72 / 96, (w, h)
    frame = io.load_frame(out / "frame_000.exr")
    assert frame.shape == (72, 96, 3) and np.all(np.isfinite(frame)) and frame.max() > 0
    # Second run: the capture and the views come from the cache; the objects encoded in this
    # process one after the other make the file the parallel encode made.
    first = (out / "scene.slfc").read_bytes()
    assert figures["encode_jobs"] == min(2, os.cpu_count() or 1, len(unpack_scene(container.load(out / "scene.slfc"))))
    assert main(["demo", "--quick", "-q", "--jobs", "1", "-o", str(out)]) == 0
    assert "from the cache" in capsys.readouterr().out
    assert json.loads((out / "figures.json").read_text())["encode_jobs"] == 1
    assert (out / "scene.slfc").read_bytes() == first


def rederive(out, figures):
    """The headline figures again, from the files the demo wrote and its cached capture alone:
    the frame is the render of scene.slfc; PSNRs (tone-mapped, object pixels) of that frame and
    of the uncompressed render against the reference; SNR and ratio of scene.slfc."""
    cache = out / "cache"
    (slf_path,) = cache.glob("slf_*.exr")
    (view_path,) = cache.glob("view_*_000.exr")
    (ref_path,) = cache.glob("reference_*_000.exr")
    slfs, gb, ref = io.load_slfs(slf_path), io.load_gbuffer(view_path), io.load_frame(ref_path)
    scene_bytes = (out / "scene.slfc").read_bytes()
    parts = unpack_scene(container.load(out / "scene.slfc"))
    frame = io.load_frame(out / "frame_000.exr")
    compressed = Renderer(parts).render(gb)
    assert np.array_equal(frame, compressed)                 # the written frame is the compressed render
    fg = gb.object_index >= 0
    p_eob = psnr_db(tonemap(ref)[fg], tonemap(frame)[fg])
    p_raw = psnr_db(tonemap(ref)[fg], tonemap(Renderer(slfs).render(gb))[fg])
    assert figures["psnr_vs_reference_db"] == pytest.approx(p_eob, abs=1e-6)
    assert figures["psnr_uncompressed_vs_reference_db"] == pytest.approx(p_raw, abs=1e-6)
    assert p_eob != pytest.approx(p_raw, abs=1e-3)           # the two figures measure different renders
    dec = {k: slfcl.decode(v) for k, v in parts.items()}
    a = np.concatenate([s.radiance[s.mask].ravel() for s in slfs.values()])
    b = np.concatenate([dec[k].radiance[s.mask].ravel() for k, s in slfs.items()])
    assert figures["snr_db"] == pytest.approx(snr_db(a, b), abs=1e-6)
    assert figures["compression_ratio"] == pytest.approx(sum(s.nbytes for s in slfs.values()) / len(scene_bytes))


def test_demo_synthetic_needs_no_renderer(runtime, tmp_path, capsys):
    assert main(["demo", "--quick", "--synthetic", "-q", "-o", str(tmp_path)]) == 0
    figures = json.loads((tmp_path / "figures.json").read_text())
    assert figures["psnr_vs_reference_db"] is None and figures["psnr_vs_uncompressed_db"] > 25
