"""Capture on a Dask cluster: tasks (object x block of texels) run on ``distributed`` workers.

Each worker process loads the scene once (from what ``load_scene`` was given: a ``builtin:`` name,
an XML path every worker can read, or a dict of plain values) and keeps it for the next task; it
sets its own Mitsuba variant on first use. Every task draws its samples from its own seeds (see
``trace``), so the SLF is the same in this process, on 2 workers or on 200. Tasks that raise are
retried (``RETRIES``); tasks on a worker that dies are rescheduled by Dask itself.
The tasks run through :class:`slfcl.tasks.Runner`; the capture of one block is the function the
caller gives (``trace.capture_block``), so this module does not import the tracer.
Nothing here is imported unless a cluster is asked for: the in-process capture needs no Dask.
"""
from __future__ import annotations

import hashlib
import os
import pickle
import time
import zlib

import numpy as np

from ..tasks import Runner, open_client

_SCENES: dict = {}  # this process's loaded scene: one at a time (scenes can be large)
_THREADS = {"set": None}


def _spec_of(scene):
    spec = scene.spec
    if spec is None:
        raise ValueError(f"scene {scene.source} was not loaded by load_scene: workers cannot load it; "
                         "pass its XML path, dict or builtin: name")
    if isinstance(spec, dict):
        try:
            import cloudpickle
            cloudpickle.dumps(spec)
        except Exception as e:
            raise ValueError(f"the scene dict cannot be sent to workers ({type(e).__name__}: {e}); pass an XML "
                             "file or a dict of plain values (no loaded Mitsuba objects)") from e
    return spec


def _key(spec, texels, objects) -> str:
    h = hashlib.blake2b(digest_size=16)
    h.update(pickle.dumps(spec, protocol=4) if isinstance(spec, dict) else str(spec).encode())
    h.update(repr((texels, tuple(objects))).encode())
    return h.hexdigest()


def worker_scene(spec, texels, objects):
    """The scene for a task, loaded once per process."""
    from .scenes import load_scene
    key = _key(spec, texels, objects)
    if key not in _SCENES:
        _SCENES.clear()
        _SCENES[key] = load_scene(spec, texels=tuple(texels) if isinstance(texels, list) else texels,
                                  objects=list(objects))
    return _SCENES[key]


def uv_digest(scene, name) -> int:
    """CRC of an object's mesh and uv: workers must unwrap exactly as this process did."""
    from .scenes import mesh_arrays
    v, f, uv, _ = mesh_arrays(scene.shapes[name])
    crc = zlib.crc32(np.ascontiguousarray(f, np.int64).tobytes())
    return zlib.crc32(np.ascontiguousarray(uv if uv is not None else v, np.float32).tobytes(), crc)


def run_block(block, spec, texels, objects, name, a, b, angular, spp, seed, threads):
    """One task on a worker: load (or reuse) the scene, capture texels [a, b) of ``name`` with
    ``block`` (trace.capture_block)."""
    if threads and _THREADS["set"] != threads:
        import drjit as dr
        dr.set_thread_count(int(threads))
        _THREADS["set"] = threads
    scene = worker_scene(spec, texels, objects)
    res = block(scene, name, a, b, angular, spp, seed)
    res["uv_digest"] = uv_digest(scene, name)
    res["pid"] = os.getpid()
    return res


def run_tasks(scene, tasks, block, angular, spp, seed, on_done, workers=None, scheduler=None, client=None):
    """Run every task (object, a, b) with ``block`` on the cluster, ``on_done(result, a, b)`` as
    each finishes (in completion order); returns the seconds from the first submission to the
    last result (cluster start not counted)."""
    spec = _spec_of(scene)
    digests = {o: uv_digest(scene, o) for o in {t[0] for t in tasks}}
    texels = list(scene.texels) if isinstance(scene.texels, tuple) else scene.texels

    def done(i, res):
        o, a, b = tasks[i]
        if res["uv_digest"] != digests[o]:
            raise RuntimeError(f"a worker prepared object {o!r} with another mesh or atlas than this process "
                               "(different slfcl / Mitsuba / xatlas versions?)")
        on_done(res, a, b)

    with open_client(workers, scheduler, client) as (c, threads):
        t_submit = time.perf_counter()
        spec_f = c.scatter(spec, broadcast=True) if isinstance(spec, dict) else spec
        calls = [(block, spec_f, texels, list(scene.objects), o, a, b, tuple(angular), spp, seed, threads)
                 for (o, a, b) in tasks]
        Runner(c, progress=False, prefix="slfcl-capture").map(
            run_block, calls, "capture", "block", keep=done,
            name=lambda i: f"capture task {tasks[i][0]!r} texels {tasks[i][1]}..{tasks[i][2] - 1}")
    return time.perf_counter() - t_submit
