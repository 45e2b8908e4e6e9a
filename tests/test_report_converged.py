"""``slfcl report --converged``: codecs judged against the render of a converged SLF, from files."""
import json

import numpy as np
import pytest

from slfcl import io
from slfcl.cli import main
from slfcl.metrics import psnr_db, tonemap
from slfcl.render import Renderer
from slfcl.synthetic import glossy_slf


@pytest.fixture
def files(tmp_path, rng, random_gbuffer):
    clean = glossy_slf(9, 11, 8, 8, seed=3)
    noisy = clean.with_radiance((clean.radiance * rng.lognormal(0, 0.3, clean.radiance.shape)).astype(np.float32))
    clean.name = noisy.name = "o"
    io.save_slfs(tmp_path / "in.npz", {"o": noisy})
    io.save_slfs(tmp_path / "ref.npz", {"o": clean})
    gb = random_gbuffer(rng, 23, 29, ["o"])
    io.save_gbuffer(tmp_path / "view.exr", gb)
    return tmp_path, noisy, clean, gb


def test_report_converged_judges_against_the_converged_render(runtime, files, capsys):
    tmp, noisy, clean, gb = files
    rc = main(["report", str(tmp / "in.npz"), "--converged", str(tmp / "ref.npz"), "--gbuffer", str(tmp / "view.exr"),
               "--codecs", "eob,sh", "--budgets", "10", "--repeat", "1", "-q", "-o", str(tmp / "out")])
    assert rc == 0
    res = json.loads((tmp / "out" / "converged.json").read_text())
    assert "eob_minus_best_other_db@10" in (tmp / "out" / "converged.md").read_text()
    # The uncompressed row re-derived here: the input's render against the converged render.
    row = next(r for r in res["rows"] if r["codec"] == "input")
    fg = gb.object_index >= 0
    want = psnr_db(tonemap(Renderer({"o": clean}).render(gb))[fg], tonemap(Renderer({"o": noisy}).render(gb))[fg])
    assert abs(row["image_psnr_db"] - want) < 1e-3, (row["image_psnr_db"], want)
    eob = next(r for r in res["rows"] if r["codec"] == "eob")
    assert abs(eob["ratio"] - 10) / 10 <= 0.02 or eob["status"].startswith("budget not reached")


def test_report_converged_bad_input(files):
    tmp, *_ = files
    with pytest.raises(ValueError, match="needs the --gbuffer"):
        from slfcl.cli.report import cmd_converged
        import argparse
        cmd_converged(argparse.Namespace(gbuffer=None, budgets="10", input="x", converged="y"))
    assert main(["report", str(tmp / "in.npz"), "--converged", str(tmp / "ref.npz"), "--gbuffer",
                 str(tmp / "view.exr"), "--budgets", "4000B", "-o", str(tmp / "o2")]) == 2
    assert not (tmp / "o2" / "converged.md").exists()
