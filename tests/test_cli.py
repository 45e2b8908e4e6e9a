"""The command line on bad input: one clear line on stderr, exit code 2, no traceback, and no
output file (not even a partial or temporary one)."""
import os
import subprocess
import sys

import numpy as np
import pytest

from slfcl import container
from slfcl.cli import main
from slfcl.synthetic import glossy_slf

FAST = ["-q", "--clusters", "2", "--exemplars", "2", "--sparsity", "4", "--max-iter", "2"]


def run(argv, capsys):
    """-> (exit code, stdout, stderr) of ``slfcl argv`` run in this process."""
    try:
        rc = main([str(a) for a in argv])
    except SystemExit as e:   # argparse exits by itself
        rc = e.code
    out, err = capsys.readouterr()
    return rc, out, err


def assert_one_line_error(rc, err, *words):
    assert rc == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert "Traceback" not in err and "error" in lines[0]
    for w in words:
        assert w in lines[0], (w, lines[0])


@pytest.fixture(scope="module")
def good_npy(tmp_path_factory):
    p = tmp_path_factory.mktemp("in") / "scene.npy"
    np.save(p, glossy_slf(rows=3, cols=5, m1=4, m2=4, seed=2, black_fraction=0).radiance)
    return p


@pytest.fixture(scope="module")
def good_slfc(runtime, good_npy, tmp_path_factory):
    out = tmp_path_factory.mktemp("enc") / "scene.slfc"
    assert main(["encode", str(good_npy), "-o", str(out)] + FAST) == 0
    return out


def test_round_trip_works(runtime, good_npy, good_slfc, tmp_path, capsys):
    import re

    import slfcl
    from slfcl import io
    from slfcl.metrics import snr_db
    capsys.readouterr()
    rc, out, err = run(["decode", good_slfc, "-o", tmp_path / "back.npy"], capsys)
    assert rc == 0 and (tmp_path / "back.npy").is_file(), err
    # What was written is the library's decode of the file, and close to the original.
    (back,) = io.load_slfs(tmp_path / "back.npy").values()
    orig = np.load(good_npy)
    assert np.array_equal(back.radiance, slfcl.decode(good_slfc.read_bytes()).radiance)
    snr = snr_db(orig, back.radiance)
    assert back.radiance.shape == orig.shape and snr > 25, snr
    rc, out, err = run(["info", good_slfc, "--original", good_npy], capsys)
    assert rc == 0, err
    said = re.search(r"SNR (\S+) dB", out)
    assert said and float(said.group(1)) == round(snr, 3), out
    said = re.search(r"ratio (\S+):1", out)
    assert said and float(said.group(1)) == round(orig.nbytes / good_slfc.stat().st_size, 2), out


@pytest.mark.parametrize("what,make,words", [
    ("nan", lambda r: np.where(np.arange(r.size).reshape(r.shape) == 17, np.nan, r).astype(np.float32),
     ["NaN", "texel 0"]),
    ("negative", lambda r: np.where(np.arange(r.size).reshape(r.shape) == 5 * 48 + 2, -1.0, r).astype(np.float32),
     ["negative", "texel 5"]),
    ("inf", lambda r: np.where(np.arange(r.size).reshape(r.shape) == 100, np.inf, r).astype(np.float32),
     ["infinite"]),
    ("float64", lambda r: r.astype(np.float64), ["float32", "bad.npy"]),
    ("rank3", lambda r: r[..., 0], ["rank 3", "bad.npy"]),
    ("channels2", lambda r: r[..., :2], ["C = 1 or 3"]),
])
def test_encode_bad_npy(runtime, tmp_path, capsys, what, make, words):
    r = glossy_slf(rows=2, cols=4, m1=4, m2=4, seed=1, black_fraction=0).radiance
    src = tmp_path / "bad.npy"
    np.save(src, make(r))
    out = tmp_path / "out.slfc"
    rc, _, err = run(["encode", src, "-o", out] + FAST, capsys)
    assert_one_line_error(rc, err, *words)
    assert sorted(os.listdir(tmp_path)) == ["bad.npy"]          # no output, no temporary file


def test_encode_unreadable_inputs(tmp_path, capsys):
    out = tmp_path / "out.slfc"
    rc, _, err = run(["encode", tmp_path / "missing.npy", "-o", out], capsys)
    assert_one_line_error(rc, err, "missing.npy", "no such file")
    (tmp_path / "junk.npy").write_bytes(b"not a numpy file at all")
    rc, _, err = run(["encode", tmp_path / "junk.npy", "-o", out], capsys)
    assert_one_line_error(rc, err, "junk.npy")
    rc, _, err = run(["encode", tmp_path / "scene.txt", "-o", out], capsys)
    assert_one_line_error(rc, err, "unknown SLF file type")
    assert sorted(os.listdir(tmp_path)) == ["junk.npy"]


@pytest.mark.parametrize("opts,words", [
    (["--clusters", "0"], ["n_clusters"]),
    (["--exemplars", "0"], ["n_exemplars"]),
    (["--tolerance", "-0.1"], ["tolerance"]),
    (["--tolerance", "nan"], ["tolerance"]),
    (["--train-fraction", "0"], ["train_fraction"]),
    (["--train-fraction", "1.5"], ["train_fraction"]),
    (["--sparsity", "17"], ["train_sparsity = 17", "m1*m2 = 16"]),
    (["--clusters", "abc"], ["--clusters", "invalid int"]),
    (["--threshold", "rms"], ["--threshold", "invalid choice"]),
    (["--no-such-option"], ["unrecognized"]),
])
def test_encode_bad_options(good_npy, tmp_path, capsys, opts, words):
    out = tmp_path / "out.slfc"
    rc, _, err = run(["encode", good_npy, "-o", out, "-q"] + opts, capsys)
    assert_one_line_error(rc, err, *words)
    assert os.listdir(tmp_path) == []


def test_encode_into_a_missing_folder_or_a_directory(runtime, good_npy, tmp_path, capsys):
    rc, _, err = run(["encode", good_npy, "-o", tmp_path / "nope" / "out.slfc"] + FAST, capsys)
    assert_one_line_error(rc, err)
    (tmp_path / "d.slfc").mkdir()
    rc, _, err = run(["encode", good_npy, "-o", tmp_path / "d.slfc"] + FAST, capsys)
    assert_one_line_error(rc, err)
    assert os.listdir(tmp_path) == ["d.slfc"] and os.listdir(tmp_path / "d.slfc") == []


def damaged_files(good_slfc, folder):
    data = good_slfc.read_bytes()
    flip = bytearray(data)
    flip[len(data) // 2] ^= 0x10
    out = {"truncated.slfc": data[: len(data) // 3], "flipped.slfc": bytes(flip), "empty.slfc": b"",
           "foreign.slfc": b"\x89PNG\r\n\x1a\n" + bytes(64), "tiny.slfc": data[:20]}
    for name, b in out.items():
        (folder / name).write_bytes(b)
    return list(out)


def test_decode_and_info_of_damaged_files(runtime, good_slfc, tmp_path, capsys):
    names = damaged_files(good_slfc, tmp_path)
    for name in names:
        rc, _, err = run(["decode", tmp_path / name, "-o", tmp_path / "back.npy"], capsys)
        assert_one_line_error(rc, err, "slfcl decode")
        rc, out, err = run(["info", tmp_path / name], capsys)
        assert_one_line_error(rc, err, "slfcl info")
        assert out == ""
    assert sorted(os.listdir(tmp_path)) == sorted(names)        # nothing written
    rc, _, err = run(["decode", tmp_path / "missing.slfc", "-o", tmp_path / "back.npy"], capsys)
    assert_one_line_error(rc, err, "missing.slfc")
    rc, _, err = run(["info", good_slfc, "--original", tmp_path / "missing.npy"], capsys)
    assert_one_line_error(rc, err, "missing.npy")


def test_decode_to_an_unknown_type_writes_nothing(runtime, good_slfc, tmp_path, capsys):
    rc, _, err = run(["decode", good_slfc, "-o", tmp_path / "back.txt"], capsys)
    assert_one_line_error(rc, err, "unknown SLF file type")
    assert os.listdir(tmp_path) == []


def test_real_process_exit_code_and_stderr(good_slfc, tmp_path):
    """The same through a real interpreter: exit status 2 and a single line, no traceback."""
    bad = tmp_path / "bad.slfc"
    bad.write_bytes(good_slfc.read_bytes()[:-9])
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([os.getcwd()] + sys.path))
    p = subprocess.run([sys.executable, "-c", "import sys; from slfcl.cli import main; sys.exit(main())",
                        "decode", str(bad), "-o", str(tmp_path / "out.npy")], capture_output=True, text=True,
                       env=env, timeout=120)
    assert p.returncode == 2, p.stderr
    assert len(p.stderr.strip().splitlines()) == 1 and "Traceback" not in p.stderr
    assert "truncated" in p.stderr or "damaged" in p.stderr
    assert not (tmp_path / "out.npy").exists()


def test_multi_object_files_make_scene_files(runtime, tmp_path, capsys):
    """encode of a multi-object SLF writes a scene file; decode, info and render read it whole."""
    from slfcl import io
    from slfcl.cli import main
    from slfcl.synthetic import glossy_slf
    a, b = glossy_slf(6, 7, 4, 5, seed=1), glossy_slf(3, 4, 4, 5, seed=2)
    io.save_slfs(tmp_path / "two.npz", {"a": a, "b": b})
    opts = ["--clusters", "2", "--exemplars", "2", "--max-iter", "2", "-q"]
    assert main(["encode", str(tmp_path / "two.npz"), "-o", str(tmp_path / "two.slfc")] + opts) == 0
    assert main(["decode", str(tmp_path / "two.slfc"), "-o", str(tmp_path / "back.npz")]) == 0
    back = io.load_slfs(tmp_path / "back.npz")
    assert list(back) == ["a", "b"] and back["b"].radiance.shape == b.radiance.shape
    capsys.readouterr()
    assert main(["info", str(tmp_path / "two.slfc"), "--original", str(tmp_path / "two.npz")]) == 0
    out = capsys.readouterr().out
    assert "2 object(s)" in out and out.count("SNR") == 2
    assert main(["encode", str(tmp_path / "two.npz"), "--object", "b", "-o", str(tmp_path / "b.slfc")] + opts) == 0
    from slfcl.scene import unpack_scene
    assert list(unpack_scene(container.load(tmp_path / "b.slfc"))) == ["synthetic"]   # one object: a plain file


def test_encode_and_render_print_no_compiler_output(good_npy, tmp_path):
    """From an empty PoCL kernel cache (every program compiled afresh), ``slfcl encode -q`` and
    ``slfcl render`` print nothing on stderr: no "N warnings generated.", no CompilerWarning."""
    from slfcl import io
    from slfcl.gbuffer import GBuffer
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([os.getcwd()] + sys.path), POCL_CACHE_DIR=str(tmp_path / "pocl"),
               PYOPENCL_COMPILER_OUTPUT="1")
    env.pop("SLFCL_SHOW_BUILD_LOG", None)
    cli = [sys.executable, "-c", "import sys; from slfcl.cli import main; sys.exit(main())"]
    p = subprocess.run(cli + ["encode", str(good_npy), "-o", str(tmp_path / "s.slfc")] + FAST, capture_output=True,
                       text=True, env=env, timeout=300)
    assert p.returncode == 0 and p.stderr == "", p.stderr
    h, w = 6, 8
    uv = np.stack(np.meshgrid((np.arange(w) + 0.5) / w, (np.arange(h) + 0.5) / h), axis=-1)
    io.save_gbuffer(tmp_path / "v.exr", GBuffer(np.zeros((h, w), int), uv, np.tile([0.0, 0.6, 0.8], (h, w, 1)),
                                                [good_npy.stem]))
    p = subprocess.run(cli + ["render", str(tmp_path / "s.slfc"), "--gbuffer", str(tmp_path / "v.exr"), "-o",
                              str(tmp_path / "f.exr")], capture_output=True, text=True, env=env, timeout=300)
    assert p.returncode == 0 and p.stderr == "", p.stderr


def test_help_texts_whole(capsys):
    """Help texts: every codec option's whole description (not its first docstring line), the
    report's real default budgets, boolean options say how they are written."""
    from slfcl.eob import EOBCodec
    from slfcl.report import DEFAULT_BUDGETS
    rc, out, _ = run(["encode", "--help"], capsys)
    text = " ".join(out.split())
    assert rc == 0
    assert "the smallest file kept (a small object cannot pay for many dictionaries) (default 'auto')" in text
    assert "or where an exemplar does not pay for its bytes), or \"auto\" (default 'auto')" in text
    assert "--prune {true,false}" in text and "(default True; true or false)" in text
    assert "(a flag: give it, no value)" in text
    for name in ("n_clusters", "tolerance", "noise", "basis_dtype"):
        first = [ln for ln in EOBCodec.__doc__.splitlines() if ln.strip().startswith(name + " ")][0]
        assert " ".join(first.split()[1:]) in text, name
    rc, out, _ = run(["report", "--help"], capsys)
    assert f"default {','.join(DEFAULT_BUDGETS)}" in " ".join(out.split()).replace(", ", ",")
