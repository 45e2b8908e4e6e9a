"""`slfcl demo --quick`: the README's main job, end to end on the small built-in scene."""
import json

import numpy as np
import pytest

from slfcl import io
from slfcl.cli import main


def test_demo_quick_writes_everything_and_reuses_its_cache(runtime, tmp_path, capsys):
    pytest.importorskip("mitsuba", reason="the capture extra is not installed")
    out = tmp_path / "demo"
    assert main(["demo", "--quick", "-q", "-o", str(out)]) == 0
    text = capsys.readouterr().out
    figures = json.loads((out / "figures.json").read_text())
    for name in ("compression_ratio", "snr_db", "psnr_vs_reference_db", "psnr_uncompressed_vs_reference_db",
                 "encode_s", "fps_kernel", "fps_wall"):
        assert f"{name}: " in text and np.isfinite(figures[name]), name
    assert figures["compression_ratio"] > 1 and figures["fps_kernel"] >= figures["fps_wall"] > 0
    # The compressed render is close to the uncompressed one, both against the path-traced frame.
    assert figures["psnr_vs_reference_db"] >= figures["psnr_uncompressed_vs_reference_db"] - 1.0
    assert (out / "scene.slfc").is_file() and (out / "frame_000.exr").is_file() and (out / "frame_000.png").is_file()
    side = out / "side_by_side_000.png"
    assert side.is_file() and side.stat().st_size > 1000
    frame = io.load_frame(out / "frame_000.exr")
    assert frame.shape == (72, 96, 3) and np.all(np.isfinite(frame)) and frame.max() > 0
    # Second run: the capture and the views come from the cache.
    assert main(["demo", "--quick", "-q", "-o", str(out)]) == 0
    assert "from the cache" in capsys.readouterr().out


def test_demo_synthetic_needs_no_renderer(runtime, tmp_path, capsys):
    assert main(["demo", "--quick", "--synthetic", "-q", "-o", str(tmp_path)]) == 0
    figures = json.loads((tmp_path / "figures.json").read_text())
    assert figures["psnr_vs_reference_db"] is None and figures["psnr_vs_uncompressed_db"] > 25
