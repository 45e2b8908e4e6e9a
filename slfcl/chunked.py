"""The chunked SLF: an SLF on disk as a folder of numpy files, read by ranges or samples of texels,
so an encode's memory follows its chunk, not the SLF (:func:`slfcl.eob.encode_chunked`); and
:class:`MemorySource`, the same reads served from an in-memory SLF.

The folder: ``radiance.npy`` (N, m1, m2, C) float32 in C order, ``mask.npy`` (N,) bool,
``texels.npy`` (N, 2) int32, optional ``variance.npy`` (radiance's shape, float32: the variance
of each cell's Monte-Carlo mean) and ``info.json`` (atlas_shape, mapping, name). Chosen over Zarr:
no new dependency, every texel's HRDF is one contiguous run of bytes, so any chunk (a range of
texels, fixed at encode time, not at write time) or any sample of texels is one positioned read,
and float32 radiance barely compresses. Reads go through ``readinto`` (not ``mmap``): pages of a
mapped file count in the reader's resident memory.
"""
from __future__ import annotations

import json
import math
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np

from ._version import __version__
from .container import FormatError
from .hemisphere import MAPPINGS

FORMAT_NAME = "slfcl-chunked-slf"
FORMAT_VERSION = 1
CHUNK_TEXELS = 8192        # ~25 MB of 16x16x3 radiance; with its candidates ~0.4 GB per task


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
    cached_chunks = 64        # chunks' candidates an encode may keep between passes (slfcl.eob.coder's bytes bound)
    """An SLF on disk (see the module docstring), read by ranges or samples of texels."""

    def __init__(self, path):
        self.path = Path(path)
        if not self.path.is_dir():
            raise FormatError(f"chunked SLF {self.path} is not a folder (write one with slfcl.chunked.write_chunked)")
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

    def read_rows(self, rows: np.ndarray, variance: bool = False) -> np.ndarray:
        """Radiance (or ``variance``) of the given texels (sorted, increasing), runs of neighbours
        read at once."""
        rows = np.asarray(rows, np.int64)
        out = np.empty((rows.size,) + self.shape[1:], np.float32)
        if rows.size == 0:
            return out
        if np.any(np.diff(rows) <= 0) or rows[0] < 0 or rows[-1] >= self.n_texels:
            raise ValueError("rows must be increasing texel indices inside the SLF")
        cut = np.flatnonzero(np.diff(rows) != 1) + 1
        starts = np.concatenate([[0], cut])
        ends = np.concatenate([cut, [rows.size]])
        if variance and not self.has_variance:
            raise ValueError(f"{self.path} has no variance.npy")
        with open(self.path / ("variance.npy" if variance else "radiance.npy"), "rb", buffering=0) as f:
            for s, e in zip(starts, ends):
                self._read_into(f, int(rows[s]), out[s:e], "early", self._var_offset if variance else None)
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


def unique_texels(src, texels, rows):
    """FormatError naming two texels (rows of the source) that share an atlas position."""
    flat = texels[:, 0].astype(np.int64) * src.atlas_shape[1] + texels[:, 1]
    order = np.argsort(flat, kind="stable")
    same = np.flatnonzero(flat[order][1:] == flat[order][:-1])
    if same.size:
        i, j = sorted((int(rows[order[same[0]]]), int(rows[order[same[0] + 1]])))
        raise FormatError(f"chunked SLF {src.path}: texels {i} and {j} share atlas position "
                          f"{tuple(int(v) for v in texels[order[same[0]]])}")


class MemorySource:
    """An in-memory SLF served with :class:`ChunkedSLF`'s reads (the encoder's one-chunk driver)."""
    cached_chunks = 16        # the encoder may keep this many chunks' candidates between passes

    def __init__(self, slf):
        from .layout import as_slf
        self.slf = as_slf(slf)
        self.shape = tuple(self.slf.radiance.shape)
        self.atlas_shape, self.mapping, self.name = tuple(self.slf.atlas_shape), self.slf.mapping, self.slf.name
        self.has_variance = self.slf.variance is not None
        self.path = f"SLF {self.name!r}" if self.name else "the SLF"

    @property
    def n_texels(self) -> int:
        return self.shape[0]

    def mask(self) -> np.ndarray:
        return self.slf.mask

    def texels(self, a=0, b=None) -> np.ndarray:
        return np.asarray(self.slf.texels[a:b])

    def read(self, a: int, b: int) -> np.ndarray:
        return self.slf.radiance[a:b]

    def read_variance(self, a: int, b: int):
        return None if self.slf.variance is None else self.slf.variance[a:b]

    def read_rows(self, rows, variance: bool = False) -> np.ndarray:
        return (self.slf.variance if variance else self.slf.radiance)[np.asarray(rows, np.int64)]
