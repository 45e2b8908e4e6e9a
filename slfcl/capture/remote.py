"""Capture on a Dask cluster: tasks (object x block of texels) run on ``distributed`` workers.

Each worker process loads the scene once (from what ``load_scene`` was given: a ``builtin:`` name,
an XML path every worker can read, or a dict of plain values) and keeps it for the next task; it
sets its own Mitsuba variant on first use. Every task draws its samples from its own seeds (see
``trace``), so the SLF is the same in this process, on 2 workers or on 200. Tasks that raise are
retried (``RETRIES``); tasks on a worker that dies are rescheduled by Dask itself.
Nothing here is imported unless a cluster is asked for: the in-process capture needs no Dask.
"""
from __future__ import annotations

import contextlib
import hashlib
import logging
import os
import pickle
import time
import zlib

import numpy as np

RETRIES = 2  # re-runs of a task that raised (a worker that died is handled by the scheduler)
CONNECT_TIMEOUT_S = 10
_SCENES: dict = {}  # this process's loaded scene: one at a time (scenes can be large)
_THREADS = {"set": None}


def _dask():
    try:
        import distributed
    except ImportError as e:
        raise RuntimeError("capture on a cluster needs Dask: pip install slfcl[distributed]") from e
    return distributed


def check_target(workers, scheduler, client) -> bool:
    """Validate the choice of where to run; True when it is a cluster (ValueError when unclear)."""
    given = [k for k, v in (("workers", workers), ("scheduler", scheduler), ("client", client)) if v is not None]
    if len(given) > 1:
        raise ValueError(f"give one of workers, scheduler or client, not {' and '.join(given)}")
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, (int, np.integer))
                                or not 1 <= int(workers) <= 1024):
        raise ValueError(f"workers must be an integer from 1 to 1024 (processes of a local cluster), got {workers!r}")
    if scheduler is not None and (not isinstance(scheduler, str) or not scheduler.strip()):
        raise ValueError(f"scheduler must be an address such as tcp://host:8786, got {scheduler!r}")
    if client is not None:
        distributed = _dask()
        if not isinstance(client, distributed.Client):
            raise ValueError(f"client must be a distributed.Client, got {type(client).__name__}")
    return bool(given)


def worker_count_hint(workers, client) -> int:
    if workers is not None:
        return int(workers)
    if client is not None:
        with contextlib.suppress(Exception):
            return max(1, len(client.scheduler_info().get("workers", {})))
    return 8  # a remote scheduler: enough tasks to balance a few machines


@contextlib.contextmanager
def open_client(workers=None, scheduler=None, client=None):
    """A ``distributed.Client``: the caller's, one on a new LocalCluster of ``workers`` processes
    (closed afterwards), or one connected to ``scheduler`` (ValueError when it cannot be reached)."""
    if client is not None:
        yield client, None
        return
    distributed = _dask()
    if workers is not None:
        threads = max(1, (os.cpu_count() or 1) // int(workers))  # Dr.Jit threads per worker: no oversubscription
        cluster = distributed.LocalCluster(n_workers=int(workers), threads_per_worker=1, processes=True,
                                           dashboard_address=None, silence_logs=logging.ERROR)
        try:
            with distributed.Client(cluster, set_as_default=False) as c:
                yield c, threads
        finally:
            cluster.close()
        return
    try:
        c = distributed.Client(scheduler, timeout=CONNECT_TIMEOUT_S, set_as_default=False)
    except Exception as e:  # OSError / TimeoutError / ValueError with Dask's own text
        raise ValueError(f"could not reach a Dask scheduler at {scheduler!r} within {CONNECT_TIMEOUT_S} s "
                         f"({type(e).__name__}: {e})") from e
    try:
        yield c, None
    finally:
        c.close()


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


def run_block(spec, texels, objects, name, a, b, angular, spp, seed, threads):
    """One task on a worker: load (or reuse) the scene, capture texels [a, b) of ``name``."""
    from .trace import capture_block
    if threads and _THREADS["set"] != threads:
        import drjit as dr
        dr.set_thread_count(int(threads))
        _THREADS["set"] = threads
    scene = worker_scene(spec, texels, objects)
    res = capture_block(scene, name, a, b, angular, spp, seed)
    res["uv_digest"] = uv_digest(scene, name)
    res["pid"] = os.getpid()
    return res


def run_tasks(scene, tasks, angular, spp, seed, on_done, workers=None, scheduler=None, client=None):
    """Submit every task, then ``on_done(result, a, b)`` as each finishes (in completion order);
    returns the seconds from the first submission to the last result (cluster start not counted)."""
    spec = _spec_of(scene)
    distributed = _dask()
    digests = {o: uv_digest(scene, o) for o in {t[0] for t in tasks}}
    texels = list(scene.texels) if isinstance(scene.texels, tuple) else scene.texels
    with open_client(workers, scheduler, client) as (c, threads):
        t_submit = time.perf_counter()
        spec_f = c.scatter(spec, broadcast=True) if isinstance(spec, dict) else spec
        futures = {}
        for (o, a, b) in tasks:
            f = c.submit(run_block, spec_f, texels, list(scene.objects), o, a, b, tuple(angular), spp, seed, threads,
                         pure=False, retries=RETRIES, key=f"slfcl-capture-{o}-{a}-{os.urandom(4).hex()}")
            futures[f] = (o, a, b)
        for fut in distributed.as_completed(list(futures), loop=c.loop):
            o, a, b = futures[fut]
            try:
                res = fut.result()
            except Exception as e:
                raise RuntimeError(f"capture task {o!r} texels {a}..{b - 1} failed on the cluster: "
                                   f"{type(e).__name__}: {e}") from e
            if res["uv_digest"] != digests[o]:
                raise RuntimeError(f"a worker prepared object {o!r} with another mesh or atlas than this process "
                                   "(different slfcl / Mitsuba / xatlas versions?)")
            on_done(res, a, b)
            fut.release()
    return time.perf_counter() - t_submit
