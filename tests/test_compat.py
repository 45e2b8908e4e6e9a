"""Files of the current format version must keep decoding (numcodecs-style fixtures), encoding is
deterministic (also across thread counts), and damaged codec files never break the decoder.

tests/fixtures/ holds, per codec configuration of tools/fuzz_container.codec_configs(), a small
.slfc file written by slfcl 0.1.0 (format version 1) and its decode (.npy). They were made by
``python tests/test_compat.py --make-fixtures``; never remake them for a new version: add new
files beside them, and keep the old ones decoding.
"""
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import slfcl
from slfcl import container

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tools"))
import fuzz_container as fuzzmod  # noqa: E402

FIXTURES = Path(__file__).resolve().parent / "fixtures"


def fixture_names():
    names = []
    for k, slf in enumerate(fuzzmod.codec_slfs(0)):
        for j, cfg in enumerate(fuzzmod.codec_configs()):
            if k == 1 and cfg["id"] != "eob":
                continue          # the one-channel, scattered-atlas SLF only for EOB: keep it small
            names.append((f"v1_{cfg['id']}{j}_slf{k}", k, cfg))
    return names


def make_fixtures(folder=FIXTURES):
    from threadpoolctl import threadpool_limits
    folder.mkdir(exist_ok=True)
    slfs = fuzzmod.codec_slfs(0)
    with threadpool_limits(1):
        for name, k, cfg in fixture_names():
            data = slfcl.get_codec(cfg).encode(slfs[k], progress=False)
            container.save(folder / f"{name}.slfc", data)
            np.save(folder / f"{name}.npy", slfcl.decode(data).radiance)


@pytest.mark.parametrize("name,k,cfg", fixture_names(), ids=[n for n, _, _ in fixture_names()])
def test_fixture_still_decodes(runtime, name, k, cfg):
    data = container.load(FIXTURES / f"{name}.slfc")
    header, _ = container.unpack(data)
    assert container.describe(data)["version"] == 1
    assert header["codec"]["id"] == cfg["id"]
    back = slfcl.decode(data, device=runtime)
    expect = np.load(FIXTURES / f"{name}.npy")
    assert back.radiance.shape == expect.shape and back.radiance.dtype == np.float32
    # float32 kernels: the same to rounding on any device (the coefficients are what is stored).
    err = np.linalg.norm(back.radiance.astype(np.float64) - expect) / max(np.linalg.norm(expect), 1e-30)
    assert err <= 1e-5
    src = fuzzmod.codec_slfs(0)[k]
    assert np.array_equal(back.mask, src.mask) and np.array_equal(back.texels[src.mask], src.texels[src.mask])
    assert back.atlas_shape == src.atlas_shape and back.name == src.name
    # The stored config still builds the same codec, and the codec's own decode agrees.
    # (parameters added since take their defaults)
    assert header["codec"].items() <= slfcl.get_codec(header["codec"]).get_config().items()
    assert np.array_equal(slfcl.get_codec(header["codec"]).decode(data, device=runtime).radiance, back.radiance)


def test_fixtures_are_small():
    files = sorted(FIXTURES.glob("*.slfc"))
    assert len(files) == len(fixture_names())
    assert all(f.stat().st_size <= 8192 for f in files)


# ------------------------------------------------------------------------------ determinism

def _encode_all(threads):
    from threadpoolctl import threadpool_limits
    from slfcl import cache
    slfs = fuzzmod.codec_slfs(3)
    out = []
    with threadpool_limits(threads):
        for cfg in fuzzmod.codec_configs():
            cache.clear()                   # learn afresh with this thread count
            out.append(slfcl.get_codec(cfg).encode(slfs[0], progress=False))
    return out


def test_identical_bytes_with_1_and_2_threads(runtime):
    one, two = _encode_all(1), _encode_all(2)
    for cfg, a, b in zip(fuzzmod.codec_configs(), one, two):
        assert a == b, cfg
    again = _encode_all(2)
    assert again == two
    other = slfcl.get_codec(dict(fuzzmod.codec_configs()[0], random_state=7)).encode(fuzzmod.codec_slfs(3)[0],
                                                                                       progress=False)
    assert other != one[0]                  # the seed matters, so equality above means something


def test_identical_bytes_with_one_pocl_thread(runtime):
    """A fresh process with one PoCL worker thread and one BLAS/OpenMP thread writes the same bytes."""
    code = ("import sys, hashlib; sys.path.insert(0, 'tools'); import fuzz_container as f; import slfcl;"
            "s = f.codec_slfs(3)[0];"
            "print(*[hashlib.sha256(slfcl.get_codec(c).encode(s, progress=False)).hexdigest() "
            "for c in f.codec_configs()])")
    root = Path(__file__).resolve().parents[1]
    env = dict(os.environ, POCL_MAX_PTHREAD_COUNT="1", POCL_CPU_MAX_CU_NUM="1", OMP_NUM_THREADS="1",
               OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1",
               PYTHONPATH=os.pathsep.join([str(root)] + [p for p in sys.path if p]))
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=root, env=env, timeout=300)
    assert p.returncode == 0, p.stderr[-2000:]
    import hashlib
    here = [hashlib.sha256(d).hexdigest() for d in _encode_all(2)]
    assert p.stdout.split() == here


# ------------------------------------------------------------------------- damaged codec files

def test_fuzz_codec_files_2000_cases(runtime, rng):
    """Mutated files of every codec (and junk content in valid containers) through unpack and
    slfcl.decode: the original decode or FormatError, never another exception."""
    files = fuzzmod.codec_corpus(0)
    r = fuzzmod.fuzz(files, cases=2000, seed=int(rng.integers(1 << 31)), time_limit_per_case=1.0, decode=True)
    assert r["crashes"] == 0 and r["hangs"] == 0, r["failures"]
    assert r["by_mutation"]["codec"]["cases"] > 100
    assert r["decode_rejected"] > 1000 and r["decode_identical"] > 0 and r["decode_forged"] > 0
    assert r["decode_rejected"] + r["decode_identical"] + r["decode_forged"] + r["unchanged"] == 2000


def test_forged_files_decode_and_render_safely(runtime, rng):
    """A small run of the forged-file fuzzing (tools/fuzz_container.py --forged): forged content
    of every codec in valid containers, decoded and rendered in capped child processes."""
    r = fuzzmod.fuzz_forged(240, seed=int(rng.integers(1 << 31)), batch=240)
    assert r["crashes"] == 0 and r["hangs"] == 0, r["failures"]
    assert r["decode_rejected"] > 50 and r["decode_forged"] > 0 and r["render_ok"] > 20 and r["render_rejected"] > 20
    assert r["decode_rejected"] + r["decode_identical"] + r["decode_forged"] + r["unchanged"] == 240


def test_forged_fuzzing_reports_crashes_hangs_and_allocations(runtime, monkeypatch):
    """The fuzzer itself: cases standing in for a reader that segfaults (as an out-of-bounds
    kernel read does), sleeps forever or allocates 1 TiB are each reported as such, and the
    batch goes on after them in a fresh child."""
    monkeypatch.setenv("SLFCL_FORGED_SELFTEST", "kill=3,hang=7,alloc=11")
    r = fuzzmod.fuzz_forged(16, seed=5, batch=16, hang_seconds=20)     # silence, on a machine that may be loaded
    kinds = {f["case"]: f["kind"] for f in r["failures"]}
    assert kinds == {3: "killed", 7: "hangs", 11: "memory_over"}, r["failures"]
    assert r["crashes"] == 2 and r["hangs"] == 1
    assert r["decode_rejected"] + r["decode_identical"] + r["decode_forged"] + r["unchanged"] == 16 - 3


if __name__ == "__main__" and "--make-fixtures" in sys.argv:
    make_fixtures()
    print(json.dumps(sorted(p.name for p in FIXTURES.iterdir())))
