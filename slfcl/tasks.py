"""One task runner for capture and encode: a function over a list of calls, in this process or
on a Dask ``distributed`` client, with a progress bar, results in call order and errors that
name the task; and the helpers that choose and open the client. Dask is imported only when a
cluster is asked for.
"""
from __future__ import annotations

import contextlib
import logging
import os
import uuid

import numpy as np

RETRIES = 2  # re-runs of a task that raised (a worker that died is handled by the scheduler)
CONNECT_TIMEOUT_S = 10


def dask():
    try:
        import distributed
    except ImportError as e:
        raise RuntimeError("running on a cluster needs Dask: pip install slfcl[distributed]") from e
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
        distributed = dask()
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
    """(a ``distributed.Client``, threads per worker or None): the caller's, one on a new
    LocalCluster of ``workers`` single-threaded processes (closed afterwards; the threads a task
    may use so that the machine is not oversubscribed), or one connected to ``scheduler``
    (ValueError when it cannot be reached)."""
    if client is not None:
        yield client, None
        return
    distributed = dask()
    if workers is not None:
        threads = max(1, (os.cpu_count() or 1) // int(workers))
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


class Runner:
    """Runs task calls in this process (``client`` None) or on a Dask client; ``progress``:
    True, False or None (a bar where the output is a terminal)."""

    def __init__(self, client=None, progress=None, prefix: str = "slfcl"):
        self.client, self.progress, self.prefix = client, progress, prefix

    @property
    def local(self) -> bool:
        return self.client is None

    def scatter(self, value):
        """``value`` sent once to every worker (itself in this process). In a list: a dict would be
        scattered item by item under its own keys, shared with any other run on the cluster."""
        return value if self.client is None else self.client.scatter([value], broadcast=True, hash=False)[0]

    def map(self, fn, calls, desc: str, unit: str, keep=None, name=None) -> list:
        """[fn(*call) for call in calls], in call order. ``keep(i, result)``, when given, is what is
        stored of each result, called as each arrives (on a cluster: in completion order);
        ``name(i)`` names a task in the error raised when it fails on the cluster."""
        from tqdm.auto import tqdm
        keep = keep or (lambda i, r: r)
        name = name or (lambda i: f"{self.prefix} task {desc} {i}")
        bar = tqdm(total=len(calls), desc=desc, unit=unit, disable=None if self.progress is None else not self.progress)
        out = [None] * len(calls)
        try:
            if self.client is None:
                for i, args in enumerate(calls):
                    out[i] = keep(i, fn(*args))
                    bar.update()
                return out
            distributed = dask()
            tag = uuid.uuid4().hex[:8]
            futures = {self.client.submit(fn, *args, pure=False, retries=RETRIES,
                                          key=f"{self.prefix}-{desc.replace(' ', '-')}-{i}-{tag}"): i
                       for i, args in enumerate(calls)}
            for fut in distributed.as_completed(list(futures), loop=self.client.loop):
                i = futures[fut]
                try:
                    res = fut.result()
                except Exception as e:
                    raise RuntimeError(f"{name(i)} failed on the cluster: {type(e).__name__}: {e}") from e
                fut.release()
                out[i] = keep(i, res)
                bar.update()
            return out
        finally:
            bar.close()


def local_processes(jobs, n_items: int) -> int:
    """How many processes of this machine run ``n_items`` independent pieces of work: ``jobs``, or
    0: one per core, at most 2 (the machine the demo and the report are timed on), never more
    than the pieces. The work is mostly one thread each: a 2-core machine runs two at once."""
    if isinstance(jobs, bool) or not isinstance(jobs, (int, np.integer)) or jobs < 0:
        raise ValueError(f"--jobs must be a whole number >= 0 (0: one per core, at most 2), got {jobs!r}")
    if jobs == 0:
        jobs = min(2, os.cpu_count() or 1)
    return max(1, min(int(jobs), n_items))


def in_processes(fn, items: list, processes: int):
    """``fn`` over ``items`` (picklable, ``fn`` a module-level function): in this process with one,
    else in ``processes`` fresh (spawned) ones, started in the items' order; yields the results
    in that order."""
    if processes <= 1:
        yield from map(fn, items)
        return
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor
    with ProcessPoolExecutor(processes, mp_context=multiprocessing.get_context("spawn")) as pool:
        futures = [pool.submit(fn, it) for it in items]
        for f in futures:
            yield f.result()
