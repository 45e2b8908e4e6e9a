"""Shared fixtures. Kernel tests take ``runtime``: outside CI they skip (with the reason) when no
OpenCL device is found; in CI (CI or SLFCL_REQUIRE_OPENCL set) a missing device is a failure, so a
green run always means the kernels really ran."""
import os

import numpy as np
import pytest

from slfcl.cl import get_runtime


def _require_opencl() -> bool:
    return any(os.environ.get(v, "").lower() not in ("", "0", "false") for v in ("CI", "SLFCL_REQUIRE_OPENCL"))


@pytest.fixture(scope="session")
def runtime():
    try:
        return get_runtime()
    except RuntimeError as e:
        if _require_opencl():
            pytest.fail(f"no usable OpenCL device in CI: {e}")
        pytest.skip(f"no OpenCL device: {e}")


@pytest.fixture(scope="module")
def one_blas_thread():
    """BLAS on one thread for a module: multi-threaded BLAS on the codecs' many small SVDs
    thrashes a loaded 2-core machine (measured 60x slower)."""
    from threadpoolctl import threadpool_limits
    with threadpool_limits(1, "blas"):
        yield


@pytest.fixture
def rng(request):
    """Fresh random data every run (seeded from the clock), the seed printed on failure."""
    seed = int.from_bytes(os.urandom(4), "little") if "SLFCL_TEST_SEED" not in os.environ \
        else int(os.environ["SLFCL_TEST_SEED"])
    request.node.user_properties.append(("seed", seed))
    print(f"random seed {seed} (rerun with SLFCL_TEST_SEED={seed})")
    return np.random.default_rng(seed)
