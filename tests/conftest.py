"""Shared fixtures and the CI switch.

Kernel tests take ``runtime`` and capture tests take ``mitsuba``: outside CI they skip (with the
reason) when no OpenCL device / no Mitsuba is found; in CI (CI or SLFCL_REQUIRE_OPENCL set) either
missing is a failure, and a run with any skipped test fails too, so a green CI run always means
the kernels and the capture chain really ran.

Randomised tests take ``rng`` (a fresh seed per run, printed; SLFCL_TEST_SEED=N replays one).
SLFCL_TEST_SEEDS=FIRST:COUNT runs every randomised test once per seed FIRST, ..., FIRST+COUNT-1
and deselects the others (tools/seed_sweep.py uses it)."""
import os

import numpy as np
import pytest

from slfcl.cl import get_runtime
from slfcl.gbuffer import GBuffer


def require_everything() -> bool:
    """CI mode: a missing device or capture extra fails, and so does any skip."""
    return any(os.environ.get(v, "").lower() not in ("", "0", "false") for v in ("CI", "SLFCL_REQUIRE_OPENCL"))


def _missing(what: str):
    if require_everything():
        pytest.fail(f"{what} in CI (CI / SLFCL_REQUIRE_OPENCL is set): that is a failure here, not a skip")
    pytest.skip(what)


@pytest.fixture(scope="session")
def runtime():
    try:
        return get_runtime()
    except RuntimeError as e:
        _missing(f"no usable OpenCL device: {e}")


@pytest.fixture(scope="session")
def mitsuba_extra():
    """The capture extra: the Mitsuba module with the variant slfcl chooses."""
    from slfcl.capture._mitsuba import mitsuba
    try:
        return mitsuba()
    except RuntimeError as e:
        if not isinstance(e.__cause__, ImportError):
            raise
        _missing(f"the capture extra is not installed ({e.__cause__})")


# ----------------------------------------------------------------------- no skip passes in CI

_SKIPS: list = []           # node ids of skipped tests and collectors in this session


def pytest_configure(config):
    _SKIPS.clear()


def pytest_runtest_logreport(report):
    if report.skipped:
        _SKIPS.append(report.nodeid)


def pytest_collectreport(report):
    if report.skipped:
        _SKIPS.append(report.nodeid)


def pytest_sessionfinish(session, exitstatus):
    if require_everything() and _SKIPS and session.exitstatus == 0:
        session.exitstatus = pytest.ExitCode.TESTS_FAILED


def pytest_terminal_summary(terminalreporter, exitstatus, config):
    if require_everything() and _SKIPS:
        terminalreporter.write_line(f"CI: {len(_SKIPS)} skipped ({', '.join(_SKIPS[:5])}"
                                    f"{' ...' if len(_SKIPS) > 5 else ''}): a skip in CI is a failure", red=True)


# --------------------------------------------------------------------------------- seeds

def _seed_range():
    spec = os.environ.get("SLFCL_TEST_SEEDS")
    if not spec:
        return None
    first, count = (int(x) for x in spec.split(":"))
    return range(first, first + count)


def pytest_generate_tests(metafunc):
    seeds = _seed_range()
    if seeds is not None and "rng" in metafunc.fixturenames:
        metafunc.parametrize("rng_seed", list(seeds), ids=[f"seed{s}" for s in seeds])


def pytest_collection_modifyitems(config, items):
    if _seed_range() is None:
        return
    keep = [it for it in items if "rng" in getattr(it, "fixturenames", ())]
    config.hook.pytest_deselected(items=[it for it in items if it not in keep])
    items[:] = keep


@pytest.fixture
def rng_seed():
    """None: a seed from the clock (or SLFCL_TEST_SEED); parametrised by SLFCL_TEST_SEEDS."""
    return None


@pytest.fixture
def rng(request, rng_seed):
    """Fresh random data every run (seeded from the clock), the seed printed on failure."""
    if rng_seed is not None:
        seed = rng_seed
    elif "SLFCL_TEST_SEED" in os.environ:
        seed = int(os.environ["SLFCL_TEST_SEED"])
    else:
        seed = int.from_bytes(os.urandom(4), "little")
    request.node.user_properties.append(("seed", seed))
    print(f"random seed {seed} (rerun with SLFCL_TEST_SEED={seed})")
    return np.random.default_rng(seed)


@pytest.fixture(scope="module")
def one_blas_thread():
    """BLAS on one thread for a module: multi-threaded BLAS on the codecs' many small SVDs
    thrashes a loaded 2-core machine (measured 60x slower)."""
    from threadpoolctl import threadpool_limits
    with threadpool_limits(1, "blas"):
        yield


@pytest.fixture
def trainings(monkeypatch):
    """The (cluster count, cluster) of every EOB cluster trained while the test runs, in order
    (read from its task's seed, [random_state, 0xE0, count, cluster]): a task of one cluster
    (train_task, on a cluster of processes) or of a count's clusters in lockstep (train_tasks)."""
    from slfcl.eob import learn
    calls, one, many = [], learn.train_task, learn.train_tasks

    def counted(*args, **kw):
        calls.append(tuple(args[8][2:4]))
        return one(*args, **kw)

    def counted_many(group):
        calls.extend(tuple(c[8][2:4]) for c in group)
        return many(group)
    monkeypatch.setattr(learn, "train_task", counted)
    monkeypatch.setattr(learn, "train_tasks", counted_many)
    return calls


# ------------------------------------------------------------------------------ G-buffers

def _random_gbuffer(rng, h, w, objects):
    """Random views with the awkward cases: background, uv on texel boundaries and on the atlas'
    edges and corners, grazing and just-below-horizon directions, directions at the pole."""
    obj = rng.integers(-1, len(objects), (h, w))
    uv = rng.random((h, w, 2))
    flat = uv.reshape(-1, 2)
    flat[::7] = np.round(flat[::7] * 8) / 8                          # on texel boundaries
    flat[1::11] = rng.choice([0.0, 1.0], (len(flat[1::11]), 2))      # atlas edges and corners
    d = rng.normal(size=(h, w, 3))
    d[..., 2] = np.abs(d[..., 2])
    dd = d.reshape(-1, 3)
    dd[::5, 2] = 0.0                                                 # grazing
    dd[2::13, 2] = -0.05                                             # just below the horizon
    dd[3::17] = [0.0, 0.0, 1.0]                                      # the pole (the square's centre)
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    return GBuffer(obj, uv, d, objects)


@pytest.fixture
def random_gbuffer():
    """``random_gbuffer(rng, h, w, objects)`` -> a GBuffer of random pixels (see _random_gbuffer)."""
    return _random_gbuffer


def _coded(slf, data, back=None):
    """(original, decoded) valid HRDFs of an EOB file in its transfer (linear without one): the
    domain where the tolerance's promise applies."""
    from slfcl import codecs, container, transfer
    g, e = transfer.from_header(container.unpack(data)[0], container.FormatError)
    back = codecs.decode(data) if back is None else back
    return (transfer.forward(slf.radiance[slf.mask], g, e), transfer.forward(back.radiance[slf.mask], g, e))


@pytest.fixture(scope="session")
def coded():
    return _coded
