"""OpenCL runtime: device choice, one context and queue per device, one program cache.

Policy (as silx.opencl and pyclesperanto): an explicit device argument wins, then the
``PYOPENCL_CTX`` environment variable ("platform:device" indices, or a substring of the device
name), then the best device by score (GPUs before accelerators before CPUs, then compute units).

Programs are built lazily, on first use, from the ``.cl`` files of ``cl_kernels/`` (``common.cl``
always first) with the scene's compile-time constants prepended as ``#define`` lines: PoCL keys its
binary cache on the source, and has served stale binaries when only ``-D`` options changed.
``import slfcl`` never needs OpenCL; :func:`get_runtime` raises ``RuntimeError`` saying what to
install when it is missing. Every kernel runs through :meth:`Runtime.launch` (one launch) or
:meth:`Runtime.launch_batched` (items streamed in bounded launches), and every buffer and copy
between host and device through the Runtime (:meth:`Runtime.to_device`, :meth:`Runtime.upload`,
:meth:`Runtime.download`, :meth:`Runtime.wrap`, :class:`KeptBuffers`): no other module calls
pyopencl.
"""
from __future__ import annotations

import os
import sys
import threading
import warnings
from functools import lru_cache
from pathlib import Path

import numpy as np

# Bound on what one launch holds on the device (the rest is streamed in further launches).
MAX_BATCH_BYTES = 128 << 20

INSTALL_HINT = (
    "slfcl needs an OpenCL driver and pyopencl: `pip install pyopencl` and, on Debian/Ubuntu, "
    "`apt-get install pocl-opencl-icd ocl-icd-libopencl1` (a CPU driver), or your GPU vendor's OpenCL driver")


def _cl():
    try:
        import pyopencl
    except ImportError as e:  # pragma: no cover - exercised only without pyopencl
        raise RuntimeError(f"pyopencl is not installed ({e}). {INSTALL_HINT}") from None
    return pyopencl


def kernel_dir():
    """Folder of the ``.cl`` sources (a Traversable): the installed ``slfcl.cl_kernels`` package,
    else the checkout's top-level ``cl_kernels/`` (running from a source tree)."""
    try:
        from importlib.resources import files
        d = files("slfcl.cl_kernels")
        if (d / "common.cl").is_file():
            return d
    except ModuleNotFoundError:
        pass
    d = Path(__file__).resolve().parent.parent / "cl_kernels"
    if (d / "common.cl").is_file():
        return d
    raise RuntimeError("slfcl's OpenCL sources (cl_kernels/*.cl) are missing from this installation")


@lru_cache(maxsize=None)
def _source(name: str) -> str:
    return (kernel_dir() / name).read_text()


BUILD_OPTIONS = ("-cl-std=CL1.2",)


def program_source(files, defines: dict) -> str:
    """The source a program is built from: the ``#define`` lines of ``defines``, then ``common.cl``
    and ``files``."""
    head = "".join(f"#define {k} {v}\n" for k, v in sorted(defines.items()))
    return head + "\n".join(_source(f) for f in ("common.cl",) + tuple(files))


def show_build_log() -> bool:
    """Whether compiler logs are printed (``SLFCL_SHOW_BUILD_LOG`` set to anything but 0/false)."""
    return os.environ.get("SLFCL_SHOW_BUILD_LOG", "").strip().lower() not in ("", "0", "false", "no", "off")


def build_log(program, device) -> str:
    """The compiler's log of a built program on ``device``, stripped ('' when it said nothing)."""
    cl = _cl()
    try:
        return (program.get_build_info(device, cl.program_build_info.LOG) or "").strip()
    except cl.Error:   # pragma: no cover - a driver that keeps no log
        return ""


def batches(n: int, per_item_bytes: int, per_item_elements: int):
    """(start, end) ranges covering n items so that one launch writes at most MAX_BATCH_BYTES
    and indexes fewer than 2^31 elements."""
    step = max(1, min(n, MAX_BATCH_BYTES // max(per_item_bytes, 1), (1 << 31) // max(per_item_elements, 1) - 1))
    for s in range(0, n, step):
        yield s, min(n, s + step)


def list_devices() -> list:
    cl = _cl()
    try:
        platforms = cl.get_platforms()
    except cl.Error as e:
        raise RuntimeError(f"no OpenCL platform found ({e}). {INSTALL_HINT}") from None
    devices = [d for p in platforms for d in p.get_devices()]
    if not devices:
        raise RuntimeError(f"OpenCL platforms exist but offer no device. {INSTALL_HINT}")
    return devices


def score_device(dev) -> float:
    cl = _cl()
    kind = {cl.device_type.GPU: 3, cl.device_type.ACCELERATOR: 2, cl.device_type.CPU: 1}
    t = max((v for k, v in kind.items() if dev.type & k), default=0)
    return t * 1e6 + dev.max_compute_units * max(dev.max_clock_frequency, 1)


def _pick(spec: str):
    devices = list_devices()
    cl = _cl()
    if ":" in spec or spec.isdigit():
        p, _, d = spec.partition(":")
        platforms = cl.get_platforms()
        try:
            plat = platforms[int(p or 0)]
            devs = plat.get_devices()
            return devs[int(d or 0)]
        except (ValueError, IndexError):
            raise RuntimeError(f"PYOPENCL_CTX / device {spec!r} names no device; have "
                               + ", ".join(f"{i}:{j} {x.name}" for i, pl in enumerate(platforms)
                                           for j, x in enumerate(pl.get_devices()))) from None
    for dev in devices:
        if spec.lower() in dev.name.lower() or spec.lower() in dev.platform.name.lower():
            return dev
    raise RuntimeError(f"no OpenCL device matches {spec!r}; have " + ", ".join(d.name for d in devices))


class Runtime:
    """One device: its context, a profiling-enabled queue and the program cache."""

    def __init__(self, device):
        cl = _cl()
        self.cl = cl
        self.device = device
        self.context = cl.Context([device])
        self.queue = cl.CommandQueue(self.context, properties=cl.command_queue_properties.PROFILING_ENABLE)
        self._programs: dict = {}
        self._kernels: dict = {}
        self._lock = threading.Lock()
        self._local = threading.local()   # per thread: the output buffer its batched launches reuse
        self.builds = 0  # programs compiled so far (tests check laziness and specialisation)
        self.build_logs: dict = {}   # (files, defines) -> the compiler's log ('' when it said nothing)

    def __repr__(self):
        return f"Runtime({self.device.name!r} on {self.device.platform.name!r})"

    def program(self, files: tuple[str, ...], defines: dict):
        """The built program of ``common.cl`` + ``files`` specialised by ``defines``, cached.

        The compiler's log (warnings) is kept in ``build_logs`` and not shown: pyopencl turns any
        non-empty log into a ``CompilerWarning`` that users can do nothing about. Set
        ``SLFCL_SHOW_BUILD_LOG=1`` to have each non-empty log printed on stderr."""
        key = (tuple(files), tuple(sorted(defines.items())))
        with self._lock:
            prg = self._programs.get(key)
            if prg is None:
                src = program_source(files, defines)
                from .quiet import captured_output
                try:
                    # PoCL's compiler also prints its summary ("7 warnings generated.") on stderr.
                    with warnings.catch_warnings(), captured_output() as printed:
                        warnings.simplefilter("ignore", self.cl.CompilerWarning)
                        prg = self.cl.Program(self.context, src).build(options=list(BUILD_OPTIONS))
                except self.cl.RuntimeError as e:
                    raise RuntimeError(f"building {', '.join(files)} with {defines} failed on "
                                       f"{self.device.name}:\n{e}") from None
                log = "\n".join(x for x in (build_log(prg, self.device), "\n".join(printed)) if x)
                self.build_logs[key] = log
                if log and show_build_log():
                    print(f"slfcl: OpenCL build log of {', '.join(files)} {defines} on {self.device.name}:\n{log}",
                          file=sys.stderr)
                self._programs[key] = prg
                self.builds += 1
            return prg

    def kernel(self, files, name: str, defines: dict):
        """The kernel ``name`` of :meth:`program`, one object per (program, name), reused."""
        key = (tuple(files), tuple(sorted(defines.items())), name)
        k = self._kernels.get(key)
        if k is None:
            k = self._kernels[key] = self.cl.Kernel(self.program(tuple(files), defines), name)
        return k

    def work_group(self, kernel, n: int, preferred: int = 64) -> tuple[int, int]:
        """(global, local) sizes for n work-items: local clamped to what the built kernel allows,
        and small enough that every compute unit gets a group; global padded to whole groups."""
        cl = self.cl
        wg_max = kernel.get_work_group_info(cl.kernel_work_group_info.WORK_GROUP_SIZE, self.device)
        local = max(1, min(preferred, wg_max))
        while local > 1 and -(-n // local) < self.device.max_compute_units:
            local //= 2
        return -(-n // local) * local, local

    def launch(self, kernel, n: int, *args, preferred: int = 64, profile: dict | None = None):
        """Run ``kernel(*args)`` over n work-items (the global size padded to whole work-groups:
        every kernel checks its own bound) -> its event. ``profile`` (a dict) gets the kernel's
        own seconds added under "kernel_s" (OpenCL profiling)."""
        g, l = self.work_group(kernel, n, preferred)
        ev = kernel(self.queue, (g,), (l,), *args)
        if profile is not None:
            ev.wait()
            profile["kernel_s"] = profile.get("kernel_s", 0.0) + 1e-9 * (ev.profile.end - ev.profile.start)
        return ev

    def launch_batched(self, program: tuple, n: int, item_shape: tuple, dtype, batch_args, work_items: int = 1,
                       preferred: int = 64, profile: dict | None = None) -> np.ndarray:
        """(n, *item_shape) ``dtype`` computed item by item, streamed in launches of :func:`batches`.

        ``program`` = (files, kernel name, defines), built only if n > 0; for the batch of items
        [s, e) the kernel gets ``*batch_args(s, e), int32(e - s), out`` over (e - s) * work_items
        work-items and writes ``out`` ((e - s), *item_shape) of ``dtype``."""
        out = np.empty((n, *item_shape), dtype)
        if n == 0:
            return out
        kern = self.kernel(*program)
        per_item = int(np.prod(item_shape, dtype=np.int64))
        for s, e in batches(n, per_item * out.itemsize, per_item):
            d_out = self.scratch((e - s) * per_item * out.itemsize)
            self.launch(kern, (e - s) * work_items, *batch_args(s, e), np.int32(e - s), d_out,
                        preferred=preferred, profile=profile)
            self.download(d_out, out[s:e])      # blocking: d_out is free again after
        return out

    def scratch(self, nbytes: int):
        """A device buffer of at least ``nbytes``, reused by this thread's batched launches (one
        buffer, grown as needed, holds at most one batch; see :class:`KeptBuffers`)."""
        kept = getattr(self._local, "kept", None)      # thread-local: freed with its thread
        if kept is None:
            kept = self._local.kept = KeptBuffers(self)
        return kept.device("scratch", nbytes)

    def kept_buffers(self) -> "KeptBuffers":
        """A fresh set of named buffers kept for reuse (a renderer's frame buffers)."""
        return KeptBuffers(self)

    def upload(self, buf, a: np.ndarray):
        """``a`` copied into the device buffer ``buf`` (blocking: ``a`` may be a temporary) -> ``buf``."""
        a = np.ascontiguousarray(a)
        if a.nbytes:
            self.cl.enqueue_copy(self.queue, buf, a)
        return buf

    def download(self, buf, out: np.ndarray) -> np.ndarray:
        """The start of ``buf`` read into the C-contiguous host array ``out`` (blocking) -> ``out``."""
        if out.nbytes:
            self.cl.enqueue_copy(self.queue, out, buf)
        return out

    def fill(self, buf, pattern: np.ndarray, nbytes: int):
        """The first ``nbytes`` of ``buf`` set to repeats of ``pattern`` (enqueued) -> its event."""
        return self.cl.enqueue_fill_buffer(self.queue, buf, pattern, 0, int(nbytes))

    def to_device(self, a: np.ndarray):
        a = np.ascontiguousarray(a)
        mf = self.cl.mem_flags
        return self.cl.Buffer(self.context, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=a if a.nbytes else np.zeros(1, a.dtype))

    def empty(self, nbytes: int):
        return self.cl.Buffer(self.context, self.cl.mem_flags.READ_WRITE, max(int(nbytes), 4))

    @property
    def shares_host_memory(self) -> bool:
        """Whether the device works in the host's memory (a CPU device): then :meth:`wrap` hands
        it the host's arrays themselves."""
        return bool(self.device.host_unified_memory) and self.device.type & self.cl.device_type.CPU != 0

    def wrap(self, a: np.ndarray, writable: bool = False):
        """A buffer of the C-contiguous array ``a``: on a device that shares host memory ``a``'s
        own memory (CL_MEM_USE_HOST_PTR, nothing copied; a writable one is read back with
        :meth:`finish_wrapped`), else a copy on the device (an empty writable one)."""
        if not a.flags.c_contiguous:
            raise ValueError("wrap needs a C-contiguous array")
        mf = self.cl.mem_flags
        if a.nbytes == 0:
            return self.empty(4)
        if self.shares_host_memory:
            return self.cl.Buffer(self.context, (mf.READ_WRITE if writable else mf.READ_ONLY) | mf.USE_HOST_PTR,
                                  hostbuf=a)
        return self.empty(a.nbytes) if writable else self.to_device(a)

    def finish_wrapped(self, buf, a: np.ndarray) -> np.ndarray:
        """``a`` holding what the device wrote into ``buf`` (from :meth:`wrap`; blocking): a map and
        unmap where ``buf`` is ``a``'s memory (OpenCL's rule for USE_HOST_PTR), else a read-back."""
        if a.nbytes == 0:
            return a
        if self.shares_host_memory:
            mapped, _ = self.cl.enqueue_map_buffer(self.queue, buf, self.cl.map_flags.READ, 0, a.shape, a.dtype)
            mapped.base.release(self.queue)
            self.queue.finish()
        else:
            self.cl.enqueue_copy(self.queue, a, buf)
        return a

    def to_host(self, buf, shape, dtype) -> np.ndarray:
        """A new host array of ``shape`` and ``dtype`` read from the start of ``buf`` (blocking)."""
        return self.download(buf, np.empty(shape, dtype))


class KeptBuffers:
    """Named device buffers and host arrays of one user (a renderer's frames, a thread's batched
    launches), each kept for the next use and grown as needed: writing into a fresh buffer first
    faults in every page, so a frame's buffers are allocated once, not per frame
    (docs/MEASUREMENTS.md)."""

    def __init__(self, rt: Runtime):
        self.rt = rt
        self._device: dict = {}
        self._host: dict = {}

    def device(self, key: str, nbytes: int):
        """The device buffer ``key`` of at least ``nbytes`` (its contents are the last user's)."""
        buf = self._device.get(key)
        if buf is None or buf.size < nbytes:
            self._device.pop(key, None)               # the smaller one is released first
            buf = self._device[key] = self.rt.empty(nbytes)
        return buf

    def upload(self, key: str, a: np.ndarray):
        """``a`` copied into the kept device buffer ``key`` (blocking) -> that buffer."""
        a = np.ascontiguousarray(a)
        return self.rt.upload(self.device(key, a.nbytes), a)

    def download(self, key: str, buf, shape, dtype) -> np.ndarray:
        """``buf`` read into the kept host array ``key`` of ``shape`` and ``dtype`` (blocking):
        overwritten by the next download of ``key``, so callers copy what they return."""
        shape = (int(shape),) if np.ndim(shape) == 0 else tuple(shape)
        a = self._host.get(key)
        if a is None or a.shape != shape or a.dtype != dtype:
            a = self._host[key] = np.empty(shape, dtype)
        return self.rt.download(buf, a)


_runtimes: dict = {}
_runtimes_lock = threading.Lock()


def get_runtime(device=None) -> Runtime:
    """The Runtime of ``device`` (a pyopencl.Device, a "platform:device" string or a name
    substring), else of ``PYOPENCL_CTX``, else of the best-scoring device. One per device."""
    if isinstance(device, Runtime):
        return device
    if device is None or isinstance(device, str):
        spec = device if device is not None else os.environ.get("PYOPENCL_CTX", "")
        dev = _pick(spec) if spec else max(list_devices(), key=score_device)
    else:
        dev = device
    with _runtimes_lock:
        key = dev.int_ptr
        if key not in _runtimes:
            _runtimes[key] = Runtime(dev)
        return _runtimes[key]
