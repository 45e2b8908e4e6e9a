"""The ``.slfc`` container: a versioned, checksummed, bounded file of one JSON header and named
numpy arrays ("sections"). Every codec writes its arrays through :func:`pack` and reads them back
with :func:`unpack`; the byte layout is specified in ``docs/FORMAT.md``.

Reading is defensive: every length, offset, count and shape in a file is checked against the
file's own length and the documented limits before anything is allocated, every byte is covered
by a CRC32 or must be zero padding, and anything wrong raises :class:`FormatError` naming what and
where (byte offset or section name). Decoded arrays total at most ``MAX_ZSTD_RATIO`` (32768)
times the file length, the most zstd can legitimately expand to; the reader allocates those
arrays plus one section's decompressed bytes, and nothing a size field asks for unchecked.
"""
from __future__ import annotations

import contextlib
import json
import math
import os
import secrets
import struct
import zlib
from collections.abc import Mapping

import numpy as np
import zstandard

from . import strict_json

__all__ = ["FormatError", "FORMAT_VERSION", "Pieces", "pack", "unpack", "save", "load", "describe"]


class FormatError(ValueError):
    """A damaged, truncated, foreign or unsupported ``.slfc`` file; the message says what and where."""


# \x89 catches 7-bit channels, \r\n and the lone \n catch newline conversion, \x1a stops DOS `type`
# (the PNG trick); "SLF" lets a human spot the file in a hex dump.
MAGIC = b"\x89SLF\r\n\x1a\n"
FORMAT_VERSION = 1
ALIGN = 8
ZSTD_LEVEL = 9                 # level 19: a few % smaller, over 20x slower (docs/FORMAT.md, tools/zstd_sections.py)
MAX_HEADER_BYTES = 16 << 20
MAX_SECTIONS = 65535
MAX_NAME_BYTES = 255
MAX_NDIM = 32                  # numpy 1.x's limit, so files stay readable everywhere
MAX_JSON_DEPTH = 64
MAX_ZSTD_RATIO = 32768         # a zstd block holds <= 128 KiB and costs >= 4 bytes
MAX_ELEMENTS_BYTES = 1 << 62   # prod(max(d, 1)) * itemsize, so numpy can create even empty shapes

# magic, version, flags, header_len, table_len, n_sections, header_crc, table_crc, reserved, prelude_crc
_PRELUDE = struct.Struct("<8sHHIIIIIII")
PRELUDE_SIZE = _PRELUDE.size   # 40
# name_len, dtype code, compression code, ndim, crc32(stored), raw_len, stored_len, offset
_ENTRY = struct.Struct("<BBBBIQQQ")
_U64 = struct.Struct("<Q")

# Codes are part of the format: never renumber, only append.
_DTYPES: dict[int, np.dtype] = {
    1: np.dtype("|b1"), 2: np.dtype("|u1"), 3: np.dtype("|i1"),
    4: np.dtype("<u2"), 5: np.dtype("<i2"), 6: np.dtype("<u4"), 7: np.dtype("<i4"),
    8: np.dtype("<u8"), 9: np.dtype("<i8"),
    10: np.dtype("<f2"), 11: np.dtype("<f4"), 12: np.dtype("<f8"),
}
_DTYPE_CODE = {(dt.kind, dt.itemsize): code for code, dt in _DTYPES.items()}
NONE, ZSTD, ZSTD_SHUFFLE = 0, 1, 2
_COMPRESSIONS = {NONE: "none", ZSTD: "zstd", ZSTD_SHUFFLE: "zstd-shuffle"}
_MODES = ("auto", "zstd", "none")


def _align(n: int) -> int:
    return (n + ALIGN - 1) // ALIGN * ALIGN


# ----------------------------------------------------------------------------------------- writing

def _encode_header(header) -> bytes:
    if not isinstance(header, dict):
        raise TypeError(f"header must be a dict, got {type(header).__name__}")
    strict_json.check_safe(header, "header", MAX_JSON_DEPTH)
    try:
        # ASCII-only text (\u escapes) so any string, lone surrogates included, round-trips.
        text = json.dumps(header, sort_keys=True, ensure_ascii=True, allow_nan=False,
                          separators=(",", ":")).encode("utf-8")
    except ValueError as e:   # e.g. ints beyond Python's int-to-str digit limit
        raise ValueError(f"header cannot be written as JSON: {e}") from None
    if len(text) > MAX_HEADER_BYTES:
        raise ValueError(f"header is {len(text)} bytes of JSON, more than {MAX_HEADER_BYTES}")
    return text


def _check_name(name) -> bytes:
    if not isinstance(name, str):
        raise TypeError(f"section name {name!r} must be a str, got {type(name).__name__}")
    if not (1 <= len(name) <= MAX_NAME_BYTES) or not all(" " <= ch <= "~" for ch in name):
        raise ValueError(f"section name {name!r} must be 1..{MAX_NAME_BYTES} printable ASCII characters")
    return name.encode("ascii")


def _zstd_compressor() -> zstandard.ZstdCompressor:
    # Fixed level, no checksum (CRC32 covers it), no dict id, single thread: deterministic bytes.
    return zstandard.ZstdCompressor(level=ZSTD_LEVEL, write_checksum=False, write_content_size=True,
                                    write_dict_id=False, threads=0)


def _shuffle(raw: bytes, itemsize: int) -> bytes:
    """Byte planes: all first bytes, then all second bytes... (float exponents compress, mantissas don't)."""
    return np.frombuffer(raw, np.uint8).reshape(-1, itemsize).T.tobytes()


def _unshuffle(buf: bytes, itemsize: int) -> np.ndarray:
    return np.ascontiguousarray(np.frombuffer(buf, np.uint8).reshape(itemsize, -1).T).reshape(-1)


class Pieces:
    """A section given in pieces: arrays (or callables returning them) whose elements, piece after
    piece in C order, are the section's. ``pack`` compresses them as one zstd stream, a piece at a
    time, so the whole raw section is never in memory (unless it is stored uncompressed); the file
    is an ordinary .slfc file."""

    def __init__(self, dtype, shape, pieces):
        self.dtype, self.shape, self.pieces = np.dtype(dtype), tuple(int(d) for d in shape), list(pieces)

    def arrays(self):
        for p in self.pieces:
            a = np.ascontiguousarray(p() if callable(p) else p)
            if a.dtype != self.dtype:
                raise TypeError(f"a piece is {a.dtype}, the section {self.dtype}")
            yield a.reshape(-1)


def _pick(mode: str, raw_len: int, plain: bytes, shuffled: bytes | None) -> tuple[bytes, int] | None:
    """(stored bytes, compression code) of the smaller zstd stream (plain on a tie), or None where
    the section stays raw: "auto" keeps it raw unless zstd makes it strictly smaller; the ratio
    guard never triggers for real zstd output but keeps pack from writing what unpack rejects."""
    best = (plain, ZSTD) if shuffled is None or len(plain) <= len(shuffled) else (shuffled, ZSTD_SHUFFLE)
    if (mode == "zstd" or len(best[0]) < raw_len) and raw_len <= MAX_ZSTD_RATIO * len(best[0]):
        return best
    return None


def _encode_pieces(name: str, sec: Pieces, mode: str, cctx) -> tuple[int, int, tuple, int, bytes]:
    code = _DTYPE_CODE.get((sec.dtype.kind, sec.dtype.itemsize))
    if code is None or sec.dtype.kind == "b" or sec.dtype.byteorder == ">":
        raise TypeError(f"section {name!r}: pieces of dtype {sec.dtype} cannot be stored")
    size = sec.dtype.itemsize
    raw_len = math.prod(sec.shape) * size

    def stream(planes):
        c, out, n = cctx.compressobj(size=raw_len), [], 0
        for b in planes:
            n += len(b)
            out.append(c.compress(b))
        if n != raw_len:
            raise ValueError(f"section {name!r}: pieces hold {n // size} elements, shape {sec.shape} needs {raw_len // size}")
        return b"".join(out + [c.flush()])

    if mode != "none" and raw_len > 0:
        plain = stream(a.tobytes() for a in sec.arrays())
        shuffled = None if size == 1 else \
            stream(a.view(np.uint8).reshape(-1, size)[:, k].tobytes() for k in range(size) for a in sec.arrays())
        best = _pick(mode, raw_len, plain, shuffled)     # byte planes above: as _shuffle makes them
        if best is not None:
            return code, best[1], sec.shape, raw_len, best[0]
    raw = b"".join(a.tobytes() for a in sec.arrays())
    if len(raw) != raw_len:
        raise ValueError(f"section {name!r}: pieces hold {len(raw) // size} elements, shape {sec.shape} needs {raw_len // size}")
    return code, NONE, sec.shape, raw_len, raw


def _encode_section(name: str, arr, mode: str, cctx) -> tuple[int, int, tuple, int, bytes]:
    """-> (dtype code, compression code, shape, raw length, stored bytes)."""
    if isinstance(arr, Pieces):
        return _encode_pieces(name, arr, mode, cctx)
    if isinstance(arr, np.generic):   # numpy scalars come back as 0-d arrays
        arr = np.asarray(arr)
    if not isinstance(arr, np.ndarray):
        raise TypeError(f"section {name!r} must be a numpy array, got {type(arr).__name__}")
    code = _DTYPE_CODE.get((arr.dtype.kind, arr.dtype.itemsize)) if arr.dtype.fields is None else None
    if code is None:
        raise TypeError(f"section {name!r} has dtype {arr.dtype}, which .slfc cannot store; supported: "
                        + ", ".join(str(d.name) for d in _DTYPES.values()))
    if arr.ndim > MAX_NDIM:
        raise ValueError(f"section {name!r} has {arr.ndim} dimensions, more than {MAX_NDIM}")
    dt = _DTYPES[code]
    if dt.kind == "b":   # a bool view of arbitrary bytes would not round-trip; store exactly 0/1
        raw = (np.ascontiguousarray(arr).view(np.uint8) != 0).view(np.uint8).tobytes()
    else:
        raw = np.ascontiguousarray(arr, dtype=dt).tobytes()
    raw_len = len(raw)
    stored, comp = raw, NONE
    if mode != "none" and (raw_len > 0 or mode == "zstd"):
        plain = cctx.compress(raw)
        shuffled = cctx.compress(_shuffle(raw, dt.itemsize)) if dt.itemsize > 1 and raw_len > 0 else None
        stored, comp = _pick(mode, raw_len, plain, shuffled) or (raw, NONE)
    return code, comp, tuple(int(d) for d in arr.shape), raw_len, stored


def pack(header: dict, sections: Mapping[str, np.ndarray], compress: str = "auto") -> bytes:
    """Serialise a JSON-safe ``header`` and named arrays into ``.slfc`` bytes (layout: docs/FORMAT.md).

    ``compress``: ``"auto"`` (zstd per section only where it makes the section smaller),
    ``"zstd"`` (every section) or ``"none"``. Deterministic: the same input gives the same bytes.
    Sections keep their order. Raises TypeError/ValueError for input it cannot store exactly.
    """
    if compress not in _MODES:
        raise ValueError(f"compress must be one of {', '.join(_MODES)}; got {compress!r}")
    htext = _encode_header(header)
    if not isinstance(sections, Mapping):
        raise TypeError(f"sections must be a mapping name -> numpy array, got {type(sections).__name__}")
    if len(sections) > MAX_SECTIONS:
        raise ValueError(f"{len(sections)} sections, more than {MAX_SECTIONS}")
    cctx = _zstd_compressor() if compress != "none" else None
    encoded = []
    for name, arr in sections.items():
        bname = _check_name(name)
        encoded.append((bname,) + _encode_section(name, arr, compress, cctx))
    table_len = sum(_ENTRY.size + len(e[0]) + 8 * len(e[3]) for e in encoded)
    table_off = _align(PRELUDE_SIZE + len(htext))
    pos = _align(table_off + table_len)
    table, payload = [], []
    for bname, code, comp, shape, raw_len, stored in encoded:
        table.append(_ENTRY.pack(len(bname), code, comp, len(shape), zlib.crc32(stored),
                                 raw_len, len(stored), pos) + bname + b"".join(_U64.pack(d) for d in shape))
        payload += [stored, bytes(_align(len(stored)) - len(stored))]
        pos = _align(pos + len(stored))
    tbytes = b"".join(table)
    pre = _PRELUDE.pack(MAGIC, FORMAT_VERSION, 0, len(htext), len(tbytes), len(encoded),
                        zlib.crc32(htext), zlib.crc32(tbytes), 0, 0)
    pre = pre[:-4] + struct.pack("<I", zlib.crc32(pre[:-4]))
    out = b"".join([pre, htext, bytes(table_off - PRELUDE_SIZE - len(htext)), tbytes,
                    bytes(_align(table_off + len(tbytes)) - table_off - len(tbytes))] + payload)
    if len(out) != pos:   # layout arithmetic here and in _parse must agree
        raise RuntimeError(f"slfc layout error: {len(out)} bytes written, {pos} planned")
    return out


# ----------------------------------------------------------------------------------------- reading

def _view(data) -> memoryview:
    if isinstance(data, (bytes, bytearray, memoryview)):
        mv = memoryview(data)
        if mv.ndim != 1 or mv.itemsize != 1:
            try:
                mv = mv.cast("B")
            except TypeError:
                raise TypeError("data must be a C-contiguous bytes-like object") from None
        return mv
    raise TypeError(f"data must be bytes, bytearray or memoryview, got {type(data).__name__}")


def _check_magic(head: bytes, n: int) -> None:
    if head[:len(MAGIC)] == MAGIC:
        return
    if len(head) < len(MAGIC) and MAGIC.startswith(head):
        raise FormatError(f"truncated .slfc file: only {n} bytes (the magic alone is {len(MAGIC)})")
    if head[:4] == MAGIC[:4]:
        raise FormatError(f"damaged .slfc magic {head[:8]!r} at byte 0 (expected {MAGIC!r}); a "
                          "text-mode transfer (newline conversion) damages .slfc files")
    raise FormatError(f"not an .slfc file: magic {head[:8]!r} at byte 0 (expected {MAGIC!r})")


class _Entry:
    __slots__ = ("index", "name", "dtype", "comp", "shape", "crc", "raw_len", "stored_len", "offset", "at", "next")

    def where(self) -> str:
        return f"section {self.name!r} (table entry {self.index} at byte {self.at})"

    def describe(self) -> dict:
        return {"name": self.name, "dtype": self.dtype.name, "shape": list(self.shape),
                "raw_bytes": self.raw_len, "stored_bytes": self.stored_len,
                "compression": _COMPRESSIONS[self.comp], "offset": self.offset, "crc32": self.crc}


def _parse_entry(mv: memoryview, i: int, pos: int, tend: int) -> _Entry:
    """One section-table entry at ``pos``, with the checks that need no other entry."""
    e = _Entry()
    e.index, e.at = i, pos
    if pos + _ENTRY.size > tend:
        raise FormatError(f"section table entry {i} at byte {pos} runs past the table's end (byte {tend})")
    nlen, dcode, ccode, ndim, e.crc, raw_len, stored_len, e.offset = _ENTRY.unpack_from(mv, pos)
    p = pos + _ENTRY.size
    if nlen < 1 or p + nlen + 8 * ndim > tend:
        raise FormatError(f"section table entry {i} at byte {pos}: name length {nlen} / ndim {ndim} "
                          f"run past the table's end (byte {tend})")
    bname = bytes(mv[p:p + nlen])
    if not bname.isascii() or not bname.decode("ascii").isprintable():
        raise FormatError(f"section table entry {i} at byte {pos}: name {bname!r} is not printable ASCII")
    e.name = bname.decode("ascii")
    if dcode not in _DTYPES:
        raise FormatError(f"{e.where()}: unknown dtype code {dcode}")
    if ccode not in _COMPRESSIONS:
        raise FormatError(f"{e.where()}: unknown compression code {ccode}")
    if ndim > MAX_NDIM:
        raise FormatError(f"{e.where()}: {ndim} dimensions, more than {MAX_NDIM}")
    e.shape = struct.unpack_from(f"<{ndim}Q", mv, p + nlen)
    e.next = p + nlen + 8 * ndim
    e.dtype = dt = _DTYPES[dcode]
    e.comp, e.raw_len, e.stored_len = ccode, raw_len, stored_len
    if math.prod([max(d, 1) for d in e.shape]) * dt.itemsize >= MAX_ELEMENTS_BYTES:
        raise FormatError(f"{e.where()}: shape {e.shape} is impossibly large")
    if math.prod(e.shape) * dt.itemsize != raw_len:
        raise FormatError(f"{e.where()}: raw length {raw_len} != shape {e.shape} x {dt.itemsize} bytes ({dt.name})")
    if ccode == NONE and stored_len != raw_len:
        raise FormatError(f"{e.where()}: uncompressed but stored length {stored_len} != raw length {raw_len}")
    if ccode != NONE and raw_len > MAX_ZSTD_RATIO * stored_len:
        raise FormatError(f"{e.where()}: raw length {raw_len} is more than {MAX_ZSTD_RATIO} x its "
                          f"{stored_len} stored bytes, beyond what zstd can expand to")
    return e


def _zeros(mv: memoryview, a: int, b: int, what: str) -> None:
    if a < b and any(mv[a:b]):
        raise FormatError(f"non-zero padding bytes {a}..{b - 1} after {what}")


def _parse_json(text: memoryview):
    try:
        obj = strict_json.loads(str(text, "utf-8"))
    except UnicodeDecodeError as e:
        raise FormatError(f"JSON header is not UTF-8 (byte {PRELUDE_SIZE + e.start}): {e.reason}") from None
    except (ValueError, RecursionError) as e:    # JSONDecodeError, int digit limits, deep nesting
        raise FormatError(f"JSON header at byte {PRELUDE_SIZE} does not parse: {e}") from None
    if not isinstance(obj, dict):
        raise FormatError(f"JSON header at byte {PRELUDE_SIZE} is a {type(obj).__name__}, not an object")
    return obj


def _parse_prelude(mv: memoryview) -> tuple[int, int, int, int, int, int]:
    """-> (version, header_len, table_len, count, table_offset, data_offset), CRC-checked."""
    n = len(mv)
    _check_magic(bytes(mv[:len(MAGIC)]), n)
    if n < PRELUDE_SIZE:
        raise FormatError(f"truncated .slfc file: {n} bytes, shorter than the {PRELUDE_SIZE}-byte prelude")
    (_, version, flags, hlen, tlen, count, hcrc, tcrc, reserved, pcrc) = _PRELUDE.unpack_from(mv, 0)
    # The magic and version fields keep their place in every version; the rest may change with it.
    if version != FORMAT_VERSION:
        raise FormatError(f"unsupported .slfc format version {version} at byte 8 (this slfcl reads "
                          f"version {FORMAT_VERSION}); written by another slfcl version, or damaged")
    if zlib.crc32(mv[:PRELUDE_SIZE - 4]) != pcrc:
        raise FormatError(f"prelude (bytes 0..{PRELUDE_SIZE - 1}) is damaged: CRC32 mismatch")
    if flags or reserved:
        raise FormatError(f"reserved prelude fields at bytes 10/32 are {flags}/{reserved}, must be 0")
    if hlen > MAX_HEADER_BYTES:
        raise FormatError(f"header length {hlen} at byte 12 exceeds the limit {MAX_HEADER_BYTES}")
    table_off = _align(PRELUDE_SIZE + hlen)
    data_off = _align(table_off + tlen)
    if count > MAX_SECTIONS or count * (_ENTRY.size + 1) > tlen:
        raise FormatError(f"section count {count} at byte 20 does not fit a {tlen}-byte table "
                          f"(each entry >= {_ENTRY.size + 1} bytes, at most {MAX_SECTIONS} sections)")
    if data_off > n:
        raise FormatError(f"truncated .slfc file: {n} bytes, but header ({hlen} bytes) and section "
                          f"table ({tlen} bytes) declared in the prelude end at byte {data_off}")
    if zlib.crc32(mv[PRELUDE_SIZE:PRELUDE_SIZE + hlen]) != hcrc:
        raise FormatError(f"JSON header (bytes {PRELUDE_SIZE}..{PRELUDE_SIZE + hlen - 1}) is damaged: CRC32 mismatch")
    if zlib.crc32(mv[table_off:table_off + tlen]) != tcrc:
        raise FormatError(f"section table (bytes {table_off}..{table_off + tlen - 1}) is damaged: CRC32 mismatch")
    _zeros(mv, PRELUDE_SIZE + hlen, table_off, "the JSON header")
    _zeros(mv, table_off + tlen, data_off, "the section table")
    return version, hlen, tlen, count, table_off, data_off


def _parse_table(mv: memoryview, count: int, table_off: int, tlen: int, data_off: int) -> list[_Entry]:
    """All entries; payloads must follow in table order, aligned, and end exactly at the file's end."""
    n = len(mv)
    entries, names = [], set()
    pos, tend, expect = table_off, table_off + tlen, data_off
    for i in range(count):
        e = _parse_entry(mv, i, pos, tend)
        if e.name in names:
            raise FormatError(f"{e.where()}: duplicate section name")
        names.add(e.name)
        if e.offset != expect:
            raise FormatError(f"{e.where()}: payload offset {e.offset}, expected {expect} (sections are "
                              "stored in table order, 8-byte aligned, without gaps or overlaps)")
        end = e.offset + e.stored_len
        if end > n:
            raise FormatError(f"truncated .slfc file: {n} bytes, but {e.where()} ends at byte {end}")
        expect = _align(end)
        if any(mv[end:expect]):
            raise FormatError(f"non-zero padding bytes {end}..{expect - 1} after {e.where()}")
        entries.append(e)
        pos = e.next
    if pos != tend:
        raise FormatError(f"section table has {tend - pos} unused bytes after its {count} entries (byte {pos})")
    if n != expect:
        what = "truncated .slfc file" if n < expect else "trailing data after the last section"
        raise FormatError(f"{what}: file is {n} bytes, its layout ends at byte {expect}")
    return entries


# Small functions on purpose: tracemalloc (the fuzzer's memory check) pays per allocation in
# proportion to the allocating function's size (line-number lookup).
def _parse(data):
    """Validate everything but the decompressed contents; -> (view, version, header, entries)."""
    mv = _view(data)
    version, hlen, tlen, count, table_off, data_off = _parse_prelude(mv)
    header = _parse_json(mv[PRELUDE_SIZE:PRELUDE_SIZE + hlen])
    entries = _parse_table(mv, count, table_off, tlen, data_off)
    for e in entries:
        if zlib.crc32(mv[e.offset:e.offset + e.stored_len]) != e.crc:
            raise FormatError(f"section {e.name!r} payload (bytes {e.offset}..{e.offset + e.stored_len - 1}) "
                              "is damaged: CRC32 mismatch")
    return mv, version, header, entries


def _decode_section(mv: memoryview, e: _Entry, dctx) -> np.ndarray:
    stored = mv[e.offset:e.offset + e.stored_len]
    dt = e.dtype
    if e.comp == NONE:
        flat = np.frombuffer(stored, dt).astype(dt.newbyteorder("="))       # owned, native order
    else:
        where = f"section {e.name!r} (zstd payload at byte {e.offset})"
        try:
            size = zstandard.frame_content_size(stored)
        except zstandard.ZstdError as err:
            raise FormatError(f"{where}: not a zstd frame ({err})") from None
        if size != e.raw_len:   # checked first: with a known content size zstd allocates it as is
            raise FormatError(f"{where}: zstd frame declares {size} bytes, the table {e.raw_len}")
        try:
            buf = dctx.decompress(stored, max_output_size=max(e.raw_len, 1), allow_extra_data=False)
        except zstandard.ZstdError as err:
            raise FormatError(f"{where}: zstd data is damaged ({err})") from None
        if len(buf) != e.raw_len:
            raise FormatError(f"{where}: decompressed to {len(buf)} bytes, expected {e.raw_len}")
        if e.comp == ZSTD_SHUFFLE and dt.itemsize > 1:
            flat = _unshuffle(buf, dt.itemsize).view(dt)
            del buf
            if not dt.isnative:
                flat = flat.astype(dt.newbyteorder("="))
        else:
            flat = np.frombuffer(buf, dt).astype(dt.newbyteorder("="))
    if dt.kind == "b" and flat.size and flat.view(np.uint8).max() > 1:
        raise FormatError(f"section {e.name!r}: bool values other than 0/1")
    return flat.reshape(e.shape)


def _guarded(read, mv: memoryview):
    """read(mv), the promise kept: anything that escapes the checks but a FormatError or a
    MemoryError (a large valid file on a small machine) is a FormatError saying it is a gap."""
    try:
        return read(mv)
    except (FormatError, MemoryError):
        raise
    except Exception as e:
        raise FormatError(f"internal error while reading .slfc data ({type(e).__name__}: {e}); "
                          "the file is damaged or this is a bug in slfcl") from e


def unpack(data: bytes | memoryview) -> tuple[dict, dict[str, np.ndarray]]:
    """Inverse of :func:`pack`: (header dict, {name: array}) with the same dtypes, shapes, values
    and section order; arrays are owned, writable, C-contiguous and in native byte order.
    Raises :class:`FormatError` for anything wrong with the file, TypeError for a non-bytes input."""
    def read(mv):
        mv, _, header, entries = _parse(mv)
        dctx = zstandard.ZstdDecompressor()
        return header, {e.name: _decode_section(mv, e, dctx) for e in entries}
    return _guarded(read, _view(data))


def describe(data) -> dict:
    """Summary for ``slfcl info``: version, header, file bytes and per section name, dtype, shape,
    raw/stored bytes, compression, offset, crc32. Validates the structure and all CRCs but does not
    decompress; raises :class:`FormatError` like :func:`unpack`."""
    mv, version, header, entries = _guarded(_parse, _view(data))
    secs = [e.describe() for e in entries]
    return {"version": version, "file_bytes": len(mv), "header": header, "sections": secs,
            "raw_bytes": sum(s["raw_bytes"] for s in secs),
            "stored_bytes": sum(s["stored_bytes"] for s in secs)}


# ------------------------------------------------------------------------------------------- files

def _write_all(f, data) -> None:
    f.write(data)


def save(path, data: bytes) -> None:
    """Write ``.slfc`` bytes atomically: a temporary file in the same folder, fsync, then
    ``os.replace``; on any error (KeyboardInterrupt included) the old file stays and no temporary
    file is left. ``data`` must start with the .slfc magic (a guard against saving other bytes)."""
    mv = _view(data)
    if bytes(mv[:len(MAGIC)]) != MAGIC:
        raise ValueError("data is not .slfc content (no magic); pass what pack()/encode() returned")
    path = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(path))
    # Not mkstemp: its 0600 mode would stick to the result; 0666 lets the umask decide, as open() does.
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0) | getattr(os, "O_CLOEXEC", 0)
    for _ in range(100):
        tmp = os.path.join(folder, f".{os.path.basename(path)}.{secrets.token_hex(6)}.tmp")
        try:
            fd = os.open(tmp, flags, 0o666)
            break
        except FileExistsError:
            continue
    else:
        raise FileExistsError(f"could not create a temporary file next to {path}")
    try:
        with os.fdopen(fd, "wb") as f:
            _write_all(f, mv)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    with contextlib.suppress(OSError):   # make the rename itself durable (POSIX; not on Windows)
        dfd = os.open(folder, os.O_RDONLY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)


def load(path) -> bytes:
    """Read a ``.slfc`` file's bytes. FileNotFoundError if missing; FormatError if it is too short
    or has no .slfc magic (full validation happens in :func:`unpack`)."""
    with open(path, "rb") as f:
        head = f.read(PRELUDE_SIZE)   # check before reading a large foreign file whole
        try:
            _check_magic(head[:len(MAGIC)], len(head))
            if len(head) < PRELUDE_SIZE:
                raise FormatError(f"truncated .slfc file: {len(head)} bytes, shorter than the "
                                  f"{PRELUDE_SIZE}-byte prelude")
        except FormatError as e:
            raise FormatError(f"{os.fspath(path)}: {e}") from None
        return head + f.read()
