"""The reading layer every input file goes through (SLF .exr / .npz / .npy, chunked SLF folders,
G-buffers, frames, JSON configs): whatever a file holds, the answer is its content or a
:class:`FormatError` (a ValueError) naming the file, the field and the value.

- only regular files are opened (a FIFO would block, ``/dev/zero`` never ends), JSON at most
  ``JSON_MAX_BYTES``;
- JSON is parsed only after its nesting depth is checked (Python's parser recurses), without NaN,
  Infinity, numbers beyond float range or a key given twice (:mod:`slfcl.strict_json`), and every
  field's type and range is checked where it is read;
- array sizes are checked against the bytes the file holds *before* anything is allocated: an
  ``.npy`` header (alone or inside an ``.npz`` member) must declare exactly the bytes that follow
  it, a compressed member at most what its compressed bytes can inflate to; an EXR's data windows
  at most what its bytes can decompress to;
- OpenEXR's own complaints (printed by its C++ code) are caught and become the error's text.
"""
from __future__ import annotations

import math
import os
import re
import stat
import zipfile
import zlib
from pathlib import Path

import numpy as np

from . import strict_json
from .container import FormatError
from .quiet import captured_output as _captured_output

JSON_MAX_BYTES = 1 << 20       # a config, an info.json, a header attribute
JSON_MAX_DEPTH = 32
# zlib's deflate inflates at most ~1032:1; EXR adds a little per chunk: what a file of B bytes can
# hold uncompressed is bounded by INFLATE_MAX * B + INFLATE_SLACK.
INFLATE_MAX = 1100
INFLATE_SLACK = 1 << 16


# Files -------------------------------------------------------------------------------------------

def regular_file(path, what: str = "file") -> Path:
    """``path`` as a Path if it is a regular file (links followed); ValueError otherwise."""
    path = Path(path)
    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise ValueError(f"{path}: no such file ({what})") from None
    except OSError as e:
        raise ValueError(f"{path}: cannot read this {what} ({e.strerror or e})") from None
    if not stat.S_ISREG(st.st_mode):
        kind = ("a folder" if stat.S_ISDIR(st.st_mode) else "a FIFO" if stat.S_ISFIFO(st.st_mode)
                else "a device" if stat.S_ISCHR(st.st_mode) or stat.S_ISBLK(st.st_mode) else "not a regular file")
        raise FormatError(f"{path}: {what} is {kind}, not a regular file")
    return path


def read_bytes(path, limit: int, what: str = "file") -> bytes:
    """The bytes of a regular file of at most ``limit`` bytes (opened without blocking)."""
    path = regular_file(path, what)
    fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
    try:
        if not stat.S_ISREG(os.fstat(fd).st_mode):      # replaced since the check
            raise FormatError(f"{path}: {what} is not a regular file")
        with os.fdopen(fd, "rb", closefd=False) as f:
            data = f.read(limit + 1)
    finally:
        os.close(fd)
    if len(data) > limit:
        raise FormatError(f"{path}: {what} is larger than {limit} bytes")
    return data


# JSON --------------------------------------------------------------------------------------------

_TOKENS = re.compile(r'"(?:[^"\\]|\\.)*"|[\[\]{}]')


def parse_json(text, where: str, max_depth: int = JSON_MAX_DEPTH, max_bytes: int = JSON_MAX_BYTES):
    """JSON ``text`` (str or bytes) parsed: FormatError naming ``where`` if it is too large, nested
    deeper than ``max_depth``, holds NaN / Infinity or does not parse."""
    if isinstance(text, (bytes, bytearray)):
        try:
            text = bytes(text).decode("utf-8")
        except UnicodeDecodeError as e:
            raise FormatError(f"{where}: not UTF-8 text ({e})") from None
    if not isinstance(text, str):
        raise FormatError(f"{where}: expected JSON text, got {type(text).__name__}")
    if len(text) > max_bytes:
        raise FormatError(f"{where}: JSON of {len(text)} characters exceeds {max_bytes}")
    depth = 0
    for m in _TOKENS.finditer(text):
        t = m.group()
        if t in "[{":
            depth += 1
            if depth > max_depth:
                raise FormatError(f"{where}: JSON nested deeper than {max_depth} levels")
        elif t in "]}":
            depth -= 1
    try:
        return strict_json.loads(text)
    except (ValueError, RecursionError) as e:
        raise FormatError(f"{where}: not valid JSON ({e})") from None


def json_file(path, what: str = "JSON file", max_bytes: int = JSON_MAX_BYTES):
    path = Path(path)
    return parse_json(read_bytes(path, max_bytes, what), str(path), max_bytes=max_bytes)


def check_int(value, where: str, lo: int | None = None, hi: int | None = None) -> int:
    """An integer (not a bool, not a float, however integral) in [lo, hi]."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        raise FormatError(f"{where} = {value!r} is not an integer")
    v = int(value)
    if (lo is not None and v < lo) or (hi is not None and v > hi):
        rng = f"[{'' if lo is None else lo}, {'' if hi is None else hi}]"
        raise FormatError(f"{where} = {v} is outside {rng}")
    return v


def check_str(value, where: str, allow_empty: bool = True) -> str:
    if not isinstance(value, str) or (not allow_empty and not value):
        raise FormatError(f"{where} = {value!r} is not a {'' if allow_empty else 'non-empty '}string")
    return value


def check_dict(value, where: str) -> dict:
    if not isinstance(value, dict):
        raise FormatError(f"{where} is a {type(value).__name__} ({_short(value)}), not a JSON object")
    return value


def check_names(value, where: str) -> list:
    """A list of unique non-empty strings."""
    if not isinstance(value, list):
        raise FormatError(f"{where} is a {type(value).__name__} ({_short(value)}), not a list of names")
    for i, n in enumerate(value):
        check_str(n, f"{where}[{i}]", allow_empty=False)
    seen = set()
    for n in value:
        if n in seen:
            raise FormatError(f"{where} names {n!r} twice")
        seen.add(n)
    return value


def _short(v, n=60):
    r = repr(v)
    return r if len(r) <= n else r[:n] + "..."


# .npy and .npz -----------------------------------------------------------------------------------

def npy_header(f, where: str):
    """(shape, fortran_order, dtype, data bytes) of the .npy stream ``f`` (at its start), the
    header checked: a plain numeric or bool dtype (no objects, no fields), non-negative dims."""
    try:
        version = np.lib.format.read_magic(f)
        if version == (1, 0):
            shape, fortran, dtype = np.lib.format.read_array_header_1_0(f, max_header_size=10000)
        elif version in ((2, 0), (3, 0)):
            shape, fortran, dtype = np.lib.format.read_array_header_2_0(f, max_header_size=10000)
        else:
            raise ValueError(f"unknown .npy version {version}")
    except Exception as e:   # numpy parses the header with tokenize and ast: any of their errors
        raise FormatError(f"{where}: not a readable .npy header ({type(e).__name__}: {_one_line(e)})") from None
    if dtype.hasobject or dtype.fields is not None or dtype.subdtype is not None \
            or dtype.kind not in "biufcU" or dtype.itemsize == 0:
        raise FormatError(f"{where}: dtype {dtype} is not a plain numeric array type")
    if any(not isinstance(d, int) or d < 0 for d in shape):
        raise FormatError(f"{where}: impossible shape {shape}")
    return tuple(shape), bool(fortran), dtype, math.prod(shape) * dtype.itemsize


def _array_from(f, shape, fortran, dtype, nbytes, where):
    """The array the header describes, read straight into its own buffer (one copy of the data)."""
    buf = np.empty(nbytes, np.uint8)
    view, done = memoryview(buf), 0
    while done < nbytes:
        k = f.readinto(view[done:done + (1 << 26)])
        if not k:
            raise FormatError(f"{where}: ends after {done} of the {nbytes} data bytes its header declares")
        done += k
    if f.read(1):
        raise FormatError(f"{where}: holds more bytes than its header's {dtype} {shape} declares")
    return buf.view(dtype).reshape(shape, order="F" if fortran else "C")


def load_npy(path, what: str = ".npy file") -> np.ndarray:
    """The array of a .npy file, its declared size checked against the file's before it is read."""
    path = regular_file(path, what)
    with open(path, "rb") as f:
        shape, fortran, dtype, nbytes = npy_header(f, str(path))
        have = os.fstat(f.fileno()).st_size - f.tell()
        if have != nbytes:
            raise FormatError(f"{path}: header declares {dtype} {shape} ({nbytes} bytes), the file holds {have}")
        return _array_from(f, shape, fortran, dtype, nbytes, str(path))


class Npz:
    """An .npz archive read member by member, each member's declared size checked against what the
    archive's bytes can hold before it is read. ``with Npz(path) as z: z.array("names")``."""

    def __init__(self, path):
        self.path = regular_file(path, ".npz file")
        try:
            self._zip = zipfile.ZipFile(self.path)
            names = self._zip.namelist()
        except (zipfile.BadZipFile, OSError, ValueError, EOFError, NotImplementedError, zlib.error) as e:
            raise FormatError(f"{self.path}: not a readable .npz file ({_one_line(e)})") from None
        seen = set()
        for n in names:
            if n in seen:
                raise FormatError(f"{self.path}: member {n!r} appears twice")
            seen.add(n)
        self.files = [n[:-4] for n in names if n.endswith(".npy")]

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self._zip.close()

    def __contains__(self, key):
        return key in self.files

    def array(self, key: str) -> np.ndarray:
        where = f"{self.path}: member {key!r}"
        if key not in self.files:
            raise FormatError(f"{self.path}: no member {key!r}")
        info = self._zip.getinfo(key + ".npy")
        bound = info.file_size if info.compress_type == zipfile.ZIP_STORED else INFLATE_MAX * info.compress_size + INFLATE_SLACK
        try:
            with self._zip.open(info) as f:
                shape, fortran, dtype, nbytes = npy_header(f, where)
                if nbytes > min(info.file_size, bound):
                    raise FormatError(f"{where}: header declares {dtype} {shape} ({nbytes} bytes), more than the "
                                      f"{min(info.file_size, bound)} bytes the member can hold")
                return _array_from(f, shape, fortran, dtype, nbytes, where)
        except FormatError:
            raise
        except (zipfile.BadZipFile, zlib.error, OSError, EOFError, ValueError, NotImplementedError) as e:
            raise FormatError(f"{where}: damaged ({_one_line(e)})") from None


def _one_line(e) -> str:
    return " ".join(str(e).split()) or type(e).__name__


# OpenEXR -----------------------------------------------------------------------------------------

def _exr():
    try:
        import OpenEXR
    except ImportError as e:  # pragma: no cover - OpenEXR is a hard dependency
        raise RuntimeError("reading/writing EXR needs the OpenEXR package: pip install OpenEXR") from e
    return OpenEXR


def _window(header, where):
    dw = header.get("dataWindow")
    try:
        (x0, y0), (x1, y1) = (tuple(int(v) for v in p) for p in dw)
    except (TypeError, ValueError):
        raise FormatError(f"{where}: dataWindow {dw!r} is not ((x0, y0), (x1, y1))") from None
    if (x0, y0) != (0, 0) or x1 < x0 or y1 < y0:
        raise FormatError(f"{where}: dataWindow {((x0, y0), (x1, y1))} does not start at (0, 0) or is empty")
    return y1 + 1, x1 + 1


def read_exr(path, what: str = "EXR file"):
    """[(part name, header dict, {channel: 2-D array})] of an OpenEXR file: the headers are read
    first and every part's data window checked against the file's size, only then the pixels."""
    path = regular_file(path, what)
    OpenEXR = _exr()
    size = os.path.getsize(path)
    with _captured_output() as said:
        try:
            heads = OpenEXR.File(str(path), header_only=True)
            headers = [(p.name(), dict(p.header)) for p in heads.parts]
        except Exception as e:  # OpenEXR raises RuntimeError/ValueError with its own text
            headers, err = None, e
    if headers is None:
        raise FormatError(f"{path}: not a readable OpenEXR file ({_one_line(err)})") from None
    if not headers:
        raise FormatError(f"{path}: OpenEXR file without parts")
    total = 0
    names = set()
    for i, (name, h) in enumerate(headers):
        where = f"{path}: part {name!r}" if name else f"{path}: part {i}"
        if name in names:
            raise FormatError(f"{path}: part name {name!r} appears twice")
        names.add(name)
        if str(h.get("type", "")).split(".")[-1] not in ("scanlineimage", ""):
            raise FormatError(f"{where}: storage {h.get('type')} is not a scanline image")
        rows, cols = _window(h, where)
        chans = h.get("channels")
        total += rows * cols * 4 * max(len(chans) if isinstance(chans, list) else 1, 1)   # at most 4 bytes a value
    bound = INFLATE_MAX * size + INFLATE_SLACK
    if total > bound:
        raise FormatError(f"{path}: its data windows declare {total} bytes of pixels, more than its "
                          f"{size} bytes can hold")
    with _captured_output() as said:
        try:
            f = OpenEXR.File(str(path), separate_channels=True)
            parts = [(p.name(), dict(p.header), {k: c.pixels for k, c in p.channels.items()}) for p in f.parts]
        except Exception as e:
            parts, err = None, e
    if parts is None:
        raise FormatError(f"{path}: not a readable OpenEXR file ({_one_line(err)})") from None
    if len(parts) != len(headers):
        why = "; ".join(said[:2]) or "pixel data unreadable"
        raise FormatError(f"{path}: {len(headers) - len(parts)} of its {len(headers)} part(s) could not be read "
                          f"(truncated or damaged: {why})")
    for name, h, chans in parts:
        rows, cols = _window(h, f"{path}: part {name!r}")
        for k, a in chans.items():
            if not isinstance(a, np.ndarray) or a.shape != (rows, cols):
                raise FormatError(f"{path}: part {name!r} channel {k!r} is not a {rows}x{cols} plane")
    return parts
