"""Device choice, laziness, the no-OpenCL message, and the kernels shipped inside the wheel."""
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from slfcl import cl as slcl

ROOT = Path(__file__).resolve().parent.parent


def run_py(code, cwd, env=None, python=sys.executable):
    return subprocess.run([python, "-c", textwrap.dedent(code)], cwd=cwd, capture_output=True, text=True,
                          env={**os.environ, **(env or {})}, timeout=300)


def test_import_needs_no_opencl(tmp_path):
    """With pyopencl unimportable, `import slfcl` works and a kernel call says what to install."""
    r = run_py(f"""
        import sys; sys.modules['pyopencl'] = None; sys.path.insert(0, {str(ROOT)!r})
        import numpy as np, slfcl
        from slfcl import kernels
        try:
            kernels.reconstruct(np.eye(2)[None], np.eye(2)[None], [0], [0, 0], [], np.zeros((0, 1)), 2, 2)
        except RuntimeError as e:
            print("ERR", e)
        """, tmp_path)
    assert r.returncode == 0, r.stderr
    assert "ERR pyopencl is not installed" in r.stdout and "pocl-opencl-icd" in r.stdout


def test_device_choice(runtime, monkeypatch):
    devices = slcl.list_devices()
    best = max(devices, key=slcl.score_device)
    monkeypatch.delenv("PYOPENCL_CTX", raising=False)
    assert slcl.get_runtime().device == best
    assert slcl.get_runtime() is slcl.get_runtime()          # one runtime per device
    monkeypatch.setenv("PYOPENCL_CTX", "0:0")
    assert slcl.get_runtime().device == slcl._cl().get_platforms()[0].get_devices()[0]
    assert slcl.get_runtime(devices[-1]).device == devices[-1]  # explicit beats the environment
    monkeypatch.setenv("PYOPENCL_CTX", "no-such-device-xyz")
    with pytest.raises(RuntimeError, match="no OpenCL device matches"):
        slcl.get_runtime()
    with pytest.raises(RuntimeError, match="names no device"):
        slcl.get_runtime("7:9")


def test_work_group_sizes_cover_and_spread(runtime):
    k = runtime.kernel(("reconstruct.cl",), "reconstruct", {"M1": 2, "M2": 2, "NC": 1})
    for n in (1, 7, 1000, 12345):
        g, l = runtime.work_group(k, n)
        assert g % l == 0 and g >= n and g - n < l
        assert g // l >= min(runtime.device.max_compute_units, n) or l == 1


def test_kernels_run_from_installed_wheel(runtime, tmp_path):
    """Build the wheel, install it (no source tree on the path) and run a kernel from it."""
    wheel_dir = tmp_path / "wheel"
    r = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q",
                        "-w", str(wheel_dir), str(ROOT)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    wheel = next(wheel_dir.glob("slfcl-*.whl"))
    import zipfile
    names = zipfile.ZipFile(wheel).namelist()
    kernels_here = {f"slfcl/cl_kernels/{p.name}" for p in (ROOT / "cl_kernels").glob("*.cl")}
    modules_here = {str(p.relative_to(ROOT)) for p in (ROOT / "slfcl").rglob("*.py")}
    assert kernels_here <= set(names) and modules_here <= set(names), "setup.cfg misses a package or kernel"
    target = tmp_path / "site"
    r = subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "--no-index", "-q", "--target",
                        str(target), str(wheel)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    r = run_py("""
        import numpy as np, slfcl, slfcl.cl
        print(slfcl.__file__); print(slfcl.cl.kernel_dir() / 'common.cl')
        from slfcl import kernels
        out = kernels.reconstruct(np.eye(3)[None], np.eye(2)[None], [0], [0, 1], np.array([3], np.uint16),
                                  np.array([[2.0]], np.float32), 3, 2)
        print(out[0, 1, 1, 0], out.sum())
        """, tmp_path, env={"PYTHONPATH": str(target)})
    assert r.returncode == 0, r.stderr
    lines = r.stdout.split()
    assert lines[0].startswith(str(target)) and lines[1].startswith(str(target))
    assert lines[2:] == ["2.0", "2.0"]


def test_ci_fails_without_mitsuba_and_on_any_skip(tmp_path):
    """The CI switch (CI / SLFCL_REQUIRE_OPENCL) makes a missing capture extra a failure, and a
    run with any skipped test fails; outside CI both are skips and the run passes."""
    root = Path(__file__).resolve().parent
    (tmp_path / "conftest.py").write_text((root / "conftest.py").read_text())
    (tmp_path / "test_x.py").write_text(textwrap.dedent("""
        import pytest
        def test_capture(mitsuba_extra):
            pass
        def test_skipped():
            pytest.skip("for a reason")
        def test_fine():
            pass
    """))
    env = {k: v for k, v in os.environ.items() if k not in ("CI", "SLFCL_REQUIRE_OPENCL")}

    def pytest_run(*args, hide_mitsuba=True, **extra):
        code = ("import sys\n" + ("sys.modules['mitsuba'] = None\n" if hide_mitsuba else "")
                + f"import pytest\nsys.exit(pytest.main(['-q', '-p', 'no:cacheprovider', *{list(args)!r}]))\n")
        return subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True,
                              env={**env, **extra}, timeout=300)
    r = pytest_run()
    assert r.returncode == 0 and "1 passed, 2 skipped" in r.stdout, r.stdout + r.stderr
    assert "capture extra is not installed" in pytest_run("-rs").stdout
    r = pytest_run(SLFCL_REQUIRE_OPENCL="1")
    assert r.returncode == 1 and "1 passed, 1 skipped, 1 error" in r.stdout, r.stdout + r.stderr
    assert "capture extra is not installed" in r.stdout and "a skip in CI is a failure" in r.stdout
    r = pytest_run("-k", "skipped", CI="true")                      # a skip alone fails CI too
    assert r.returncode == 1 and "1 skipped" in r.stdout, r.stdout
    r = pytest_run("-k", "capture or fine", hide_mitsuba=False, CI="1")
    assert r.returncode == 0 and "2 passed" in r.stdout, r.stdout + r.stderr


def test_kept_buffers_reuse_grow_and_copy_both_ways(runtime, rng):
    """A named buffer is reused while it is large enough and replaced by a larger one when not;
    uploads, fills and downloads move exactly the bytes asked for, and a kept host array is
    handed out again for the same shape and dtype."""
    import numpy as np
    kept = runtime.kept_buffers()
    small = kept.device("a", 40)
    assert kept.device("a", 8) is small and kept.device("b", 8) is not small
    big = kept.device("a", 4000)
    assert big is not small and big.size >= 4000 and kept.device("a", 40) is big
    n = int(rng.integers(37, 301))
    x = rng.normal(size=n).astype(np.float32)
    buf = kept.upload("x", x[::-1])                    # not contiguous: copied first
    back = kept.download("x", buf, (n,), np.float32)
    assert np.array_equal(back, x[::-1])
    assert kept.download("x", buf, n, np.float32) is back            # the same host array
    assert kept.download("x", buf, (n // 2,), np.float32) is not back
    pattern = np.array([7, -1], np.int32)
    runtime.fill(buf, pattern, 8 * (n // 4)).wait()
    got = runtime.to_host(buf, n, np.int32)
    assert np.array_equal(got[:2 * (n // 4)], np.tile(pattern, n // 4))
    assert np.array_equal(got[2 * (n // 4):].view(np.float32), x[::-1][2 * (n // 4):])
    out = np.zeros(n, np.float32)
    assert runtime.download(runtime.upload(runtime.empty(4 * n), x), out) is out and np.array_equal(out, x)


def test_scratch_is_per_thread(runtime):
    """Batched launches' scratch buffer is one per thread (reused there, grown as needed)."""
    import threading
    rt = slcl.Runtime(runtime.device)
    a = rt.scratch(64)
    assert rt.scratch(16) is a and rt.scratch(1 << 12) is not a
    other = []
    t = threading.Thread(target=lambda: other.append(rt.scratch(16)))
    t.start()
    t.join()
    assert other[0] is not rt.scratch(16)


def test_only_the_runtime_calls_pyopencl():
    """Every buffer, copy and launch goes through slfcl.cl.Runtime: no other module of the
    package imports pyopencl or reaches for the Runtime's pyopencl module (``.cl.``)."""
    import re
    offenders = []
    for p in sorted((ROOT / "slfcl").rglob("*.py")):
        if p.name == "cl.py" and p.parent.name == "slfcl":
            continue
        text = p.read_text()
        if re.search(r"^\s*(import|from)\s+pyopencl", text, re.M) or re.search(r"(?<!slfcl)\.cl\.\w", text) \
                or re.search(r"\brt\.cl\b|\bruntime\.cl\b", text):
            offenders.append(str(p.relative_to(ROOT)))
    assert offenders == []
