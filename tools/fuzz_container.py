"""Fuzz the .slfc reader: mutated copies of valid files must decode to the original or raise
FormatError -- never another exception, never a hang, never a large allocation.

Mutations: single and multiple bit flips, byte overwrites, truncation, appended / inserted /
deleted bytes, structural fields (prelude and section-table integers) set to huge, negative
(two's complement), off-by-one and random values, swapped sections (payloads, table entries or
both), replaced JSON headers (deep nesting, invalid UTF-8, duplicate keys, huge numbers, non-objects)
and damaged zstd payloads. About half the cases then recompute every CRC32 ("refixed") so the
checks behind the checksums -- bounds, JSON, zstd, layout -- are exercised too, not only the CRCs.

Outcome of each case:
  unchanged     the mutation gave back the original bytes (not run)
  rejected      FormatError (the expected outcome for a damaged file)
  identical     decoded to exactly the original header and arrays
  forged_valid  a refixed case that is a genuinely valid file with other content (it must then
                survive pack -> unpack unchanged); without refixing this counts as ``wrong``
  crashes       any other exception, a FormatError that reports an internal error, a ``wrong``
                decode, an inconsistent forged file, or memory over the bound
  hangs         a case slower than the time limit (a watchdog interrupts it at 5x the limit)

Memory bound (tracemalloc peak during one unpack):
  1 MiB + 16 x len(mutated file) + 2 x (raw bytes of the original file's sections)
i.e. a damaged file may allocate what its undamaged original needed for its arrays plus a small
multiple of its own length -- never what a corrupted size field asks for.

Codec mode (``--codecs``): the corpus also holds small valid files of every registered codec
(EOB, CPCA, SH, K-SVD; made by :func:`codec_corpus`), a further mutation rewrites their content
*inside* a valid container (header fields and section values, dtypes and shapes set to junk, then
packed afresh: the codecs' own checks, not the CRCs, must catch it), and every case also goes
through ``slfcl.decode`` (which runs the decode kernels): it must give the original decode, raise
FormatError, or -- only for a forged valid container -- give a finite, non-negative SLF; any other
exception, a wrong decode or a hang is a crash. Decode memory bound: the unpack bound plus 8 x the
decoded radiance bytes.

Forged mode (``--forged``): valid containers of every registered codec (the codec corpus) with
forged content -- header values, section values (extremes, +-1, shifts by 2^k such as a step
exponent of 1071 where 47 stood, floats scaled by 2^k, random content), dtypes and shapes -- each
packed afresh with valid checksums, then decoded (``slfcl.decode``) *and* rendered (the codec's
own renderer for EOB and CPCA, the raw-SLF shader on the decode for the others) on a small view.
The decode must give the original, a finite non-negative SLF or FormatError; the renderer must
refuse (FormatError) everything the decoder refuses and shade finite, non-negative pixels
otherwise. Cases run in batches in child processes whose address space is capped (``--mem-cap-mb``
over what a child holds once its kernels are built): a child killed by a signal (an out-of-bounds
kernel access) is a crash of the case it was in, a MemoryError an unbounded allocation, a case
over the time limit (CPU seconds, kernel builds excepted) or a silent child a hang.

    python tools/fuzz_container.py [--cases 100000] [--seed 0] [--time-limit 1.0] [--codecs]
                                   [--corpus FILE.slfc ...] [--only-corpus] [--save-failures DIR]
    python tools/fuzz_container.py --forged [--cases 100000] [--seed 0] [--workers 1] [--batch 2000]
                                   [--mem-cap-mb 1024] [--save-failures DIR]

The last lines are ``cases: N``, ``crashes: N``, ``hangs: N``; exit status 1 if either is non-zero.
"""
from __future__ import annotations

import argparse
import json
import os
import random
import signal
import struct
import sys
import threading
import time
import tracemalloc
import warnings
import zlib
from pathlib import Path

import numpy as np

try:
    import slfcl  # noqa: F401
except ImportError:   # run from a source checkout without installing
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from slfcl.container import FormatError, pack, unpack  # noqa: E402

MEM_SLACK = 1 << 20
MEM_PER_FILE_BYTE = 16
MEM_PER_RAW_BYTE = 2

# The documented layout (docs/FORMAT.md), parsed here independently of slfcl.container.
MAGIC = b"\x89SLF\r\n\x1a\n"
PRELUDE = 40
ENTRY = 32
PRELUDE_FIELDS = [("version", 8, 2), ("flags", 10, 2), ("header_len", 12, 4), ("table_len", 16, 4),
                  ("section_count", 20, 4), ("header_crc", 24, 4), ("table_crc", 28, 4),
                  ("reserved", 32, 4), ("prelude_crc", 36, 4)]
ENTRY_FIELDS = [("name_len", 0, 1), ("dtype", 1, 1), ("compression", 2, 1), ("ndim", 3, 1),
                ("crc", 4, 4), ("raw_len", 8, 8), ("stored_len", 16, 8), ("offset", 24, 8)]
_FMT = {1: "<B", 2: "<H", 4: "<I", 8: "<Q"}


def _align(n: int) -> int:
    return (n + 7) // 8 * 8


def layout(b, fields: bool = True) -> dict:
    """Best-effort parse of a possibly damaged file: integer fields and sections it can locate."""
    n = len(b)
    out = {"fields": [], "entries": []}
    if n < PRELUDE:
        return out
    out["fields"] = list(PRELUDE_FIELDS) if fields else []
    hlen, tlen, count = struct.unpack_from("<III", b, 12)
    out["header"] = (PRELUDE, hlen)
    t = _align(PRELUDE + hlen)
    out["table"] = (t, tlen)
    p, end = t, min(t + tlen, n)
    for i in range(min(count, 100000)):
        if p + ENTRY > end:
            break
        nlen, _, comp, ndim, _, raw, stored, off = struct.unpack_from("<BBBBIQQQ", b, p)
        if fields:
            out["fields"] += [(f"entry{i}.{name}", p + o, w) for name, o, w in ENTRY_FIELDS]
            out["fields"] += [(f"entry{i}.dim{k}", p + ENTRY + nlen + 8 * k, 8) for k in range(ndim)
                              if p + ENTRY + nlen + 8 * k + 8 <= end]
        size = ENTRY + nlen + 8 * ndim
        out["entries"].append({"at": p, "size": size, "offset": off, "stored": stored, "comp": comp})
        p += size
    return out


def refix(b: bytearray) -> None:
    """Recompute every CRC32 that can be located, innermost first (section, table, header, prelude)."""
    n = len(b)
    if n < PRELUDE:
        return
    lay = layout(b, fields=False)
    t, tlen = lay["table"]
    for e in lay["entries"]:
        if e["offset"] + e["stored"] <= n and e["at"] + ENTRY <= n:
            struct.pack_into("<I", b, e["at"] + 4, zlib.crc32(b[e["offset"]:e["offset"] + e["stored"]]))
    if t + tlen <= n:
        struct.pack_into("<I", b, 28, zlib.crc32(b[t:t + tlen]))
    h, hlen = lay["header"]
    if h + hlen <= n:
        struct.pack_into("<I", b, 24, zlib.crc32(b[h:h + hlen]))
    struct.pack_into("<I", b, 36, zlib.crc32(b[:36]))


# ----------------------------------------------------------------------------------- mutations

def _pos(rng: random.Random, b, lay) -> int:
    # Half the positions land in the dense metadata (prelude, header, table), half anywhere.
    meta_end = min(len(b), sum(lay.get("table", (PRELUDE, 0))) if lay.get("table") else PRELUDE)
    if meta_end > 0 and rng.random() < 0.5:
        return rng.randrange(meta_end)
    return rng.randrange(len(b))


def m_bitflip(rng, b, lay):
    p = _pos(rng, b, lay)
    b[p] ^= 1 << rng.randrange(8)
    return b


def m_bitflips(rng, b, lay):
    for _ in range(rng.randint(2, 16)):
        b = m_bitflip(rng, b, lay)
    return b


def m_byte(rng, b, lay):
    b[_pos(rng, b, lay)] = rng.randrange(256)
    return b


def m_truncate(rng, b, lay):
    return b[:rng.randrange(len(b))]


def m_extend(rng, b, lay):
    k = rng.randint(1, 64)
    return b + (bytes(k) if rng.random() < 0.5 else rng.randbytes(k))


def m_insert(rng, b, lay):
    p = rng.randrange(len(b) + 1)
    k = rng.randint(1, 32)
    return b[:p] + (bytes(k) if rng.random() < 0.3 else rng.randbytes(k)) + b[p:]


def m_delete(rng, b, lay):
    p = rng.randrange(len(b))
    return b[:p] + b[p + rng.randint(1, 32):]


def m_field(rng, b, lay):
    if not lay["fields"]:
        return m_bitflip(rng, b, lay)
    _, off, w = rng.choice(lay["fields"])
    if off + w > len(b):
        return m_bitflip(rng, b, lay)
    orig = struct.unpack_from(_FMT[w], b, off)[0]
    top = (1 << (8 * w)) - 1
    v = rng.choice([0, 1, 2, 7, 8, 9, top, top - 1, top >> 1, (top >> 1) + 1, orig + 1, orig - 1,
                    orig + 8, orig - 8, orig * 2, orig // 2, orig * 1000, 1 << 31, 1 << 32, 1 << 62,
                    top + 1 - rng.randint(1, 9),                   # small negative numbers
                    rng.getrandbits(8 * w), rng.randrange(1 << 16)])
    struct.pack_into(_FMT[w], b, off, v & top)
    return b


def _pieces(b, lay):
    """(entry bytes, payload bytes) per section, or None if the layout is not intact enough."""
    t, tlen = lay.get("table", (0, 0))
    ents = lay["entries"]
    if len(ents) < 2:
        return None
    out = []
    for e in ents:
        if e["offset"] + e["stored"] > len(b) or e["at"] + e["size"] > len(b):
            return None
        out.append([bytearray(b[e["at"]:e["at"] + e["size"]]), bytes(b[e["offset"]:e["offset"] + e["stored"]])])
    return t, tlen, out


def m_swap(rng, b, lay):
    got = _pieces(b, lay)
    if got is None:
        return m_delete(rng, b, lay)
    t, tlen, pieces = got
    i, j = rng.sample(range(len(pieces)), 2)
    what = rng.choice(["payloads", "entries", "both"])
    if what in ("entries", "both"):
        pieces[i][0], pieces[j][0] = pieces[j][0], pieces[i][0]
    if what in ("payloads", "both"):
        pieces[i][1], pieces[j][1] = pieces[j][1], pieces[i][1]
    # Reassemble with canonical offsets so the swap is not caught by the offset check alone.
    table = b"".join(bytes(e) for e, _ in pieces)
    if len(table) != tlen:
        return m_delete(rng, b, lay)
    pos = _align(t + tlen)
    body = bytearray()
    for k, (e, p) in enumerate(pieces):
        struct.pack_into("<Q", e, 24, pos)
        body += p + bytes(_align(len(p)) - len(p))
        pos = _align(pos + len(p))
    table = b"".join(bytes(e) for e, _ in pieces)
    return bytearray(b[:t]) + table + bytes(_align(t + tlen) - t - tlen) + body


def _bad_utf8(h: bytes, rng) -> bytes:
    p = rng.randrange(max(len(h), 1))
    return h[:p] + bytes([rng.choice([0xff, 0xc3, 0x80, 0xed])]) + h[p + rng.randint(0, 1):]


_JSON_VARIANTS = [
    lambda h, rng: b"[" * rng.choice([100, 5000, 200000]),
    lambda h, rng: b'{"a":' * 3000 + b"1" + b"}" * 3000,
    lambda h, rng: b'{"a":' + b"9" * rng.choice([4000, 5000, 100000]) + b"}",
    lambda h, rng: rng.choice([b"", b"[]", b"1", b"null", b'"x"', b"{", b"}", b"\xef\xbb\xbf{}"]),
    lambda h, rng: b'{"a":1,"a":2}',
    lambda h, rng: b'{"a":1e999,"b":-1e999}',
    lambda h, rng: b'{"a":NaN}',
    lambda h, rng: b'{"s":"\\ud800"}',
    lambda h, rng: _bad_utf8(h, rng),
    lambda h, rng: h.replace(b":", b":" + b" " * rng.randint(1, 9), 1),
    lambda h, rng: b'{"codec_id":"forged"}',
]


def m_json(rng, b, lay):
    if "header" not in lay:
        return m_bitflip(rng, b, lay)
    h0, hlen = lay["header"]
    old = bytes(b[h0:h0 + hlen])
    new = rng.choice(_JSON_VARIANTS)(old, rng)
    t_old = _align(PRELUDE + hlen)
    t_new = _align(PRELUDE + len(new))
    rest = bytes(b[t_old:])
    out = bytearray(b[:PRELUDE]) + new + bytes(t_new - PRELUDE - len(new)) + rest
    struct.pack_into("<I", out, 12, len(new))
    if t_new != t_old:   # shift the payload offsets with the table so the layout stays coherent
        for e in layout(out, fields=False)["entries"]:
            if e["at"] + ENTRY <= len(out):
                struct.pack_into("<Q", out, e["at"] + 24, (e["offset"] + t_new - t_old) % (1 << 64))
    return out


def m_zstd(rng, b, lay):
    comp = [e for e in lay["entries"] if e["comp"] in (1, 2) and e["stored"] and e["offset"] + e["stored"] <= len(b)]
    if not comp:
        return m_bitflips(rng, b, lay)
    e = rng.choice(comp)
    for _ in range(rng.randint(1, 4)):
        p = e["offset"] + (rng.randrange(min(e["stored"], 16)) if rng.random() < 0.4 else rng.randrange(e["stored"]))
        if rng.random() < 0.5:
            b[p] ^= 1 << rng.randrange(8)
        else:
            b[p] = rng.randrange(256)
    return b


_JUNK = [-1, 0, 1, 2, 3, 7, 255, 65535, 65536, 1 << 31, 1 << 34, 1 << 40, 1 << 70, -(1 << 63), 0.5, -0.0, 1e300,
         "", "x", None, True, False, [], {}, [1, 2], [0, 0], [1 << 30, 1 << 30], "eob", "cpca", "sh", "ksvd"]


def _leaves(obj, path=()):
    """(path, value) of every dict entry and list item of a JSON header."""
    items = obj.items() if isinstance(obj, dict) else enumerate(obj) if isinstance(obj, list) else ()
    for k, v in items:
        yield path + (k,), v
        yield from _leaves(v, path + (k,))


def _mutate_header(rng, h):
    leaves = list(_leaves(h))
    if not leaves:
        h["x"] = 1
        return
    path, v = rng.choice(leaves)
    parent = h
    for k in path[:-1]:
        parent = parent[k]
    if rng.random() < 0.15 and isinstance(parent, dict):
        del parent[path[-1]]
        return
    choices = list(_JUNK)
    if isinstance(v, (int, float)) and not isinstance(v, bool):
        choices += [v + 1, v - 1, v * 2, -v, v * 1000, v // 2 if isinstance(v, int) else v / 2]
    parent[path[-1]] = json.loads(json.dumps(rng.choice(choices)))   # a fresh copy: _JUNK holds lists


_DT = [np.bool_, np.uint8, np.int8, np.uint16, np.int16, np.uint32, np.int32, np.uint64, np.int64,
       np.float16, np.float32, np.float64]


def _extremes(dt):
    dt = np.dtype(dt)
    if dt.kind == "f":
        f = np.finfo(dt)
        return [np.nan, np.inf, -np.inf, 0.0, -0.0, float(f.max), -float(f.max), float(f.tiny), 1.0, -1.0, 65504.0]
    if dt.kind == "b":
        return [True, False]
    i = np.iinfo(dt)
    return [i.min, i.max, 0, 1, i.max // 2, (i.max // 2) + 1] + ([-1, -2] if i.min < 0 else [i.max - 1])


def _mutate_section(rng, secs):
    if not secs:
        secs["x"] = np.zeros(3, np.uint8)
        return
    name = rng.choice(sorted(secs))
    a = secs[name]
    g = np.random.default_rng(rng.getrandbits(32))
    what = rng.randrange(10)
    if what == 0 and a.size:                      # a few values set to extremes of the dtype
        flat = a.reshape(-1).copy()
        for _ in range(rng.randint(1, 4)):
            flat[rng.randrange(flat.size)] = rng.choice(_extremes(a.dtype))
        secs[name] = flat.reshape(a.shape)
    elif what == 1 and a.size:                    # +-1 on one value (off-by-one counts and indices)
        flat = a.reshape(-1).copy()
        j = rng.randrange(flat.size)
        with np.errstate(over="ignore"):
            flat[j] = flat[j] + a.dtype.type(1) if rng.random() < 0.5 or a.dtype.kind == "b" else flat[j] - a.dtype.type(1)
        secs[name] = flat.reshape(a.shape)
    elif what == 2:                               # random content, same dtype and shape
        if a.dtype.kind == "f":
            secs[name] = (g.standard_normal(a.shape) * 10.0 ** g.integers(-3, 6)).astype(a.dtype)
        elif a.dtype.kind == "b":
            secs[name] = g.random(a.shape) < 0.5
        else:
            hi = min(int(np.iinfo(a.dtype).max), rng.choice([2, 16, 1 << 16, 1 << 40]))
            secs[name] = g.integers(0, hi, a.shape, dtype=a.dtype, endpoint=True)
    elif what == 3:                               # another dtype
        with np.errstate(all="ignore"):
            secs[name] = a.astype(rng.choice(_DT))
    elif what == 4:                               # another shape: one entry more or less, flat, transposed
        k = rng.randrange(4)
        if k == 0 and a.ndim and a.shape[0]:
            secs[name] = a[:-1]
        elif k == 1 and a.ndim:
            secs[name] = np.concatenate([a, a[:1]]) if a.shape[0] else np.zeros((1,) + a.shape[1:], a.dtype)
        elif k == 2:
            secs[name] = a.reshape(-1)
        else:
            secs[name] = a.T.copy() if a.ndim > 1 else a.reshape(1, -1)
    elif what == 5:
        del secs[name]
    elif what == 8 and a.size and a.dtype.kind in "iu":     # values shifted by +-2^k (exponents, offsets)
        flat = a.reshape(-1).astype(np.int64)
        k = rng.randrange(1, 8 * a.dtype.itemsize)
        sel = slice(None) if rng.random() < 0.3 else rng.randrange(flat.size)
        flat[sel] += (1 << k) * rng.choice([1, -1])
        info = np.iinfo(a.dtype)
        secs[name] = np.clip(flat, info.min, info.max).astype(a.dtype).reshape(a.shape)
    elif what == 9 and a.size and a.dtype.kind == "f":      # values scaled by 2^k (magnitudes near the range)
        with np.errstate(over="ignore"):
            secs[name] = (a.astype(np.float64) * 2.0 ** rng.randint(-160, 160)).astype(a.dtype)
    elif what == 6:                               # another section's content under this name
        other = rng.choice(sorted(secs))
        secs[name], secs[other] = secs[other], secs[name]
    else:
        secs[f"extra{rng.randrange(3)}"] = g.integers(0, 9, rng.randrange(5)).astype(rng.choice(_DT))


def m_codec(rng, b, lay):
    """Junk inside a valid container: the codec's checks must catch what the CRCs cannot."""
    if "content" not in lay:
        return m_bitflip(rng, b, lay)
    header, sections = lay["content"]
    h = json.loads(json.dumps(header))
    secs = {k: v.copy() for k, v in sections.items()}
    with np.errstate(all="ignore"):   # junk on purpose: casts may overflow
        for _ in range(rng.choice([1, 1, 1, 2, 3])):
            if rng.random() < 0.35:
                _mutate_header(rng, h)
            else:
                _mutate_section(rng, secs)
    return bytearray(pack(h, secs))


# (mutation, weight, probability of refixing the CRCs afterwards)
CODEC_MUTATION = (m_codec, 6, 1.0)   # --codecs only; its files are valid containers (CRCs right)
MUTATIONS = [(m_bitflip, 4, 0.5), (m_bitflips, 2, 0.5), (m_byte, 2, 0.5), (m_truncate, 2, 0.3),
             (m_extend, 1, 0.3), (m_insert, 2, 0.5), (m_delete, 2, 0.5), (m_field, 5, 0.6),
             (m_swap, 1, 0.6), (m_json, 2, 0.8), (m_zstd, 2, 0.9)]


# -------------------------------------------------------------------------------------- running

class _Hang(BaseException):
    pass


def _same(a, b) -> bool:
    (ha, sa), (hb, sb) = a, b
    if ha != hb or set(sa) != set(sb):
        return False
    return all(sa[k].dtype == sb[k].dtype and sa[k].shape == sb[k].shape
               and sa[k].tobytes() == sb[k].tobytes() for k in sa)


def _raw_total(result) -> int:
    return sum(a.nbytes for a in result[1].values())


def _same_slf(a, b) -> bool:
    return (a.radiance.shape == b.radiance.shape and np.array_equal(a.radiance, b.radiance)
            and np.array_equal(a.mask, b.mask) and np.array_equal(a.texels, b.texels)
            and a.atlas_shape == b.atlas_shape and a.mapping == b.mapping and a.name == b.name)


BUILD_SECONDS = 10.0   # a forged header (e.g. m2 = 7000) may need a new kernel specialisation built


def _net(t0, rt, builds) -> float:
    """Seconds since t0, less up to BUILD_SECONDS per kernel program built meanwhile."""
    return max(0.0, time.perf_counter() - t0 - BUILD_SECONDS * (rt.builds - builds))


def _decode_case(data, original, fixed, limit, watchdog):
    """slfcl.decode of one mutated file -> (outcome, problem or None, seconds, decoded bytes).
    Seconds spent building kernel programs (bounded work, not a hang) are not counted."""
    import slfcl
    from slfcl.cl import get_runtime
    rt = get_runtime()
    builds = rt.builds
    t0 = time.perf_counter()
    out = None
    try:
        if watchdog:
            signal.setitimer(signal.ITIMER_REAL, max(5 * limit, 0.05) + 3 * BUILD_SECONDS)
        try:
            # A warning (overflow in a cast, ...) on a damaged file is a gap in the checks too.
            with warnings.catch_warnings():
                warnings.simplefilter("error")
                out = slfcl.decode(data)
        finally:
            if watchdog:
                signal.setitimer(signal.ITIMER_REAL, 0)
    except _Hang:
        return "hang", "hang (watchdog) in decode", _net(t0, rt, builds), 0
    except FormatError as e:
        if "internal error" in str(e):
            return "internal", f"decode internal: {e}", _net(t0, rt, builds), 0
        return "rejected", None, _net(t0, rt, builds), 0
    except Exception as e:  # noqa: BLE001 - counting these is the point
        return "exceptions", f"decode {type(e).__name__}: {e}", _net(t0, rt, builds), 0
    dt = _net(t0, rt, builds)
    nbytes = out.radiance.nbytes
    if _same_slf(out, original):
        return "identical", None, dt, nbytes
    if not fixed:
        return "wrong", "wrong: damaged file decoded to a different SLF", dt, nbytes
    r = out.radiance
    if r.dtype != np.float32 or not np.all(np.isfinite(r)) or np.any(r < 0):
        return "wrong", "forged file decoded to non-finite or negative radiance", dt, nbytes
    return "forged", None, dt, nbytes


def fuzz(files: list[bytes], cases: int, seed: int = 0, time_limit_per_case: float = 1.0,
         progress: bool = False, save_failures: str | None = None, decode: bool = False) -> dict:
    """Run ``cases`` mutated copies of ``files`` (valid .slfc bytes) through unpack; -> counts.

    ``decode``: the files are codec files; mutate their content too (m_codec) and run every case
    through ``slfcl.decode`` as well (see the module docstring)."""
    if not files:
        raise ValueError("no files to fuzz")
    originals = [unpack(f) for f in files]              # a corpus file that fails here is a bug
    raws = [_raw_total(r) for r in originals]
    layouts = [layout(f) for f in files]
    mutations = MUTATIONS + ([CODEC_MUTATION] if decode else [])
    decoded = None
    if decode:
        import slfcl
        decoded = [slfcl.decode(f) for f in files]      # a corpus file that fails here is a bug
        for lay, content in zip(layouts, originals):
            lay["content"] = content
    weights = [w for _, w, _ in mutations]
    counts = {k: 0 for k in ("unchanged", "rejected", "identical", "forged_valid", "exceptions", "internal",
                             "wrong", "inconsistent", "memory_over", "crashes", "hangs")}
    counts.update({f"decode_{k}": 0 for k in ("rejected", "identical", "forged")})
    by_mut = {m.__name__[2:]: {"cases": 0, "unchanged": 0, "rejected": 0, "accepted": 0, "bad": 0}
              for m, _, _ in mutations}
    failures = []
    max_peak_ratio = max_peak = 0
    max_t = 0.0
    watchdog = threading.current_thread() is threading.main_thread() and hasattr(signal, "setitimer")
    if watchdog:
        def on_alarm(signum, frame):
            raise _Hang()
        old_handler = signal.signal(signal.SIGALRM, on_alarm)
    # Trace only around unpack (tracing costs ~1 us per allocation), unless the caller traces.
    outer_tracing = tracemalloc.is_tracing()
    t_start = time.perf_counter()
    try:
        for i in range(cases):
            rng = random.Random(f"{seed}/{i}")
            fi = rng.randrange(len(files))
            b = bytearray(files[fi])
            mut, _, p_fix = rng.choices(mutations, weights)[0]
            b = mut(rng, b, layouts[fi])
            fixed = rng.random() < p_fix
            if fixed:
                refix(b)
            data = bytes(b)
            name = mut.__name__[2:]
            by_mut[name]["cases"] += 1
            if data == files[fi]:   # e.g. a CRC field flipped and then refixed: nothing to test
                counts["unchanged"] += 1
                by_mut[name]["unchanged"] += 1
                continue
            problem = None
            result = None
            if outer_tracing:
                tracemalloc.reset_peak()
            else:
                tracemalloc.start()
            base = tracemalloc.get_traced_memory()[0]
            t0 = time.perf_counter()
            try:
                if watchdog:
                    signal.setitimer(signal.ITIMER_REAL, max(5 * time_limit_per_case, 0.05))
                try:
                    result = unpack(data)
                finally:
                    if watchdog:
                        signal.setitimer(signal.ITIMER_REAL, 0)
            except _Hang:
                problem = "hang (watchdog)"
            except FormatError as e:
                if "internal error" in str(e):
                    problem, kind = f"internal: {e}", "internal"
                else:
                    counts["rejected"] += 1
                    by_mut[name]["rejected"] += 1
            except Exception as e:  # noqa: BLE001 - counting these is the point
                problem, kind = f"{type(e).__name__}: {e}", "exceptions"
            dt = time.perf_counter() - t0
            peak = tracemalloc.get_traced_memory()[1] - base
            if not outer_tracing:
                tracemalloc.stop()
            max_t = max(max_t, dt)
            max_peak = max(max_peak, peak)
            if result is not None:
                if _same(result, originals[fi]):
                    counts["identical"] += 1
                    by_mut[name]["accepted"] += 1
                elif not fixed:
                    problem, kind = "wrong: damaged file decoded to different content", "wrong"
                else:
                    try:
                        ok = _same(unpack(pack(*result)), result)
                        why = "content changed"
                    except Exception as e:  # noqa: BLE001
                        ok, why = False, f"{type(e).__name__}: {e}"
                    if ok:
                        counts["forged_valid"] += 1
                        by_mut[name]["accepted"] += 1
                    else:
                        problem = f"inconsistent: forged file does not survive pack/unpack ({why})"
                        kind = "inconsistent"
            bound = MEM_SLACK + MEM_PER_FILE_BYTE * len(data) + MEM_PER_RAW_BYTE * raws[fi]
            if decoded is not None and problem is None:
                # Decode only after unpack's own figures are taken; traced the same way.
                if outer_tracing:
                    tracemalloc.reset_peak()
                else:
                    tracemalloc.start()
                base = tracemalloc.get_traced_memory()[0]
                outcome, dproblem, ddt, nbytes = _decode_case(data, decoded[fi], fixed, time_limit_per_case, watchdog)
                dpeak = tracemalloc.get_traced_memory()[1] - base
                if not outer_tracing:
                    tracemalloc.stop()
                dt, max_t = max(dt, ddt), max(max_t, ddt)
                dbound = bound + 8 * max(nbytes, decoded[fi].radiance.nbytes)
                max_peak_ratio = max(max_peak_ratio, dpeak / dbound)
                max_peak = max(max_peak, dpeak)
                if dproblem is not None:
                    problem, kind = dproblem, outcome
                elif result is None and outcome != "rejected":
                    problem, kind = "decode accepted a file unpack rejected", "wrong"
                elif dpeak > dbound:
                    problem, kind = f"memory: decode peak {dpeak} bytes > bound {dbound}", "memory_over"
                else:
                    counts[f"decode_{outcome}"] += 1
            max_peak_ratio = max(max_peak_ratio, peak / bound)
            if problem is None and peak > bound:
                problem, kind = f"memory: peak {peak} bytes > bound {bound}", "memory_over"
            if problem is None and dt > time_limit_per_case:
                problem = f"hang: {dt:.3f} s > {time_limit_per_case} s"
            if problem is not None:
                if problem.startswith("hang"):
                    counts["hangs"] += 1
                else:
                    counts[kind] += 1
                    counts["crashes"] += 1
                by_mut[name]["bad"] += 1
                if len(failures) < 20:
                    failures.append({"case": i, "file": fi, "mutation": name, "refixed": fixed,
                                     "problem": problem[:300]})
                if save_failures:
                    os.makedirs(save_failures, exist_ok=True)
                    Path(save_failures, f"case{i}_{name}.slfc").write_bytes(data)
            if progress and (i + 1) % 10000 == 0:
                print(f"  {i + 1} cases, {time.perf_counter() - t_start:.1f} s, "
                      f"{counts['crashes']} crashes, {counts['hangs']} hangs", flush=True)
    finally:
        if watchdog:
            signal.setitimer(signal.ITIMER_REAL, 0)
            signal.signal(signal.SIGALRM, old_handler)
        if not outer_tracing and tracemalloc.is_tracing():
            tracemalloc.stop()
    counts.update(cases=cases, seconds=time.perf_counter() - t_start, max_case_seconds=max_t,
                  max_peak_bytes=max_peak, max_peak_over_bound=max_peak_ratio,
                  by_mutation=by_mut, failures=failures)
    return counts


# --------------------------------------------------------------------------- synthetic corpus

def synthetic_corpus(seed: int = 0) -> list[bytes]:
    """Valid files shaped like codec output, plus edge cases of the container itself."""
    rng = np.random.default_rng(seed)
    n, m, k = 48, 8, 3
    q = np.linalg.qr(rng.standard_normal((2 * k, m, m)))[0].astype(np.float32)
    counts = rng.integers(0, 12, n)
    nnz = int(counts.sum())
    idx = np.concatenate([np.sort(rng.choice(m * m, c, replace=False)) for c in counts]).astype(np.uint16)
    eob_header = {"codec_id": "eob", "format": 1, "m1": m, "m2": m, "channels": 3, "mapping": "concentric",
                  "atlas_shape": [8, 8], "config": {"n_clusters": 2, "n_exemplars": k, "tolerance": 0.05,
                                                    "random_state": 0, "train_fraction": 0.3}}
    eob = {"exemplars_u": q[:k], "exemplars_v": q[k:],
           "records": np.stack([rng.integers(0, 2, n), rng.integers(0, k, n), counts], 1).astype(np.int32),
           "offsets": np.concatenate([[0], np.cumsum(counts)]).astype(np.int64),
           "indices": idx,
           "values": (rng.laplace(0, 0.2, (nnz, 3)).clip(-1, 1)).astype(np.float16),
           "scales": (10.0 ** rng.uniform(-3, 4, n)).astype(np.float32),
           "mask": rng.random(64) < 0.75,
           "texels": np.flatnonzero(rng.random(64) < 0.75).astype(np.uint32)}
    cpca = {"means": rng.standard_normal((4, m * m * 3)).astype(np.float32),
            "components": rng.standard_normal((4, 6, m * m * 3)).astype(np.float16),
            "weights": rng.standard_normal((n, 6)).astype(np.float16),
            "cluster": rng.integers(0, 4, n).astype(np.uint8)}
    dtypes = ["bool", "uint8", "int8", "uint16", "int16", "uint32", "int32", "uint64", "int64",
              "float16", "float32", "float64"]
    edge = {f"{dt}_{j}": np.asarray(rng.integers(0, 2, shape).astype(dt) if dt == "bool" else
                                    (rng.standard_normal(shape) * 50).astype(dt))
            for j, shape in enumerate([(), (0,), (3, 0, 2), (5,), (2, 1, 3, 1, 2)]) for dt in dtypes[j::3]}
    many = {f"s{j:03d}": rng.integers(0, 1000, rng.integers(0, 20)).astype(rng.choice(dtypes[1:]))
            for j in range(40)}
    return [
        pack(eob_header, eob),
        pack(eob_header, eob, compress="none"),
        pack({"codec_id": "cpca", "q": 6}, cpca),
        pack({"codec_id": "x"}, {"a": np.array([1, 2, 3], np.uint8)}),
        pack({}, {}),
        pack({"edge": True, "text": "non-ASCII header text: \u00e9\u6f22"}, edge, compress="zstd"),
        pack({"many": 40}, many),
        pack({"zeros": 1}, {"z": np.zeros(16384, np.int32), "one": np.ones(3, np.float64)}),
    ]


def codec_slfs(seed: int = 0):
    """Two small SLFs (RGB with masked texels; one channel on a scattered atlas) for codec files."""
    import slfcl
    from slfcl.synthetic import glossy_slf
    a = glossy_slf(rows=3, cols=4, m1=4, m2=4, seed=seed, invalid_fraction=0.2, black_fraction=0.1, supersample=1)
    b = glossy_slf(rows=1, cols=6, m1=3, m2=7, channels=1, seed=seed + 1, black_fraction=0.0, supersample=1)
    b = slfcl.SurfaceLightField(b.radiance, texels=np.array([[0, 5], [1, 1], [2, 0], [0, 0], [3, 3], [1, 4]]),
                                atlas_shape=(4, 6), name="one-channel")
    return a, b


def codec_configs() -> list[dict]:
    """A small configuration of every registered codec (the fixtures of tests/test_compat.py too)."""
    return [{"id": "eob", "n_clusters": 2, "n_exemplars": 2, "train_sparsity": 4, "max_iter": 2, "train_fraction": 1.0},
            {"id": "eob", "n_clusters": 1, "n_exemplars": 2, "train_sparsity": 3, "max_iter": 2, "basis_dtype": "float32",
             "tolerance": 0.0},
            {"id": "cpca", "n_clusters": 2, "n_components": 2},
            {"id": "sh", "order": 1.5},
            {"id": "ksvd", "n_atoms": 6, "sparsity": 2, "ksvd_iter": 1}]


def codec_corpus(seed: int = 0) -> list[bytes]:
    """Small valid files of every registered codec, each on both SLFs of :func:`codec_slfs`."""
    import slfcl
    from threadpoolctl import threadpool_limits
    files = []
    with threadpool_limits(1, "blas"):
        for slf in codec_slfs(seed):
            for cfg in codec_configs():
                files.append(slfcl.get_codec(cfg).encode(slf, progress=False))
    return files


# ------------------------------------------------------------------------- forged files

FORGED_VIEW = (11, 13)       # the G-buffer every forged file is rendered with (h, w)
FORGED_OUTCOMES = ("decode_rejected", "decode_identical", "decode_forged", "render_rejected", "render_ok",
                   "render_stricter", "unchanged", "exceptions", "killed", "memory_over", "wrong", "lenient",
                   "crashes", "hangs")


def forge(rng: random.Random, header: dict, sections: dict) -> bytes:
    """A valid container (every checksum right) around forged content: header values, section
    values, shapes and dtypes changed (m_codec's mutations, one to three of them)."""
    h = json.loads(json.dumps(header))
    secs = {k: v.copy() for k, v in sections.items()}
    with np.errstate(all="ignore"):   # junk on purpose: casts may overflow
        for _ in range(rng.choice([1, 1, 1, 2, 3])):
            if rng.random() < 0.3:
                _mutate_header(rng, h)
            else:
                _mutate_section(rng, secs)
    return pack(h, secs)


def forged_view(name: str):
    """A G-buffer of one object: uv over the whole atlas and its edges, directions from the
    pole to below the horizon, a row of background."""
    from slfcl.gbuffer import GBuffer
    h, w = FORGED_VIEW
    y, x = np.mgrid[0:h, 0:w]
    uv = np.stack([x / (w - 1), y / (h - 1)], axis=-1)
    th = np.radians(95) * x / (w - 1)
    ph = 2 * np.pi * y / h
    d = np.stack([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)], axis=-1)
    obj = np.zeros((h, w), np.int32)
    obj[0] = -1
    return GBuffer(obj, uv, d, [name])


def _renderer_for(codec_id, data, decoded):
    """The renderer slfcl offers for this file, chosen as a caller would, by the codec its header
    names: that codec's own shader straight from the bytes where it declares one (EOB, CPCA), else
    the raw-SLF shader on the decoded SLF (None when the decode was refused). ``codec_id`` (the
    original's) decides only when the header cannot be read (then the renderer must refuse it)."""
    from slfcl.codecs import codec_class
    from slfcl.render import Renderer
    try:
        header = unpack(data)[0]
        cls = codec_class(header)
    except FormatError:
        header, cls = None, codec_class({"codec": {"id": codec_id}})
    try:
        from_codes = cls.shades_codes(header) if header is not None else cls.shader is not None
    except FormatError:
        from_codes = cls.shader is not None           # the renderer must refuse what cannot be read
    if from_codes:
        return lambda: Renderer({"o": data})
    return None if decoded is None else (lambda: Renderer({"o": decoded}))


def _forged_case(data, codec_id, original, limit, rt, hook=None):
    """Decode and render one forged file -> (counts to add, problem or None). ``hook`` runs
    where the decode does (the self-test's stand-in for a faulty reader)."""
    import slfcl
    add = []
    builds = rt.builds
    # CPU seconds of the whole process (PoCL's threads included), not wall seconds: on a shared
    # machine a case may wait for a core; a loop that spins still counts, one that sleeps is
    # the parent's silence watchdog's.
    t0 = time.process_time()
    decoded = None
    with warnings.catch_warnings():
        # A warning (overflow in a cast, ...) on a forged file is a gap in the checks too.
        warnings.simplefilter("error")
        try:
            if hook is not None:
                hook()
            decoded = slfcl.decode(data)
        except FormatError:
            add.append("decode_rejected")
        except MemoryError:
            return add, ("memory_over", "decode: MemoryError (an allocation beyond the cap)")
        except Exception as e:  # noqa: BLE001 - counting these is the point
            return add, ("exceptions", f"decode {type(e).__name__}: {e}")
        if decoded is not None:
            r = decoded.radiance
            if _same_slf(decoded, original):
                add.append("decode_identical")
            elif r.dtype != np.float32 or not np.all(np.isfinite(r)) or np.any(r < 0):
                return add, ("wrong", "forged file decoded to non-finite or negative radiance")
            else:
                add.append("decode_forged")
        make = _renderer_for(codec_id, data, decoded)
        if make is not None:
            try:
                img = make().render(forged_view("o"))
            except FormatError:
                add.append("render_rejected")
                if decoded is not None:
                    add.append("render_stricter")
            except MemoryError:
                return add, ("memory_over", "render: MemoryError (an allocation beyond the cap)")
            except Exception as e:  # noqa: BLE001
                return add, ("exceptions", f"render {type(e).__name__}: {e}")
            else:
                if decoded is None:
                    return add, ("lenient", "the renderer shaded a file slfcl.decode refuses")
                if not np.all(np.isfinite(img)) or np.any(img < 0):
                    return add, ("wrong", "the renderer shaded non-finite or negative pixels")
                add.append("render_ok")
    dt = max(0.0, time.process_time() - t0 - BUILD_SECONDS * (rt.builds - builds))
    if dt > limit:
        return add, ("hangs", f"hang: {dt:.3f} CPU s > {limit} s")
    return add, None


def _forged_child(corpus_dir: str, seed: int, start: int, stop: int, limit: float, mem_cap_mb: int) -> int:
    """One batch in this (child) process: JSON lines on stdout, {"start": i} before case i and
    {"case": i, ...} after it, so the parent can name the case that killed or hung the child."""
    import faulthandler
    import resource

    import slfcl
    from slfcl.cl import get_runtime
    faulthandler.enable()             # a segfault leaves its Python stack in the child's log
    files = [p.read_bytes() for p in sorted(Path(corpus_dir).glob("*.slfc"))]
    contents = [unpack(f) for f in files]
    ids = [h["codec"]["id"] for h, _ in contents]
    originals = [slfcl.decode(f) for f in files]
    rt = get_runtime()
    for f, cid, o in zip(files, ids, originals):       # build every kernel the originals need, then cap
        make = _renderer_for(cid, f, o)
        make().render(forged_view("o"))
    with open("/proc/self/status") as st:
        vm = next(int(line.split()[1]) * 1024 for line in st if line.startswith("VmSize:"))
    cap = vm + mem_cap_mb * (1 << 20)
    resource.setrlimit(resource.RLIMIT_AS, (cap, cap))
    # SLFCL_FORGED_SELFTEST="kill=I,hang=J,alloc=K": cases I, J, K stand in for a reader that
    # crashes, hangs or allocates without bound, so a test can see each one reported.
    selftest = {int(v): k for k, v in (x.split("=") for x in os.environ.get("SLFCL_FORGED_SELFTEST", "").split(",") if x)}
    hooks = {"kill": lambda: __import__("ctypes").string_at(0),       # a real SIGSEGV, as a bad kernel read
             "hang": lambda: time.sleep(1e6),
             "alloc": lambda: np.ones(1 << 40, np.uint8)}
    out = sys.stdout
    for i in range(start, stop):
        rng = random.Random(f"forged/{seed}/{i}")
        fi = rng.randrange(len(files))
        data = forge(rng, *contents[fi])
        print(json.dumps({"start": i}), file=out, flush=True)
        if data == files[fi]:
            add, problem = ["unchanged"], None
        else:
            add, problem = _forged_case(data, ids[fi], originals[fi], limit, rt, hooks.get(selftest.get(i)))
        rec = {"case": i, "file": fi, "add": add}
        if problem is not None:
            rec["kind"], rec["problem"] = problem[0], problem[1][:300]
        print(json.dumps(rec), file=out, flush=True)
    return 0


def fuzz_forged(cases: int, seed: int = 0, time_limit_per_case: float = 1.0, batch: int = 2000, workers: int = 1,
                mem_cap_mb: int = 1024, hang_seconds: float = 120.0, progress: bool = False,
                save_failures: str | None = None) -> dict:
    """``cases`` forged files (see :func:`forge`) of every registered codec, each decoded and
    rendered, in batches in child processes with an address-space cap (``mem_cap_mb`` over what
    the child holds once its kernels are built). A child killed by a signal names its case a
    crash (``killed``: an out-of-bounds kernel access), silence for ``hang_seconds`` a hang, a
    MemoryError an unbounded allocation (``memory_over``). -> counts (FORGED_OUTCOMES), failures."""
    import selectors
    import subprocess
    import tempfile
    counts = {k: 0 for k in FORGED_OUTCOMES}
    failures = []
    t_start = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="slfcl-forged-") as tmp:
        corpus = codec_corpus(seed)
        for k, f in enumerate(corpus):
            Path(tmp, f"{k:03d}.slfc").write_bytes(f)
        todo = [(a, min(a + batch, cases)) for a in range(0, cases, batch)]
        running = {}
        sel = selectors.DefaultSelector()
        done = 0

        def launch(lo, hi):
            cmd = [sys.executable, str(Path(__file__).resolve()), "--forged-child", tmp, str(seed), str(lo), str(hi),
                   str(time_limit_per_case), str(mem_cap_mb)]
            log = open(Path(tmp, f"child{lo}.err"), "w+b")      # a file: a chatty child never blocks on it
            p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=log)
            st = {"hi": hi, "current": None, "next": lo, "last": time.perf_counter(), "buf": "", "log": log}
            running[p] = st
            sel.register(p.stdout, selectors.EVENT_READ, p)

        def fail(i, kind, problem, file=None):
            counts["hangs" if kind == "hangs" else kind] += 1
            if kind != "hangs":
                counts["crashes"] += 1
            if len(failures) < 20:
                failures.append({"case": i, "file": file, "kind": kind, "problem": problem})
            if save_failures and i is not None:
                os.makedirs(save_failures, exist_ok=True)
                rng = random.Random(f"forged/{seed}/{i}")
                fi = rng.randrange(len(corpus))
                Path(save_failures, f"forged{i}.slfc").write_bytes(forge(rng, *unpack(corpus[fi])))

        def finish(p, st, hung=False):
            sel.unregister(p.stdout)
            if hung:
                p.kill()
            p.wait()
            st["log"].seek(0)
            err = st["log"].read().decode(errors="replace")[-500:]
            st["log"].close()
            running.pop(p)
            nxt = None if st["current"] is None else st["current"] + 1
            if hung and st["current"] is None:
                # Silent between cases (starting up, or after a case it reported): no case to
                # blame, so the rest of the batch goes to a fresh child; silent before its first
                # case means the child cannot start at all.
                if st.get("seen") is None:
                    raise RuntimeError(f"a fuzzing child said nothing for {5 * hang_seconds} s before its first case: {err}")
                nxt = st["next"]
            elif hung:
                fail(st["current"], "hangs", f"no answer for {hang_seconds} s")
            elif p.returncode != 0:
                why = f"signal {-p.returncode}" if p.returncode < 0 else f"exit {p.returncode}"
                if st["current"] is None and st.get("seen") is None:
                    raise RuntimeError(f"a fuzzing child failed before its first case ({why}): {err}")
                fail(st["current"], "killed", f"child died ({why}) in this case: {err.strip()[-200:]}")
            else:
                nxt = None
            if nxt is not None and nxt < st["hi"]:
                todo.insert(0, (nxt, st["hi"]))     # the rest of the batch in a fresh child

        while todo or running:
            while todo and len(running) < workers:
                launch(*todo.pop(0))
            for key, _ in sel.select(timeout=1.0):
                p = key.data
                st = running[p]
                # Unbuffered: what the pipe holds now, every complete line of it (a buffered
                # readline would leave lines where select cannot see them).
                chunk = os.read(p.stdout.fileno(), 1 << 16)
                if not chunk:
                    finish(p, st)
                    continue
                st["last"] = time.perf_counter()
                *lines, st["buf"] = (st["buf"] + chunk.decode()).split("\n")
                for line in lines:
                    rec = json.loads(line)
                    if "start" in rec:
                        st["current"] = rec["start"]
                        continue
                    st["current"], st["seen"], st["next"] = None, True, rec["case"] + 1
                    for k in rec["add"]:
                        counts[k] += 1
                    if "kind" in rec:
                        fail(rec["case"], rec["kind"], rec["problem"], rec["file"])
                    done += 1
                    if progress and done % 10000 == 0:
                        print(f"  {done} cases, {time.perf_counter() - t_start:.1f} s, {counts['crashes']} crashes, "
                              f"{counts['hangs']} hangs", flush=True)
            now = time.perf_counter()
            for p, st in list(running.items()):
                # A case gets hang_seconds; a child between cases (imports, kernel builds on a
                # loaded machine) five times that, so no stuck child can stall the run.
                if now - st["last"] > (hang_seconds if st["current"] is not None else 5 * hang_seconds):
                    finish(p, st, hung=True)
    counts.update(cases=cases, seconds=time.perf_counter() - t_start, failures=failures, files=len(corpus))
    return counts


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--cases", type=int, default=100000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--time-limit", type=float, default=1.0, help="seconds per case (a hang beyond)")
    ap.add_argument("--corpus", nargs="+", default=[], metavar="FILE", help="valid .slfc files to mutate")
    ap.add_argument("--only-corpus", action="store_true", help="skip the synthetic files")
    ap.add_argument("--save-failures", metavar="DIR", help="write each failing case's bytes here")
    ap.add_argument("--codecs", action="store_true",
                    help="add files of every registered codec, mutate their content, and decode every case")
    ap.add_argument("--forged", action="store_true",
                    help="forged content in valid containers of every codec, decoded and rendered in child processes")
    ap.add_argument("--workers", type=int, default=1, help="--forged: child processes at a time")
    ap.add_argument("--batch", type=int, default=2000, help="--forged: cases per child process")
    ap.add_argument("--mem-cap-mb", type=int, default=1024, help="--forged: address space a child may add (MiB)")
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["--forged-child"]:
        d, seed, lo, hi, limit, cap = argv[1:7]
        return _forged_child(d, int(seed), int(lo), int(hi), float(limit), int(cap))
    args = ap.parse_args(argv)
    if args.forged:
        print(f"forging {args.cases} files of every codec, seed {args.seed}, {args.workers} worker(s), "
              f"batches of {args.batch}, +{args.mem_cap_mb} MiB address space per child")
        r = fuzz_forged(args.cases, args.seed, args.time_limit, args.batch, args.workers, args.mem_cap_mb,
                        progress=True, save_failures=args.save_failures)
        for f in r["failures"]:
            print(f"FAIL case {f['case']} file {f['file']} {f['kind']}: {f['problem']}")
        for k in FORGED_OUTCOMES[:-2]:
            print(f"{k}: {r[k]}")
        print(f"seconds: {r['seconds']:.1f}")
        print(f"cases: {r['cases']}")
        print(f"crashes: {r['crashes']}")
        print(f"hangs: {r['hangs']}")
        return 1 if r["crashes"] or r["hangs"] else 0
    files = [] if args.only_corpus else synthetic_corpus(args.seed)
    files += [Path(p).read_bytes() for p in args.corpus]
    if args.codecs:
        # Only codec files then: slfcl.decode of the container-only synthetic files is meaningless.
        files = codec_corpus(args.seed) + [Path(p).read_bytes() for p in args.corpus]
    print(f"fuzzing {len(files)} files ({', '.join(str(len(f)) for f in files)} bytes), "
          f"{args.cases} cases, seed {args.seed}, time limit {args.time_limit} s/case")
    r = fuzz(files, args.cases, args.seed, args.time_limit, progress=True, save_failures=args.save_failures,
             decode=args.codecs)
    print(f"{'mutation':10s} {'cases':>7s} {'unchanged':>10s} {'rejected':>9s} {'accepted':>9s} {'bad':>5s}")
    for k, v in r["by_mutation"].items():
        print(f"{k:10s} {v['cases']:7d} {v['unchanged']:10d} {v['rejected']:9d} {v['accepted']:9d} {v['bad']:5d}")
    for f in r["failures"]:
        print(f"FAIL case {f['case']} file {f['file']} {f['mutation']} refixed={f['refixed']}: {f['problem']}")
    for k in ("unchanged", "rejected", "identical", "forged_valid", "exceptions", "internal", "wrong", "inconsistent",
              "memory_over") + (("decode_rejected", "decode_identical", "decode_forged") if args.codecs else ()):
        print(f"{k}: {r[k]}")
    print(f"seconds: {r['seconds']:.1f}")
    print(f"max_case_seconds: {r['max_case_seconds']:.4f}")
    print(f"max_peak_bytes: {r['max_peak_bytes']}")
    print(f"max_peak_over_bound: {r['max_peak_over_bound']:.3f}")
    print(f"cases: {r['cases']}")
    print(f"crashes: {r['crashes']}")
    print(f"hangs: {r['hangs']}")
    return 1 if r["crashes"] or r["hangs"] else 0


if __name__ == "__main__":
    sys.exit(main())
