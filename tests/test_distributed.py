"""Capture on a Dask cluster: the same SLF as in-process, whatever the workers, the task size or a
worker that dies; clear errors for bad cluster settings; the in-process capture imports no Dask.

Small captures (texels 10, 8x8 directions, 8 spp) on 2-process LocalClusters (~10 s each to start)."""
import os
import signal
import subprocess
import sys
import textwrap

import numpy as np
import pytest

pytest.importorskip("mitsuba")
distributed = pytest.importorskip("distributed")

from slfcl.capture import capture_slf, load_scene  # noqa: E402
from slfcl.capture import remote  # noqa: E402

KW = dict(angular=(8, 8), spp=8, seed=5, progress=False)


@pytest.fixture(scope="module")
def scene():
    return load_scene("builtin:spheres", texels=10)


@pytest.fixture(scope="module")
def in_process(scene):
    return capture_slf(scene, **KW)


def _same(a, b):
    assert list(a) == list(b)
    for k in a:
        assert np.array_equal(a[k].mask, b[k].mask), k
        assert np.array_equal(a[k].radiance, b[k].radiance), k
        assert a[k].variance is not None and np.array_equal(a[k].variance, b[k].variance), k


def test_task_size_does_not_change_the_capture(scene, in_process):
    _same(in_process, capture_slf(scene, block_texels=1, **KW))  # one texel group per task
    other = capture_slf(scene, **{**KW, "seed": 6})
    assert not np.array_equal(other["sphere"].radiance, in_process["sphere"].radiance)


def test_local_cluster_gives_the_in_process_capture(scene, in_process):
    seen = []
    got = capture_slf(scene, workers=2, block_texels=256, **{**KW, "progress": lambda d, t: seen.append((d, t))})
    _same(in_process, got)
    total = seen[-1][1]
    assert total >= 4 and [d for d, _ in seen] == list(range(1, total + 1))  # progress follows the tasks
    assert got["sphere"].meta["stream"] == in_process["sphere"].meta["stream"]


def test_killed_worker_is_retried_and_changes_nothing(scene, in_process):
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cl, \
            distributed.Client(cl, set_as_default=False) as client:
        pids = list(client.run(os.getpid).values())
        assert len(pids) == 2
        killed = []

        def kill_one(done, total):
            if not killed:
                os.kill(pids[0], signal.SIGKILL)  # mid-capture: tasks are still queued or running
                killed.append((done, total))

        got = capture_slf(scene, client=client, block_texels=256, **{**KW, "progress": kill_one})
        assert killed and killed[0][0] < killed[0][1]
        with pytest.raises(ProcessLookupError):
            os.kill(pids[0], 0)
        assert pids[0] not in client.run(os.getpid).values()  # a fresh worker took its place
    _same(in_process, got)


def test_bad_cluster_settings_are_clear(scene, monkeypatch):
    for bad in (0, -1, 2.5, "2", True):
        with pytest.raises(ValueError, match="workers must be an integer"):
            capture_slf(scene, workers=bad, **KW)
    with pytest.raises(ValueError, match="not workers and scheduler"):
        capture_slf(scene, workers=2, scheduler="tcp://127.0.0.1:8786", **KW)
    with pytest.raises(ValueError, match="scheduler must be an address"):
        capture_slf(scene, scheduler="", **KW)
    with pytest.raises(ValueError, match="client must be a distributed.Client"):
        capture_slf(scene, client="tcp://127.0.0.1:8786", **KW)
    from slfcl import tasks
    monkeypatch.setattr(tasks, "CONNECT_TIMEOUT_S", 2)   # the one task runner opens the client
    for addr in ("tcp://127.0.0.1:9", "nonsense://x"):
        with pytest.raises(ValueError, match="could not reach a Dask scheduler"):
            capture_slf(scene, scheduler=addr, **KW)


def test_scene_workers_cannot_load_is_refused(scene):
    from slfcl.capture.scenes import Scene
    bare = Scene(**{**scene.__dict__, "spec": None})
    with pytest.raises(ValueError, match="workers cannot load it"):
        capture_slf(bare, workers=1, **KW)


def test_dict_scene_with_loaded_objects_is_refused():
    from slfcl.capture.scenes import make_mesh
    v = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float)
    d = {"type": "scene", "quad": make_mesh("quad", v, np.array([[0, 1, 2], [0, 2, 3]]),
                                            np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float), None,
                                            {"type": "diffuse"}),
         "env": {"type": "constant"}}
    s = load_scene(d, texels=4)
    assert capture_slf(s, **{**KW, "angular": (2, 2), "spp": 2})["quad"].variance is not None  # in-process: fine
    with pytest.raises(ValueError, match="cannot be sent to workers"):
        capture_slf(s, workers=1, **KW)


def test_cli_bad_workers_writes_nothing(tmp_path):
    import argparse
    from slfcl.cli.capture import register
    p = argparse.ArgumentParser()
    register(p.add_subparsers(dest="cmd"))
    out = tmp_path / "o.exr"
    a = p.parse_args(["capture", "builtin:spheres", "-o", str(out), "--texels", "4", "--angular", "2x2",
                      "--spp", "1", "--workers", "0", "--quiet"])
    with pytest.raises(ValueError, match="workers"):
        a.func(a)
    assert list(tmp_path.iterdir()) == []


def test_in_process_capture_imports_no_dask():
    code = textwrap.dedent("""
        import sys
        from slfcl.capture import capture_slf, load_scene
        capture_slf(load_scene('builtin:spheres', texels=(4, 4), objects=['plane']), angular=(2, 2), spp=2,
                    progress=False)
        print(sorted(m for m in sys.modules if m.split('.')[0] in ('dask', 'distributed')))
    """)
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.strip() == "[]"


def test_worker_loads_its_scene_once(monkeypatch):
    from slfcl.capture import scenes
    calls = []
    real = scenes.load_scene
    monkeypatch.setattr(scenes, "load_scene", lambda *a, **k: calls.append(a) or real(*a, **k))
    monkeypatch.setattr(remote, "_SCENES", {})
    a = remote.worker_scene("builtin:spheres", (4, 4), ["plane"])
    assert remote.worker_scene("builtin:spheres", (4, 4), ["plane"]) is a and len(calls) == 1
    b = remote.worker_scene("builtin:spheres", (4, 4), ["sphere"])  # another scene: loaded, the old one let go
    assert b is not a and len(calls) == 2 and len(remote._SCENES) == 1
