"""Streaming, distributed EOB encode: an SLF read from disk chunk by chunk, so the memory an encode
needs is set by the chunk, not by the number of texels; every pass over the chunks (and the
training of each cluster) is a task that runs in this process or on Dask workers
(:mod:`slfcl.capture.remote` opens the client), with the same bytes whatever the workers.

The on-disk source (:class:`ChunkedSLF`, written by :class:`ChunkedWriter` or :func:`write_chunked`)
is a folder of numpy files: ``radiance.npy`` (N, m1, m2, C) float32 in C order, ``mask.npy`` (N,)
bool, ``texels.npy`` (N, 2) int32, optional ``variance.npy`` (radiance's shape, float32) and
``info.json`` (atlas_shape, mapping, name). Chosen over Zarr:
no new dependency, every texel's HRDF is one contiguous run of bytes, so any chunk (a range of
texels, fixed at encode time, not at write time) or any sample of texels is one positioned read,
and float32 radiance barely compresses, so Zarr's codecs would buy little. Reads go through
``readinto`` (not ``mmap``): pages of a mapped file count in the reader's resident memory.

Passes (chunks are fixed ranges of ``chunk_texels`` texels; results are combined in chunk order):

0. check (task per chunk): values and atlas layout checked, the valid radiance summed (its mean
   sets the transfer's offset, :mod:`slfcl.transfer`; every later read codes through it);
1. K-means on a deterministic uniform sample of at most ``kmeans_sample`` valid texels (this
   process, one thread: the fit is then the same on every run);
2. scan (task per chunk): energies, labels (nearest centre), weighted energy;
3. training (task per cluster): a sample of at most ``max_train`` HRDFs per cluster (proportional
   to |H|, as :func:`slfcl.cluster.training_sample`), read from disk by the task itself;
4. ``threshold="rd"``: the one rate-distortion threshold of the object, found from a histogram of
   every kept-candidate's weighted coefficient energy (1/64 octave bins, task per chunk, summed in
   chunk order): the largest bin edge whose smaller coefficients together stay within the drop
   target; ``rd_rounds`` passes (the first picks each HRDF's exemplar by energy compaction, each
   later one by least D + t k at the previous threshold). "relative" and "absolute" need no such
   pass: their thresholds are per HRDF;
5. coding (task per chunk): counts, coefficients and quantised values, as :class:`slfcl.rd.ObjectCoder`
   would give them, and the chunk's per-coefficient sections (:func:`slfcl.rd.file_sections`;
   for the position-major layout the chunk's coefficients sorted by position), which this process
   spills to a temporary folder as they arrive; ``container.pack`` then compresses each such
   section piece by piece (:class:`slfcl.container.Pieces`; position-major: one piece per
   position, merged from every chunk's spill with positioned reads).

What stays proportional to N in this process: a few arrays of one value per texel (mask, energy,
label, then exemplar, count and step: about 60 bytes a texel at the peak) and the file itself.

What differs from :meth:`EOBCodec.encode` (the same file format, a different encoder): K-means
sees a sample, training at most ``max_train`` HRDFs per cluster, the rd threshold is a bin edge,
and exemplar pruning (which needs every candidate of the object at once) is not done, nor is the
choice of the cluster count (``n_clusters="auto"`` takes its upper bound, 16: choosing would take
the passes once per count; a large object, which is what streams, gains least from fewer). A chunked
SLF may hold the capture's variance (``variance.npy``, radiance's layout): noise="variance" (the
default) then restricts the coding to the noise support, found in one more pass over the chunks
(:func:`support_task`), and, without one, leaves nothing out, as for any SLF without variance; the
noise estimate ("estimate", "auto") is refused.
"""
from __future__ import annotations

import json
import math
import os
import shutil
import tempfile
import time
import uuid
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from . import cluster, container, transfer
from .eob import coding, rd
from .eob import train as eob
from ._version import __version__
from .container import FormatError
from .hemisphere import MAPPINGS

FORMAT_NAME = "slfcl-chunked-slf"
FORMAT_VERSION = 1
CHUNK_TEXELS = 8192        # ~25 MB of 16x16x3 radiance; with its candidates ~0.4 GB per task
KMEANS_SAMPLE = 16384
MAX_TRAIN = 4096
BINS_PER_OCTAVE = 64       # rd threshold resolution: 1.1 % in coefficient energy
LOG2_LO, LOG2_HI = -1100, 1100   # float64 energies of float32 data live well inside
N_BINS = (LOG2_HI - LOG2_LO) * BINS_PER_OCTAVE
# Sections with one entry per coefficient, and the axis along which chunks follow each other.
PER_COEFFICIENT = {"coef_idx": 0, "coef_zz": 1, "coef_val": 0}


# The on-disk source -----------------------------------------------------------------------------

def _npy_layout(path: Path, dtype, shape_tail: tuple) -> tuple[tuple, int]:
    """(shape, byte offset of the data) of a C-order .npy file of ``dtype`` and rows of
    ``shape_tail``; FormatError naming the file otherwise."""
    from . import inputs
    if not (path.exists() or path.is_symlink()):
        raise FormatError(f"chunked SLF: {path.name} is missing in {path.parent}")
    inputs.regular_file(path, f"chunked SLF {path.name}")
    with open(path, "rb") as f:
        shape, fortran, dt, _ = inputs.npy_header(f, f"chunked SLF: {path}")
        offset = f.tell()
    if fortran or dt != np.dtype(dtype) or len(shape) != 1 + len(shape_tail) \
            or any(t is not None and s != t for s, t in zip(shape[1:], shape_tail)):
        raise FormatError(f"chunked SLF: {path.name} is {dt} {shape}{' (Fortran order)' if fortran else ''}, "
                          f"expected C-order {np.dtype(dtype)} (N, {', '.join(map(str, shape_tail))})".replace(", )", ")"))
    size = os.path.getsize(path)
    need = offset + math.prod(shape) * np.dtype(dtype).itemsize
    if size != need:
        raise FormatError(f"chunked SLF: {path.name} holds {size} bytes, its header declares {need}")
    return tuple(int(d) for d in shape), offset


class ChunkedSLF:
    """An SLF on disk (see the module docstring), read by ranges or samples of texels."""

    def __init__(self, path):
        self.path = Path(path)
        if not self.path.is_dir():
            raise FormatError(f"chunked SLF {self.path} is not a folder (write one with slfcl.stream.write_chunked)")
        from . import inputs
        if not (self.path / "info.json").exists():
            raise FormatError(f"chunked SLF: info.json is missing in {self.path}")
        info = inputs.json_file(self.path / "info.json", "chunked SLF info.json")
        version = info.get("version") if isinstance(info, dict) else None
        if not isinstance(info, dict) or info.get("format") != FORMAT_NAME or isinstance(version, bool) \
                or version != FORMAT_VERSION:
            raise FormatError(f"chunked SLF: {self.path / 'info.json'} is not {FORMAT_NAME} version {FORMAT_VERSION}")
        self.shape, self._offset = _npy_layout(self.path / "radiance.npy", np.float32, (None, None, None))
        n, m1, m2, c = self.shape
        if n < 1 or m1 < 1 or m2 < 1 or c not in (1, 3) or m1 * m2 > 65536:
            raise FormatError(f"chunked SLF: radiance shape {self.shape} is not (N >= 1, m1, m2, C = 1 or 3) "
                              "with m1*m2 <= 65536")
        for name, dt, tail in (("mask.npy", np.bool_, ()), ("texels.npy", np.int32, (2,))):
            k = _npy_layout(self.path / name, dt, tail)[0][0]
            if k != n:
                raise FormatError(f"chunked SLF: {name} has {k} rows, radiance.npy {n}")
        atlas = info.get("atlas_shape")
        if not (isinstance(atlas, list) and len(atlas) == 2 and all(isinstance(a, int) and a >= 1 for a in atlas)):
            raise FormatError(f"chunked SLF: info.json atlas_shape = {atlas!r} is not [rows, cols] >= 1")
        if not isinstance(info.get("mapping"), str) or info.get("mapping") not in MAPPINGS \
                or not isinstance(info.get("name", ""), str):
            raise FormatError(f"chunked SLF: info.json mapping {info.get('mapping')!r} is not one of {MAPPINGS} "
                              "or name is not a string")
        if atlas[0] * atlas[1] < n:
            raise FormatError(f"chunked SLF: info.json atlas_shape {atlas} holds fewer than the {n} texels")
        self.atlas_shape = tuple(atlas)
        self.mapping, self.name = info["mapping"], info.get("name", "")
        self._row_bytes = m1 * m2 * c * 4
        # Optional: the variance of each cell's Monte-Carlo mean, radiance's layout.
        self.has_variance = (self.path / "variance.npy").exists()
        self._var_offset = None
        if self.has_variance:
            shape, self._var_offset = _npy_layout(self.path / "variance.npy", np.float32, self.shape[1:])
            if shape != self.shape:
                raise FormatError(f"chunked SLF: variance.npy is {shape}, radiance.npy {self.shape}")

    @property
    def n_texels(self) -> int:
        return self.shape[0]

    def mask(self) -> np.ndarray:
        from . import inputs
        return inputs.load_npy(self.path / "mask.npy", "chunked SLF mask.npy")

    def texels(self, a=0, b=None) -> np.ndarray:
        from . import inputs
        inputs.regular_file(self.path / "texels.npy", "chunked SLF texels.npy")
        t = np.load(self.path / "texels.npy", mmap_mode="r")
        out = np.array(t[a:b])
        del t
        return out

    def read_variance(self, a: int, b: int) -> np.ndarray | None:
        """Variance of texels [a, b) (as :meth:`read`), None without a variance.npy."""
        if not self.has_variance:
            return None
        if not 0 <= a <= b <= self.n_texels:
            raise ValueError(f"texel range [{a}, {b}) is outside the {self.n_texels} texels of {self.path}")
        out = np.empty((b - a,) + self.shape[1:], np.float32)
        with open(self.path / "variance.npy", "rb", buffering=0) as f:
            self._read_into(f, a, out, f"before texel {b}", self._var_offset)
        return out

    def read(self, a: int, b: int) -> np.ndarray:
        """Radiance of texels [a, b) (float32 (b - a, m1, m2, C)), one positioned read."""
        if not 0 <= a <= b <= self.n_texels:
            raise ValueError(f"texel range [{a}, {b}) is outside the {self.n_texels} texels of {self.path}")
        out = np.empty((b - a,) + self.shape[1:], np.float32)
        with open(self.path / "radiance.npy", "rb", buffering=0) as f:
            self._read_into(f, a, out, f"before texel {b}")
        return out

    def _read_into(self, f, first: int, out: np.ndarray, where: str, offset: int | None = None) -> None:
        """Fill ``out`` with texels first, first + 1, ... of the open .npy file ``f`` whose data
        starts at ``offset`` (default: radiance.npy's), readinto, no mapping."""
        f.seek((self._offset if offset is None else offset) + first * self._row_bytes)
        view, done = memoryview(out).cast("B"), 0
        while done < len(view):
            k = f.readinto(view[done:])
            if not k:
                raise FormatError(f"chunked SLF: {Path(f.name).name} ends {where} ({self.path})")
            done += k

    def read_rows(self, rows: np.ndarray) -> np.ndarray:
        """Radiance of the given texels (sorted, increasing), runs of neighbours read at once."""
        rows = np.asarray(rows, np.int64)
        out = np.empty((rows.size,) + self.shape[1:], np.float32)
        if rows.size == 0:
            return out
        if np.any(np.diff(rows) <= 0) or rows[0] < 0 or rows[-1] >= self.n_texels:
            raise ValueError("rows must be increasing texel indices inside the SLF")
        cut = np.flatnonzero(np.diff(rows) != 1) + 1
        starts = np.concatenate([[0], cut])
        ends = np.concatenate([cut, [rows.size]])
        with open(self.path / "radiance.npy", "rb", buffering=0) as f:
            for s, e in zip(starts, ends):
                self._read_into(f, int(rows[s]), out[s:e], "early")
        return out

    def __repr__(self):
        n, m1, m2, c = self.shape
        return f"ChunkedSLF({self.path}, {n} texels, {m1}x{m2}x{c}, atlas {self.atlas_shape[0]}x{self.atlas_shape[1]})"


class ChunkedWriter:
    """Writes a chunked SLF block by block (texels in order), into a temporary folder beside
    ``path`` that becomes ``path`` only when every texel is written (``close``, or the end of a
    ``with`` block); on error nothing is left."""

    def __init__(self, path, n_texels: int, angular: tuple, channels: int = 3, atlas_shape=None,
                 mapping: str = "concentric", name: str = "", variance: bool = False):
        n = n_texels
        m1, m2 = angular
        for what, v, lo in (("n_texels", n, 1), ("m1", m1, 1), ("m2", m2, 1)):
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < lo:
                raise ValueError(f"{what} must be an integer >= {lo}, got {v!r}")
        if channels not in (1, 3):
            raise ValueError(f"channels must be 1 or 3, got {channels!r}")
        if m1 * m2 > 65536:
            raise ValueError(f"m1 * m2 = {m1 * m2} directions exceed 65536")
        if mapping not in MAPPINGS:
            raise ValueError(f"unknown hemisphere mapping {mapping!r}; known: {', '.join(MAPPINGS)}")
        atlas = (1, int(n)) if atlas_shape is None else tuple(int(a) for a in atlas_shape)
        if len(atlas) != 2 or min(atlas) < 1:
            raise ValueError(f"atlas_shape must be (rows, cols) >= 1, got {atlas_shape!r}")
        self.path = Path(path)
        if self.path.exists():
            raise FileExistsError(f"{self.path} exists: a chunked SLF is never overwritten in place")
        self.n, self.shape, self.atlas = int(n), (int(n), int(m1), int(m2), int(channels)), atlas
        self.done = 0
        self.tmp = Path(tempfile.mkdtemp(prefix=f".{self.path.name}.", dir=self.path.parent))
        self._files = {}
        try:
            files = [("radiance.npy", np.float32, self.shape), ("mask.npy", np.bool_, (self.n,)),
                     ("texels.npy", np.int32, (self.n, 2))]
            if variance:
                files.append(("variance.npy", np.float32, self.shape))
            for fname, dt, shape in files:
                f = open(self.tmp / fname, "wb")
                np.lib.format.write_array_header_1_0(f, {"descr": np.lib.format.dtype_to_descr(np.dtype(dt)),
                                                         "fortran_order": False, "shape": shape})
                self._files[fname] = f
            (self.tmp / "info.json").write_text(json.dumps({"format": FORMAT_NAME, "version": FORMAT_VERSION,
                                                            "atlas_shape": list(atlas), "mapping": mapping,
                                                            "name": str(name), "slfcl_version": __version__}))
        except BaseException:
            self.abort()
            raise

    def write(self, radiance, mask=None, texels=None, variance=None) -> None:
        """The next block of texels: radiance (k, m1, m2, C) float32; mask (k,) bool (default all
        valid); texels (k, 2) int (default: the atlas in row-major order); variance (radiance's
        shape, float32), given exactly when the writer was made with ``variance=True``."""
        r = radiance
        if not isinstance(r, np.ndarray) or r.dtype != np.float32 or r.shape[1:] != self.shape[1:] or r.ndim != 4:
            got = f"{r.dtype} {r.shape}" if isinstance(r, np.ndarray) else type(r).__name__
            raise ValueError(f"block radiance must be float32 (k, {', '.join(map(str, self.shape[1:]))}), got {got}")
        k = len(r)
        if self.done + k > self.n:
            raise ValueError(f"block of {k} texels at texel {self.done} runs past the {self.n} declared")
        mask = np.ones(k, bool) if mask is None else np.asarray(mask)
        if mask.shape != (k,) or mask.dtype != np.bool_:
            raise ValueError(f"block mask must be bool ({k},), got {mask.dtype} {mask.shape}")
        if texels is None:
            texels = np.stack(np.divmod(np.arange(self.done, self.done + k), self.atlas[1]), axis=1)
        texels = np.asarray(texels)
        if texels.shape != (k, 2) or not np.issubdtype(texels.dtype, np.integer):
            raise ValueError(f"block texels must be integer ({k}, 2), got {texels.dtype} {texels.shape}")
        with_var = "variance.npy" in self._files
        if with_var != (variance is not None):
            raise ValueError("block variance must be given " + ("for every block (the writer stores one)" if with_var
                                                                 else "only to a writer made with variance=True"))
        if variance is not None and (not isinstance(variance, np.ndarray) or variance.dtype != np.float32
                                     or variance.shape != r.shape):
            raise ValueError(f"block variance must be float32 of the radiance's shape {r.shape}")
        if variance is not None:
            self._files["variance.npy"].write(np.ascontiguousarray(variance).data)
        self._files["radiance.npy"].write(np.ascontiguousarray(r).data)
        self._files["mask.npy"].write(np.ascontiguousarray(mask).data)
        self._files["texels.npy"].write(np.ascontiguousarray(texels, np.int32).data)
        self.done += k

    def close(self) -> Path:
        if self.done != self.n:
            self.abort()
            raise ValueError(f"{self.done} of {self.n} texels written: {self.path} not created")
        for f in self._files.values():
            f.close()
        os.replace(self.tmp, self.path)
        return self.path

    def abort(self) -> None:
        for f in self._files.values():
            f.close()
        shutil.rmtree(self.tmp, ignore_errors=True)

    def __enter__(self):
        return self

    def __exit__(self, kind, value, tb):
        if kind is None:
            self.close()
        else:
            self.abort()


def write_chunked(path, slf, block_texels: int = CHUNK_TEXELS) -> Path:
    """An in-memory SurfaceLightField written as a chunked SLF (its variance too, if it has one)."""
    from .layout import as_slf
    slf = as_slf(slf)
    n, m1, m2, c = slf.radiance.shape
    var = slf.variance
    with ChunkedWriter(path, n, (m1, m2), c, slf.atlas_shape, slf.mapping, slf.name, variance=var is not None) as w:
        for a in range(0, n, block_texels):
            b = min(n, a + block_texels)
            w.write(slf.radiance[a:b], slf.mask[a:b], slf.texels[a:b], None if var is None else var[a:b])
    return Path(path)


def _unique_texels(src, texels, rows):
    """FormatError naming two texels (rows of the source) that share an atlas position."""
    flat = texels[:, 0].astype(np.int64) * src.atlas_shape[1] + texels[:, 1]
    order = np.argsort(flat, kind="stable")
    same = np.flatnonzero(flat[order][1:] == flat[order][:-1])
    if same.size:
        i, j = sorted((int(rows[order[same[0]]]), int(rows[order[same[0] + 1]])))
        raise FormatError(f"chunked SLF {src.path}: texels {i} and {j} share atlas position "
                          f"{tuple(int(v) for v in texels[order[same[0]]])}")


def read_chunked(path):
    """The whole chunked SLF as a SurfaceLightField (small SLFs: tests, inspection)."""
    from .slf import SurfaceLightField
    src = ChunkedSLF(path)
    texels = src.texels()
    _unique_texels(src, texels, np.arange(src.n_texels))
    return SurfaceLightField(src.read(0, src.n_texels), texels, src.atlas_shape, src.mask(), src.mapping,
                             src.name, variance=src.read_variance(0, src.n_texels))


# Tasks: plain functions of picklable arguments, each opening the source itself ------------------

def _one_thread():
    """BLAS/OpenMP at one thread inside a task, so a task gives the same bits in this process as in
    a Dask worker (which runs its tasks with one BLAS thread)."""
    from threadpoolctl import threadpool_limits
    return threadpool_limits(limits=1)


def _features(h, kind, log_scale):
    """K-means features of HRDFs; "log" with the scale of the K-means sample (not of the chunk)."""
    if kind == "log":
        s = np.asarray(h, np.float64).sum(axis=3).reshape(len(h), -1)
        return np.log1p(s / log_scale).astype(np.float32)
    return cluster.features(h, kind)


def _coded(H_lin, tr):
    """HRDFs in the codec's transfer (slfcl.transfer), float32 as EOBCodec.encode codes them."""
    gamma, offset = tr
    return H_lin if gamma == 1.0 else np.ascontiguousarray(transfer.forward(H_lin, gamma, offset), np.float32)


def _nearest(F, centres):
    """Index of the nearest centre (first on ties), float64."""
    if len(centres) == 1:
        return np.zeros(len(F), np.int64)
    F = F.astype(np.float64)
    d = (centres * centres).sum(axis=1)[None, :] - 2.0 * F @ centres.T
    return np.argmin(d, axis=1)


def check_task(path, a, b):
    """Checks and layout facts of texels [a, b), and the sum of their valid radiance."""
    with _one_thread():
        src = ChunkedSLF(path)
        H = src.read(a, b)
        mask = src.mask()[a:b]
        texels = src.texels(a, b)
        rows, cols = src.atlas_shape
        out = (texels < 0) | (texels >= np.array([rows, cols]))
        if out.any():
            i, k = np.unravel_index(int(np.argmax(out)), out.shape)
            raise ValueError(f"texel {a + i} has {('row', 'col')[k]} {int(texels[i, k])} outside the atlas {(rows, cols)}")
        default = rows * cols == src.n_texels and np.array_equal(texels, np.stack(np.divmod(np.arange(a, b), cols), axis=1))
        Hv = H[mask]
        index = np.flatnonzero(mask) + a
        for what, bad in (("NaN", np.isnan), ("infinite", np.isinf), ("negative", lambda x: x < 0)):
            m = bad(Hv)
            if m.any():
                i, p, q, ch = np.unravel_index(int(np.argmax(m)), m.shape)
                raise ValueError(f"radiance is {what} at texel {int(index[i])} (atlas row/col {tuple(texels[index[i] - a])}), "
                                 f"direction ({p}, {q}), channel {ch}: {Hv[i, p, q, ch]!r}")
        var = src.read_variance(a, b)
        if var is not None:
            v = var[mask]
            m = ~np.isfinite(v) | (v < 0)
            if m.any():
                i, p, q, ch = np.unravel_index(int(np.argmax(m)), m.shape)
                raise ValueError(f"variance is negative or not finite at texel {int(index[i])}, direction ({p}, {q}), "
                                 f"channel {ch}: {v[i, p, q, ch]!r}")
        return {"default_texels": bool(default), "texels": texels[mask].astype(np.int32),
                "sum": math.fsum(Hv.sum(axis=(1, 2, 3), dtype=np.float64)), "values": int(Hv.size)}


def scan_task(path, a, b, tr, centres, kind, log_scale, weight):
    """Energies, raw labels (nearest centre) and weighted energy of the valid texels of [a, b)."""
    with _one_thread():
        src = ChunkedSLF(path)
        Hv = _coded(src.read(a, b)[src.mask()[a:b]], tr)
        energy = np.sum(Hv.astype(np.float64) ** 2, axis=(1, 2, 3))
        labels = _nearest(_features(Hv, kind, log_scale), centres).astype(np.int32) if len(Hv) else np.zeros(0, np.int32)
        w = rd.tonemap_weight(Hv) if weight == "tonemap" else np.ones(len(Hv))
        return {"energy": energy, "labels": labels, "weighted": math.fsum(w * energy)}


def train_task(path, rows, tr, unit, n_exemplars, sparsity, max_iter, tol, seed):
    """Exemplars of one cluster from its training HRDFs (texel rows of the source)."""
    with _one_thread():
        H = _coded(ChunkedSLF(path).read_rows(rows), tr)
        if unit:
            norms = np.sqrt(np.sum(H.astype(np.float64) ** 2, axis=(1, 2, 3)))
            H = (H / norms[:, None, None, None]).astype(np.float32)
        res = eob.train_cluster(H, n_exemplars, sparsity, max_iter, tol, np.random.default_rng(seed))
        return {"U": res.U, "V": res.V, "energy": res.energy, "train_hrdfs": int(len(rows)),
                "reseeded": res.reseeded, "reverted": res.reverted}


def _chunk_noise(src, a, b, mask, H_lin, bases):
    """("cells", variance in the coded domain) of the valid texels of [a, b) times noise_scale
    (as EOBCodec.encode takes a capture's variance), or None: no noise support."""
    ns = bases.get("noise")
    if ns is None:
        return None
    gamma, offset = bases["transfer"]
    var = src.read_variance(a, b)[mask]
    return "cells", ns["scale"] * transfer.variance(var, H_lin, gamma, offset)


def _chunk_candidates(path, a, b, labels, bases):
    src = ChunkedSLF(path)
    mask = src.mask()[a:b]
    H_lin = src.read(a, b)[mask]
    H = _coded(H_lin, bases["transfer"])
    ns = bases.get("noise")
    noise = _chunk_noise(src, a, b, mask, H_lin, bases)
    cand = rd.candidates(H, labels, bases["U"], bases["V"], bases["cluster_exemplars"], noise,
                         ns["kappa"] if ns else rd.SUPPORT_KAPPA, bases.get("support"))
    return H, cand


def support_task(path, a, b, labels, bases):
    """The chunk's share of the noise support (rd.support_sums): summed over the chunks in order,
    the support is where the sum is > 0, as rd.candidates makes it from every HRDF at once."""
    with _one_thread():
        src = ChunkedSLF(path)
        mask = src.mask()[a:b]
        H_lin = src.read(a, b)[mask]
        H = _coded(H_lin, bases["transfer"])
        noise = _chunk_noise(src, a, b, mask, H_lin, bases)
        return rd.support_sums(H, labels, bases["U"], bases["V"], bases["cluster_exemplars"], noise,
                               bases["noise"]["kappa"])


def _bin_of(v):
    """Histogram bin of positive weighted energies (BINS_PER_OCTAVE per octave)."""
    with np.errstate(divide="ignore"):
        b = np.floor(np.log2(v) * BINS_PER_OCTAVE) - LOG2_LO * BINS_PER_OCTAVE
    return np.clip(np.where(v > 0, b, -1), -1, N_BINS - 1).astype(np.int64)   # -1: zero energy


def _edge(b):
    """The weighted energy at the lower edge of bin b (N_BINS: infinite, nothing kept)."""
    return math.inf if b >= N_BINS else 2.0 ** (b / BINS_PER_OCTAVE + LOG2_LO)


def _rd_pick(cand, a, b_pick, n):
    """Per HRDF its pair: the first round by energy compaction (as rd.rate_distortion starts),
    later rounds by least D + t k at the previous round's threshold t (ties: least D, first)."""
    P = cand.pair_hrdf.size
    mm = cand.rel.shape[1]
    rows = np.arange(P)
    if b_pick is None:
        q = max(1, mm // 16)
        cost, tie = -(1.0 - cand.tail[:, q].astype(np.float64)), np.zeros(P)
    else:
        t = _edge(b_pick)
        ap = a[cand.pair_hrdf]
        with np.errstate(divide="ignore", invalid="ignore"):   # t may be inf (nothing kept): inf * 0
            rt = np.where(ap > 0, t / ap, np.inf)
            k = np.sum(cand.rel > rt[:, None], axis=1)
            D = ap * cand.tail[rows, k]
            cost, tie = D + np.where(k > 0, t * k, 0.0), D
    order = np.lexsort((rows, tie, cost, cand.pair_hrdf))
    first = np.ones(order.size, bool)
    first[1:] = cand.pair_hrdf[order][1:] != cand.pair_hrdf[order][:-1]
    best = np.full(n, -1, np.int64)
    best[cand.pair_hrdf[order][first]] = order[first]
    return best


def _picked_bins(cand, a, best):
    ok = np.flatnonzero(best >= 0)
    v = cand.rel[best[ok]].astype(np.float64) * a[ok][:, None]
    return ok, v, _bin_of(v)


def hist_task(path, a_, b_, labels, bases, weight, b_pick):
    """Sparse histogram (bins, summed weighted energy, counts) of every HRDF's coefficients with
    the pair this round picks."""
    with _one_thread():
        H, cand = _chunk_candidates(path, a_, b_, labels, bases)
        n = len(H)
        w = rd.tonemap_weight(H) if weight == "tonemap" else np.ones(n)
        a = w * cand.energy
        best = _rd_pick(cand, a, b_pick, n)
        _, v, bins = _picked_bins(cand, a, best)
        keep = bins >= 0
        bins, v = bins[keep], v[keep]
        sums = np.bincount(bins, weights=v, minlength=N_BINS)
        counts = np.bincount(bins, minlength=N_BINS)
        nz = np.flatnonzero(counts)
        return {"bins": nz, "sums": sums[nz], "counts": counts[nz]}


def code_task(path, a_, b_, labels, bases, p):
    """Codes and quantised values of texels [a_, b_) (valid ones, in order)."""
    with _one_thread():
        H, cand = _chunk_candidates(path, a_, b_, labels, bases)
        n = len(H)
        energy = cand.energy
        if p["allocation"] == "rd":
            w = rd.tonemap_weight(H) if p["weight"] == "tonemap" else np.ones(n)
            a = w * energy
            best = _rd_pick(cand, a, p["b_pick"], n)
            ok, _, bins = _picked_bins(cand, a, best)
            count = np.zeros(n, np.int64)
            count[ok] = np.sum(bins >= p["b_final"], axis=1)   # energies sorted: the leading ones
            alloc = rd.Allocation(best, count, None, _edge(p["b_final"]), np.zeros(n, bool))
            c = rd.codes(H, bases["U"], bases["V"], cand, alloc)
            total = max(int(p["total"]), 1)
            with np.errstate(divide="ignore", invalid="ignore"):
                noise2 = np.where(w > 0, rd.QUANT_SHARE * p["target"] * c.count / (total * w), np.inf)
        else:
            thr2 = coding.thresholds2(H, p["tolerance"], p["allocation"])
            drop = 1.0 - rd.QUANT_SHARE - bases["basis_share"]
            drop2 = np.where(energy <= thr2, np.inf, drop * thr2)
            alloc = rd.per_hrdf(cand, drop2)
            c = rd.codes(H, bases["U"], bases["V"], cand, alloc)
            noise2 = (1.0 - bases["basis_share"]) * thr2 - c.residual
        noise2 = np.minimum(np.where(np.isnan(noise2), np.inf, np.maximum(noise2, 0.0)), energy)
        qval, step = coding.quantise(c.val, c.offset, noise2)
        # The chunk's per-coefficient sections as the file stores them (rd.file_sections owns the
        # layout); the exemplar numbering needs every chunk, so the driver makes that section.
        coder = SimpleNamespace(U=bases["U"], V=bases["V"], shared=bases["shared"], basis_exp=bases["basis_exp"],
                                basis_dtype=p["basis_dtype"])
        if coder.basis_exp is not None:
            # Position-major layout (coding.pack_coefficients): the chunk's coefficients by
            # position, then exemplar (the global index orders as the stored one), then texel;
            # the driver merges the chunks position by position.
            owner = np.repeat(np.arange(n), c.count)
            order = np.lexsort((c.exemplar[owner], c.idx.astype(np.int64)))
            bounds = np.searchsorted(c.idx[order], np.arange(bases["U"].shape[1] * bases["V"].shape[1] + 1))
            coefs = {"pos_owner": owner[order].astype(np.int32),
                     "pos_val": np.ascontiguousarray(qval.reshape(owner.size, H.shape[3])[order].T),
                     "pos_bounds": bounds.astype(np.int64)}
        else:
            sec = rd.file_sections(coder, c, qval, step, 0)
            coefs = {k: sec[k] for k in PER_COEFFICIENT if k in sec}
        out = {"exemplar": c.exemplar.astype(np.int32), "count": c.count.astype(np.uint32), "step": step,
               "coefs": coefs, "residual": math.fsum(c.residual)}
        if coder.basis_exp is not None:     # which basis columns the chunk uses (rd.file_sections stores only those)
            out["columns"] = rd.used_columns(c, len(bases["U"]), bases["U"].shape[1], bases["V"].shape[1])
        return out


def _position_major_pieces(spill, coded, exemplar, mm, nc):
    """``coef_map``, ``coef_delta`` and ``coef_dz`` (coding.pack_coefficients), the first and last
    as pieces, one per position (and channel): each merges the chunks' coefficients at that position, read from the spilled files
    with positioned reads, so no more than one position's coefficients are in memory."""
    rank = coding.exemplar_rank(exemplar)
    exemplar = np.asarray(exemplar, np.int64)
    base = np.concatenate([[0], np.cumsum([len(c["count"]) for c in coded])])
    nv = int(base[-1])
    bounds = [np.load(os.path.join(spill, f"pos_bounds-{i}.npy")) for i in range(len(coded))]
    lengths = [int(b[-1]) for b in bounds]

    def read(name, i, start, stop, dtype, row=0, rows=1):
        # Row ``row`` of a (rows, length) array saved with np.save: elements [start, stop).
        path = os.path.join(spill, f"{name}-{i}.npy")
        with open(path, "rb") as f:
            version = np.lib.format.read_magic(f)
            (np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0)(f)
            head = f.tell()
        item = np.dtype(dtype).itemsize
        return np.fromfile(path, dtype, stop - start, offset=head + item * (row * lengths[i] + start))

    def at(p):
        """Global owners of position p's coefficients, in stream order, and the order applied."""
        own = np.concatenate([read("pos_owner", i, int(b[p]), int(b[p + 1]), np.int32).astype(np.int64) + base[i]
                              for i, b in enumerate(bounds)])
        order = np.argsort(rank[own], kind="stable")
        return own[order], order

    def row(p):
        own, _ = at(p)
        out = np.zeros((nv + 7) // 8, np.uint8)
        r = rank[own]
        np.bitwise_or.at(out, r >> 3, (128 >> (r & 7)).astype(np.uint8))
        return out

    def values(ch, p):
        """(delta flag, uint16 stream) of channel ch at position p (coding.choose_deltas)."""
        own, order = at(p)
        q = np.concatenate([read("pos_val", i, int(b[p]), int(b[p + 1]), np.int16, ch, nc)
                            for i, b in enumerate(bounds)])[order]
        ex = exemplar[own]
        new_run = np.ones(own.size, bool)
        new_run[1:] = ex[1:] != ex[:-1]
        flag, z = coding.choose_deltas(q[None], new_run, np.zeros(own.size, np.int64), 1)
        return int(flag[0, 0]), z[0]

    flags = np.array([[values(ch, p)[0] for p in range(mm)] for ch in range(nc)], np.uint8)
    total = sum(lengths)
    return {"coef_map": container.Pieces(np.uint8, (mm, (nv + 7) // 8), [lambda p=p: row(p) for p in range(mm)]),
            "coef_delta": flags,
            "coef_dz": container.Pieces(np.uint16, (nc, total),
                                        [lambda ch=ch, p=p: values(ch, p)[1] for ch in range(nc) for p in range(mm)])}


# The driver --------------------------------------------------------------------------------------

class _Runner:
    """Runs a list of task calls in this process or on a Dask client; results in call order."""

    def __init__(self, client, progress):
        self.client, self.progress = client, progress

    def scatter(self, value):
        # In a list: a dict would be scattered item by item under its own keys ("U", ...),
        # shared with any other encode on the same cluster.
        return value if self.client is None else self.client.scatter([value], broadcast=True, hash=False)[0]

    def map(self, fn, calls, desc, unit, keep=None):
        """``keep(i, result)``, when given, is what is stored of each result (as it arrives)."""
        from tqdm.auto import tqdm
        keep = keep or (lambda i, r: r)
        bar = tqdm(total=len(calls), desc=desc, unit=unit, disable=None if self.progress is None else not self.progress)
        out = [None] * len(calls)
        try:
            if self.client is None:
                for i, args in enumerate(calls):
                    out[i] = keep(i, fn(*args))
                    bar.update()
                return out
            import distributed

            from .capture import remote
            tag = uuid.uuid4().hex[:8]
            futures = {self.client.submit(fn, *args, pure=False, retries=remote.RETRIES,
                                          key=f"slfcl-encode-{desc.replace(' ', '-')}-{i}-{tag}"): i
                       for i, args in enumerate(calls)}
            for fut in distributed.as_completed(list(futures), loop=self.client.loop):
                i = futures[fut]
                try:
                    res = fut.result()
                except Exception as e:
                    raise RuntimeError(f"encode task {desc} {i} failed on the cluster: {type(e).__name__}: {e}") from e
                fut.release()
                out[i] = keep(i, res)
                bar.update()
            return out
        finally:
            bar.close()


def _check(codec, chunk_texels, kmeans_sample, max_train, rd_rounds):
    from .eob import EOBCodec
    from .layout import check_number
    if not isinstance(codec, EOBCodec):
        raise TypeError(f"codec must be an EOBCodec, got {type(codec).__name__}")
    if codec.noise not in ("off", "variance"):
        # "variance" uses the chunked SLF's variance.npy (a chunked SLF without one is coded as it
        # is, as EOBCodec.encode codes an SLF without variance); the estimate ("estimate", "auto")
        # needs every candidate of the object.
        raise ValueError(f"streaming encode has no noise estimate: codec noise must be 'variance' (the chunked "
                         f"SLF's own, if it has one) or 'off', got {codec.noise!r}")
    check_number("chunk_texels", chunk_texels, 1, integer=True)
    check_number("kmeans_sample", kmeans_sample, 1, integer=True)
    check_number("max_train", max_train, 1, integer=True)
    check_number("rd_rounds", rd_rounds, 1, 16, integer=True)


def encode_chunked(source, codec=None, chunk_texels: int = CHUNK_TEXELS, workers=None, scheduler=None, client=None,
                   progress=None, kmeans_sample: int = KMEANS_SAMPLE, max_train: int = MAX_TRAIN,
                   rd_rounds: int = 2) -> bytes:
    """EOB file bytes of a chunked SLF (:class:`ChunkedSLF` or its folder), read ``chunk_texels``
    texels at a time. ``workers`` (a new LocalCluster), ``scheduler`` (an address) or ``client``
    run the tasks on Dask; none: in this process. The workers must read the source at the same
    path. The same source, codec and chunk size give the same bytes on any number of workers.
    ``codec.stats_`` gets the encode's figures."""
    from .capture import remote
    from .eob import EOBCodec
    codec = EOBCodec() if codec is None else codec
    _check(codec, chunk_texels, kmeans_sample, max_train, rd_rounds)
    src = source if isinstance(source, ChunkedSLF) else ChunkedSLF(source)
    on_cluster = remote.check_target(workers, scheduler, client)
    n, m1, m2, nc = src.shape
    if codec.train_sparsity > m1 * m2:
        raise ValueError(f"train_sparsity = {codec.train_sparsity} exceeds the m1*m2 = {m1 * m2} coefficients of an HRDF")
    t0 = time.perf_counter()
    if not on_cluster:
        return _encode(src, codec, None, progress, chunk_texels, kmeans_sample, max_train, rd_rounds, t0)
    with remote.open_client(workers, scheduler, client) as (c, _):
        return _encode(src, codec, c, progress, chunk_texels, kmeans_sample, max_train, rd_rounds, t0)


def _kmeans(src, valid_rows, codec, n_clusters, kmeans_sample, chunk_texels, tr):
    """(centres (k, m1*m2) float64, log feature scale) from a uniform sample of valid texels."""
    from sklearn.cluster import KMeans
    rng = np.random.default_rng([codec.random_state, 0x4B4D])
    nv = valid_rows.size
    pick = np.sort(rng.choice(nv, size=min(kmeans_sample, nv), replace=False))
    rows = valid_rows[pick]
    parts = [_coded(src.read_rows(rows[s:s + chunk_texels]), tr) for s in range(0, rows.size, chunk_texels)]
    log_scale = 1.0
    if codec.feature == "log":
        pos = np.concatenate([p.sum(axis=3, dtype=np.float64).ravel() for p in parts])
        pos = pos[pos > 0]
        log_scale = float(np.median(pos)) if pos.size else 1.0
    F = np.concatenate([_features(p, codec.feature, log_scale) for p in parts])
    del parts
    k = min(n_clusters, len(F))
    if k <= 1:
        return np.zeros((1, F.shape[1])), log_scale
    import warnings

    from sklearn.exceptions import ConvergenceWarning
    with _one_thread(), warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)  # duplicate points: fewer clusters, by design
        km = KMeans(n_clusters=k, random_state=codec.random_state, n_init=2).fit(F)
    return km.cluster_centers_.astype(np.float64), log_scale


def _bases(trained, m1, m2, codec, max_energy):
    """Every cluster's exemplars plus the shared DCT pair, at the stored precision
    (rd.prepare_bases, as rd.ObjectCoder prepares them)."""
    Us, Vs, cluster_exemplars = [], [], []
    for res in trained:
        cluster_exemplars.append(list(range(len(Us), len(Us) + len(res["U"]))))
        Us += list(res["U"])
        Vs += list(res["V"])
    shared = len(Us)
    Us.append(eob.dct_basis(m1))
    Vs.append(eob.dct_basis(m2))
    cluster_exemplars = [ex + [shared] for ex in cluster_exemplars]
    U, V, basis_exp, bs = rd.prepare_bases(Us, Vs, shared, m1, m2, codec.basis_dtype, codec.tolerance,
                                           codec.threshold, max_energy)
    return {"U": U, "V": V, "cluster_exemplars": cluster_exemplars, "shared": shared, "basis_exp": basis_exp,
            "basis_share": bs}


def _encode(src, codec, client, progress, chunk_texels, kmeans_sample, max_train, rd_rounds, t0):
    run = _Runner(client, progress)
    seconds = {}
    lap = [time.perf_counter()]

    def done(stage):
        now = time.perf_counter()
        seconds[stage] = now - lap[0]
        lap[0] = now

    n, m1, m2, nc = src.shape
    path = str(src.path)
    n_clusters, n_exemplars = codec._sizes()
    mask = src.mask()
    valid_rows = np.flatnonzero(mask)
    nv = valid_rows.size
    if nv == 0:
        raise ValueError(f"{src.path} has no valid texel to encode")
    chunks = [(a, min(n, a + chunk_texels)) for a in range(0, n, chunk_texels)]
    checks = run.map(check_task, [(path, a, b) for a, b in chunks], "check", "chunk")
    default_texels = all(c["default_texels"] for c in checks)
    texels_valid = None if default_texels else np.concatenate([c["texels"] for c in checks])
    if texels_valid is not None:
        _unique_texels(src, texels_valid, valid_rows)
    # The transfer's offset from the object's mean radiance, as EOBCodec.encode takes it.
    mean = math.fsum(c["sum"] for c in checks) / max(sum(c["values"] for c in checks), 1)
    del checks
    tr = (codec.gamma, transfer.offset_for(np.array([mean])) if codec.gamma < 1 else 0.0)
    done("check")
    centres, log_scale = _kmeans(src, valid_rows, codec, n_clusters, kmeans_sample, chunk_texels, tr)
    done("kmeans")

    scans = run.map(scan_task, [(path, a, b, tr, centres, codec.feature, log_scale, codec.weight) for a, b in chunks],
                    "scan", "chunk")
    energy = np.concatenate([s["energy"] for s in scans])
    raw = np.concatenate([s["labels"] for s in scans])
    weighted = math.fsum(s["weighted"] for s in scans)
    chunk_valid = [len(s["labels"]) for s in scans]
    del scans
    # Dense labels in order of first appearance (as cluster.kmeans numbers them).
    _, first, inv = np.unique(raw, return_index=True, return_inverse=True)
    labels = np.argsort(np.argsort(first))[inv].astype(np.int32)
    del raw, inv
    n_found = int(labels.max()) + 1
    done("scan")

    norms = np.sqrt(energy)
    calls = []
    for c in range(n_found):
        members = np.flatnonzero(labels == c)
        w = norms[members]
        lit = members[w > 0]
        k = min(lit.size, max(1, int(round(codec.train_fraction * members.size))), max_train) if lit.size else 0
        if k:
            rng = np.random.default_rng([codec.random_state, 0x7A, c])
            pw = w[w > 0] / w[w > 0].sum()
            pick = np.sort(rng.choice(lit, size=k, replace=False, p=pw))
        else:
            pick = np.zeros(0, np.int64)
        calls.append((path, valid_rows[pick], tr, codec.threshold != "absolute", n_exemplars, codec.train_sparsity,
                      codec.max_iter, codec.tol, [codec.random_state, 0xE0, c]))
    trained = run.map(train_task, calls, "train EOB", "cluster")
    del norms
    done("train")

    bases = _bases(trained, m1, m2, codec, float(energy.max(initial=0.0)))
    bases["transfer"] = tr
    offs = np.concatenate([[0], np.cumsum(chunk_valid)])
    chunk_labels = [labels[offs[i]:offs[i + 1]] for i in range(len(chunks))]
    noise_from = "off" if codec.noise == "off" else "variance" if src.has_variance else "off (no variance)"
    support_mean = None
    if noise_from == "variance" and codec.noise_kappa > 0:
        # The noise support (rd): one pass summing every chunk's members' energy less kappa times
        # their noise per (cluster, exemplar) and position, in chunk order (the same sums on any workers).
        bases["noise"] = {"scale": codec.noise_scale, "kappa": codec.noise_kappa}
        bases_f = run.scatter(bases)
        sums = run.map(support_task, [(path, a, b, chunk_labels[i], bases_f) for i, (a, b) in enumerate(chunks)],
                       "noise support", "chunk")
        acc = np.zeros_like(sums[0])
        for part in sums:
            acc += part
        bases["support"] = acc > 0
        support_mean = float(bases["support"].mean())
        del sums, acc
        done("noise support")
    bases_f = run.scatter(bases)
    p = {"allocation": codec.threshold, "tolerance": codec.tolerance, "weight": codec.weight}
    b_pick = b_final = None
    total = 0
    if codec.threshold == "rd":
        target = codec.tolerance ** 2 * weighted
        drop_target = (1.0 - rd.QUANT_SHARE - bases["basis_share"]) * target
        for r in range(rd_rounds):
            hists = run.map(hist_task, [(path, a, b, chunk_labels[i], bases_f, codec.weight, b_final)
                                        for i, (a, b) in enumerate(chunks)], f"rd pass {r + 1}", "chunk")
            sums, counts = np.zeros(N_BINS), np.zeros(N_BINS, np.int64)
            for h in hists:                       # chunk order: the same sums on any workers
                sums[h["bins"]] += h["sums"]
                counts[h["bins"]] += h["counts"]
            del hists
            b_pick = b_final
            # Keep bins >= b: the largest b whose smaller bins together stay within the target.
            b_final = int(np.searchsorted(np.cumsum(sums), drop_target, side="right"))
            total = int(counts[b_final:].sum())
        p.update(b_pick=b_pick, b_final=b_final, total=total, target=target)
        done("rd threshold")
    p["basis_dtype"] = codec.basis_dtype
    with tempfile.TemporaryDirectory(prefix="slfcl-encode-") as spill:
        def keep(i, res):
            # Each chunk's coefficients go to disk as they arrive: the file is then packed from
            # them piece by piece, so they are never all in memory.
            for k, v in res.pop("coefs").items():
                np.save(os.path.join(spill, f"{k}-{i}.npy"), v)
                res[k] = v.shape
            return res
        coded = run.map(code_task, [(path, a, b, chunk_labels[i], bases_f, p) for i, (a, b) in enumerate(chunks)],
                        "code", "chunk", keep)
        done("code")
        count = np.concatenate([c["count"] for c in coded])
        offset = np.concatenate([[0], np.cumsum(count, dtype=np.int64)])
        codes = coding.Codes(np.concatenate([c["exemplar"] for c in coded]).astype(np.int64), offset,
                             np.zeros(0, np.uint16), None, None)
        step = np.concatenate([c["step"] for c in coded])
        residual = math.fsum(c["residual"] for c in coded)
        coder = SimpleNamespace(U=bases["U"], V=bases["V"], shared=bases["shared"], basis_exp=bases["basis_exp"],
                                basis_dtype=codec.basis_dtype)
        header = {"n_texels": n, "m1": m1, "m2": m2, "channels": nc, "mapping": src.mapping,
                  "atlas_shape": list(src.atlas_shape), "name": src.name, "slfcl_version": __version__,
                  "codec": codec.get_config()}
        if codec.gamma < 1:
            header["transfer"] = transfer.to_header(*tr)
        sections = {}
        if nv < n:
            sections["mask"] = np.packbits(mask)
        if texels_valid is not None:
            sections["texels"] = texels_valid
        # The per-texel sections (and the bases) from every chunk's codes; the per-coefficient ones
        # (here empty) replaced by the chunks' pieces on disk.
        columns = None
        if bases["basis_exp"] is not None:
            columns = tuple(np.logical_or.reduce([c["columns"][k] for c in coded]) for k in (0, 1))
        sections.update(rd.file_sections(coder, codes, np.zeros((0, nc), np.int16), step, n_found, coefficients=False,
                                         columns=columns))
        if "coef_map" in sections:
            sections.update(_position_major_pieces(spill, coded, sections["exemplar"], m1 * m2, nc))
        for k, axis in PER_COEFFICIENT.items():
            if k not in sections:
                continue
            if any(k not in c for c in coded):
                raise RuntimeError(f"section {k!r} is missing from a chunk's codes")
            shape = list(sections[k].shape)
            shape[axis] = sum(c[k][axis] for c in coded)
            files = [os.path.join(spill, f"{k}-{i}.npy") for i in range(len(chunks))]
            if axis == 0:
                pieces = [lambda f=f: np.load(f) for f in files]
            else:                                   # planar (C, total): channel by channel
                pieces = [lambda f=f, ch=ch: np.load(f)[ch] for ch in range(shape[0]) for f in files]
            sections[k] = container.Pieces(sections[k].dtype, shape, pieces)
        missing = set(sections) - set(PER_COEFFICIENT) - {"mask", "texels", "U", "V", "basis_step", "shared_dct",
                                                           "exemplar", "count", "step", "coef_map", "coef_delta", "coef_dz"}
        if missing:   # a section this encoder does not know how to gather from chunks
            raise RuntimeError(f"streaming encode cannot assemble section(s) {sorted(missing)}")
        data = container.pack(header, sections)
    done("pack")
    codec.stats_ = {"seconds": seconds, "total_s": time.perf_counter() - t0, "streaming": True,
                    "chunks": len(chunks), "chunk_texels": chunk_texels, "clusters": n_found,
                    "exemplars_trained": len(bases["U"]) - 1, "exemplars_stored": int(sections["U"].shape[0]),
                    "dct_exemplar_used": "shared_dct" in sections, "pruned": False,
                    "mean_count": float(count.mean()), "residual2": residual, "rd_bin": b_final,
                    "noise": noise_from, "noise_support": support_mean,
                    "training": [{k: t[k] for k in ("energy", "train_hrdfs", "reseeded", "reverted")} for t in trained],
                    "bytes": len(data), "raw_bytes": nv * m1 * m2 * nc * 4}
    return data
