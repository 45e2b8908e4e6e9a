"""The .slfc container: exact round trips, deterministic bytes, FormatError (and only FormatError)
for every kind of damage, bounded allocation, atomic saves, and the issue-7 fuzzer at 2000 cases."""
from __future__ import annotations

import base64
import importlib.util
import json
import os
import struct
import subprocess
import sys
import tracemalloc
from pathlib import Path

import numpy as np
import pytest
import zstandard

from slfcl import container as C
from slfcl.container import FORMAT_VERSION, FormatError, describe, load, pack, save, unpack

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("fuzz_container", ROOT / "tools" / "fuzz_container.py")
fuzzmod = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(fuzzmod)

DTYPES = ["bool", "uint8", "int8", "uint16", "int16", "uint32", "int32", "uint64", "int64",
          "float16", "float32", "float64"]
SHAPES = [(), (0,), (1,), (7,), (3, 0), (0, 5, 2), (13, 11), (2, 3, 5, 7)]


def _random(dt, shape, rng):
    dt = np.dtype(dt)
    if dt.kind == "b":
        return rng.random(shape) < 0.5
    if dt.kind in "iu":
        info = np.iinfo(dt)
        return rng.integers(info.min, info.max, shape, dtype=dt, endpoint=True)
    a = (rng.standard_normal(shape) * 10 ** rng.uniform(-3, 3, shape)).astype(dt)
    flat = a.reshape(-1)
    if flat.size >= 4:   # special values must survive bit-exactly
        flat[:4] = [np.inf, -np.inf, np.nan, -0.0]
    return a


def _assert_same(a: dict, b: dict):
    assert list(a) == list(b)   # order kept too
    for k in a:
        assert b[k].dtype == np.dtype(a[k].dtype).newbyteorder("="), k
        assert b[k].shape == a[k].shape, k
        assert np.ascontiguousarray(a[k]).astype(b[k].dtype).tobytes() == b[k].tobytes(), k


def _small_file(compress="auto") -> bytes:
    return pack({"codec_id": "t", "m": [1, 2]},
                {"v": np.arange(24, dtype=np.float16).reshape(4, 6), "i": np.arange(5, dtype=np.uint16),
                 "e": np.zeros((0, 3), np.int32), "z": np.zeros(64, np.int32)}, compress=compress)


def _entries(data):
    return fuzzmod.layout(bytearray(data))["entries"]


def _refixed(b: bytearray) -> bytes:
    fuzzmod.refix(b)
    return bytes(b)


# ------------------------------------------------------------------------------------ round trips

@pytest.mark.parametrize("compress", ["auto", "zstd", "none"])
@pytest.mark.parametrize("dt", DTYPES)
def test_round_trip_every_dtype_and_shape(dt, compress, rng):
    secs = {f"a{j}": _random(dt, s, rng) for j, s in enumerate(SHAPES)}
    secs["big"] = _random(dt, (1000,), rng)
    secs["const"] = np.zeros(5000, dt)      # compressible: exercises both zstd codes
    header = {"codec_id": "test", "dtype": dt, "nested": {"a": [1, 2.5, None, True, "x"]}}
    h, out = unpack(pack(header, secs, compress=compress))
    assert h == header
    _assert_same(secs, out)
    for a in out.values():
        assert a.flags.writeable and a.flags.c_contiguous and a.dtype.isnative


def test_arrays_are_owned_writable_native():
    data = pack({}, {"a": np.arange(10, dtype=">f4"), "b": np.arange(10, dtype=">i8")[::2],
                     "c": np.arange(12, dtype=np.float64).reshape(3, 4).T})
    _, out = unpack(data)
    assert out["a"].dtype == np.float32 and out["a"].dtype.isnative
    np.testing.assert_array_equal(out["b"], [0, 2, 4, 6, 8])
    np.testing.assert_array_equal(out["c"], np.arange(12.0).reshape(3, 4).T)
    out["a"][0] = 5   # not a view of the file's bytes
    assert unpack(data)[1]["a"][0] == 0


def test_bool_values_are_normalised():
    raw = np.array([0, 1, 2, 255], np.uint8).view(np.bool_)   # numpy allows such views
    _, out = unpack(pack({}, {"m": raw}))
    assert out["m"].view(np.uint8).tolist() == [0, 1, 1, 1]


def test_empty_and_many_sections():
    assert unpack(pack({}, {})) == ({}, {})
    secs = {f"s{i:04d}": np.full(i % 7, i, np.int32) for i in range(600)}
    h, out = unpack(pack({"n": 600}, secs))
    _assert_same(secs, out)
    assert len(pack({}, {})) == C.PRELUDE_SIZE + 8    # "{}" padded


def test_names():
    odd = ["a", " x y ", "~!@#$%^&*()_+-=[]{}|;':\",./<>?`", "n" * 255]
    _, out = unpack(pack({}, {n: np.zeros(1, np.uint8) for n in odd}))
    assert list(out) == odd
    for bad in ["", "n" * 256, "caf\u00e9", "tab\t", "nl\n", "\x7f"]:
        with pytest.raises(ValueError, match="printable ASCII"):
            pack({}, {bad: np.zeros(1)})
    with pytest.raises(TypeError, match="name"):
        pack({}, {3: np.zeros(1)})


def test_header_json_exactness():
    header = {"s": "non-ASCII \u00e9\u6f22 \ud800 lone surrogate", "big": 2 ** 80, "neg": -1,
              "f": [0.1, -0.0, 1e300, 5e-324], "deep": [[[[{"k": None}]]]], "": "empty key"}
    assert unpack(pack(header, {}))[0] == header
    for bad, exc in [({"t": (1, 2)}, TypeError), ({"n": np.int64(3)}, TypeError), ({1: 2}, TypeError),
                     ({"x": float("nan")}, ValueError), ({"x": float("inf")}, ValueError),
                     ({"o": object()}, TypeError), ([1], TypeError), ({"b": b"x"}, TypeError)]:
        with pytest.raises(exc):
            pack(bad, {})
    deep = {}
    d = deep
    for _ in range(C.MAX_JSON_DEPTH + 1):
        d["a"] = {}
        d = d["a"]
    with pytest.raises(ValueError, match="deeper"):
        pack(deep, {})


def test_unsupported_input():
    for arr in [np.zeros(2, np.complex64), np.array(["a"]), np.array([object()]), np.zeros(2, "M8[s]"),
                np.zeros(2, [("a", "<i4")]), np.zeros(2, np.clongdouble)]:
        with pytest.raises(TypeError, match="dtype"):
            pack({}, {"a": arr})
    with pytest.raises(TypeError, match="numpy array"):
        pack({}, {"a": [1, 2]})
    with pytest.raises(TypeError):
        pack({}, [("a", np.zeros(1))])
    with pytest.raises(ValueError, match="compress"):
        pack({}, {}, compress="gzip")
    with pytest.raises(TypeError):
        unpack("not bytes")
    with pytest.raises(TypeError):
        unpack(None)


def test_bytes_like_inputs():
    data = _small_file()
    ref = unpack(data)
    for form in (bytearray(data), memoryview(data), memoryview(b"xx" + data)[2:]):
        h, s = unpack(form)
        assert h == ref[0]
        _assert_same(ref[1], s)


def test_compression_choice():
    rng = np.random.default_rng(0)
    secs = {"noise": rng.integers(0, 256, 4096).astype(np.uint8),
            "values": rng.laplace(0, 0.1, 4096).astype(np.float16),
            "zeros": np.zeros(4096, np.int32), "empty": np.zeros(0, np.float32)}
    auto, none, z = (describe(pack({}, secs, compress=m)) for m in ("auto", "none", "zstd"))
    comp = {s["name"]: s["compression"] for s in auto["sections"]}
    # Random bytes do not shrink; float16 exponents do once their bytes are split into planes.
    assert comp == {"noise": "none", "values": "zstd-shuffle", "zeros": "zstd", "empty": "none"}
    assert all(s["compression"] == "none" for s in none["sections"])
    assert all(s["compression"] != "none" for s in z["sections"])
    assert auto["file_bytes"] <= none["file_bytes"]
    for s in auto["sections"]:
        assert s["stored_bytes"] <= s["raw_bytes"]
        assert s["offset"] % 8 == 0


# ---------------------------------------------------------------------------------- determinism

def test_deterministic_bytes():
    rng = np.random.default_rng(1)
    secs = {"v": rng.standard_normal((100, 3)).astype(np.float16), "i": rng.integers(0, 256, 300).astype(np.uint16)}
    a = pack({"b": 1, "a": {"y": 2, "x": 1}}, secs)
    b = pack({"a": {"x": 1, "y": 2}, "b": 1}, {k: v.copy() for k, v in secs.items()})
    assert a == b
    assert len(a) % 8 == 0


def test_deterministic_across_processes():
    code = ("import numpy as np, hashlib, sys; from slfcl.container import pack; "
            "r = np.random.default_rng(5); "
            "d = pack({'k': {'z': 1, 'a': [1.5, 'x']}}, {'v': r.standard_normal(999).astype(np.float16), "
            "'n': r.integers(0, 9, 77).astype(np.int32)}); print(hashlib.sha256(d).hexdigest())")
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    out = {subprocess.run([sys.executable, "-c", code], env=dict(env, PYTHONHASHSEED=s), check=True,
                          capture_output=True, text=True).stdout for s in ("1", "2")}
    assert len(out) == 1


# A version-1 file, written once and committed here: later versions must keep reading it
# (sections stored as none, zstd and zstd-shuffle), and its uncompressed twin byte for byte.
FIXTURE_B64 = (
    "iVNMRg0KGgoBAAAALQAAAB4BAAAGAAAAztyG6+eL33gAAAAArh4Re3siY29kZWNfaWQiOiJmaXh0dXJlIiwibSI6WzQsNF0s"
    "InMiOiJcdTAwZTkifQAAAAQKAAI2/ZJWUAAAAAAAAABQAAAAAAAAAHgBAAAAAAAAdmFscwoAAAAAAAAABAAAAAAAAAADBAIB"
    "CquAt3gAAAAAAAAAJAAAAAAAAADIAQAAAAAAAGlkeDwAAAAAAAAABAIBAY+V+O4eAAAAAAAAABIAAAAAAAAA8AEAAAAAAAB0"
    "ZXh0HgAAAAAAAAADBwICrPL0FTAAAAAAAAAAHAAAAAAAAAAIAgAAAAAAAHJlYwQAAAAAAAAAAwAAAAAAAAAEAQABs4OEiQMA"
    "AAAAAAAAAwAAAAAAAAAoAgAAAAAAAG1hc2sDAAAAAAAAAAQMAAIAAAAAAAAAAAAAAAAAAAAAAAAAADACAAAAAAAAbm9uZQAA"
    "AAAAAAAAAgAAAAAAAAAAAADAl78uv8W+XL7zvYq9Ib24vE+8y7v5uie6VbmDuGK3vrUatOywkKqQKuwwGjS+NWI3gzhVOSc6"
    "+TrLO088uDwhPYo98z1cPsU+Lj+XPwBAKLUv/SB43QAAkAABAgMEBQYHCAkKCwwNDg8QAAIAwEkiZM4lAAAAACi1L/0gHk0A"
    "ABhhYmMBAIZuCAAAAAAAACi1L/0gMJ0AAGgAAQIDBAUGBwgJCgsAAQBI8AUAAAAAAQABAAAAAAA="
)
FIXTURE_NONE_B64 = (
    "iVNMRg0KGgoBAAAALQAAAB4BAAAGAAAAztyG63QjrFsAAAAADhqNpXsiY29kZWNfaWQiOiJmaXh0dXJlIiwibSI6WzQsNF0s"
    "InMiOiJcdTAwZTkifQAAAAQKAAI2/ZJWUAAAAAAAAABQAAAAAAAAAHgBAAAAAAAAdmFscwoAAAAAAAAABAAAAAAAAAADBAAB"
    "lEErJngAAAAAAAAAeAAAAAAAAADIAQAAAAAAAGlkeDwAAAAAAAAABAIAAYH8sUgeAAAAAAAAAB4AAAAAAAAAQAIAAAAAAAB0"
    "ZXh0HgAAAAAAAAADBwACUQtStjAAAAAAAAAAMAAAAAAAAABgAgAAAAAAAHJlYwQAAAAAAAAAAwAAAAAAAAAEAQABs4OEiQMA"
    "AAAAAAAAAwAAAAAAAACQAgAAAAAAAG1hc2sDAAAAAAAAAAQMAAIAAAAAAAAAAAAAAAAAAAAAAAAAAJgCAAAAAAAAbm9uZQAA"
    "AAAAAAAAAgAAAAAAAAAAAADAl78uv8W+XL7zvYq9Ib24vE+8y7v5uie6VbmDuGK3vrUatOywkKqQKuwwGjS+NWI3gzhVOSc6"
    "+TrLO088uDwhPYo98z1cPsU+Lj+XPwBAAAABAAIAAwAEAAUABgAHAAgACQAKAAsADAANAA4ADwAQAAAAAQACAAMABAAFAAYA"
    "BwAIAAkACgALAAwADQAOAA8AEAAAAAEAAgADAAQABQAGAAcACAAJAAoACwAMAA0ADgAPABAAAAABAAIAAwAEAAUABgAHAAgA"
    "YWJjYWJjYWJjYWJjYWJjYWJjYWJjYWJjYWJjYWJjAAAAAAAAAQAAAAIAAAADAAAABAAAAAUAAAAGAAAABwAAAAgAAAAJAAAA"
    "CgAAAAsAAAABAAEAAAAAAA=="
)


def _fixture_sections():
    return {"vals": np.linspace(-2, 2, 40).astype(np.float16).reshape(10, 4),
            "idx": (np.arange(60) % 17).astype(np.uint16),
            "text": np.frombuffer(b"abc" * 10, np.uint8).copy(),
            "rec": np.arange(12, dtype=np.int32).reshape(4, 3), "mask": np.array([True, False, True]),
            "none": np.zeros((0, 2), np.float64)}


def test_fixture_v1_still_decodes():
    data = base64.b64decode(FIXTURE_B64)
    h, s = unpack(data)
    assert h == {"codec_id": "fixture", "m": [4, 4], "s": "\u00e9"}
    _assert_same(_fixture_sections(), s)
    info = describe(data)
    assert info["version"] == 1
    assert {x["compression"] for x in info["sections"]} >= {"zstd", "zstd-shuffle", "none"}
    # The uncompressed form depends on no zstd version: it must be reproduced byte for byte.
    assert base64.b64encode(pack(h, _fixture_sections(), compress="none")).decode() == FIXTURE_NONE_B64


# ------------------------------------------------------------------------------------ damage

def test_truncation_at_every_byte():
    for data in (_small_file(), _small_file("none")):
        for n in range(len(data)):
            with pytest.raises(FormatError):
                unpack(data[:n])
        with pytest.raises(FormatError, match="truncated"):
            unpack(data[:len(data) // 2])


def test_every_single_bit_flip():
    data = _small_file()
    for pos in range(len(data)):
        for bit in range(8):
            b = bytearray(data)
            b[pos] ^= 1 << bit
            with pytest.raises(FormatError):
                unpack(bytes(b))


def test_bit_flips_large_file(rng):
    data = pack({"x": 1}, {"v": rng.standard_normal(20000).astype(np.float16),
                           "i": rng.integers(0, 256, 20000).astype(np.uint16)})
    for _ in range(300):
        b = bytearray(data)
        b[int(rng.integers(len(b)))] ^= 1 << int(rng.integers(8))
        with pytest.raises(FormatError):
            unpack(bytes(b))


def test_foreign_files():
    data = _small_file()
    foreign = [b"", b"\x89", b"hello world", b"\x89PNG\r\n\x1a\n" + bytes(64), b"PK\x03\x04" + bytes(64),
               b"\x1f\x8b\x08" + bytes(60), json.dumps({"codec_id": "eob"}).encode(), bytes(100),
               np.random.default_rng(0).bytes(500), data[8:], C.MAGIC]
    for f in foreign:
        with pytest.raises(FormatError):
            unpack(f)
    with pytest.raises(FormatError, match="not an .slfc"):
        unpack(b"\x89PNG\r\n\x1a\n" + bytes(64))
    with pytest.raises(FormatError, match="text-mode"):
        unpack(data.replace(b"\r\n", b"\n"))
    with pytest.raises(FormatError, match="text-mode"):
        unpack(data.replace(b"\n", b"\r\n"))


def test_version_and_reserved_fields():
    b = bytearray(_small_file())
    struct.pack_into("<H", b, 8, 7)
    with pytest.raises(FormatError, match="version 7"):
        unpack(_refixed(b))
    b = bytearray(_small_file())
    struct.pack_into("<H", b, 10, 1)
    with pytest.raises(FormatError, match="reserved"):
        unpack(_refixed(b))


HUGE = [0, 1, 2, 7, 9, 2 ** 15, 2 ** 31 - 1, 2 ** 31, 2 ** 32 - 1, 2 ** 32, 2 ** 62, 2 ** 63, 2 ** 64 - 1]


@pytest.mark.parametrize("refix", [False, True], ids=["raw", "crc-refixed"])
def test_every_field_huge_or_negative(refix):
    data = _small_file()
    ref = unpack(data)
    lay = fuzzmod.layout(bytearray(data))
    assert len(lay["fields"]) > 30
    for name, off, w in lay["fields"]:
        top = (1 << (8 * w)) - 1
        orig = struct.unpack_from(fuzzmod._FMT[w], data, off)[0]
        for v in sorted({x & top for x in HUGE + [top, top - 1, orig + 1, orig - 1, top + 1 - 8]}):
            b = bytearray(data)
            struct.pack_into(fuzzmod._FMT[w], b, off, v)
            if refix:
                fuzzmod.refix(b)
            if bytes(b) == data:
                continue
            tracemalloc.start()
            try:
                h, s = unpack(bytes(b))
            except FormatError:
                continue
            finally:
                peak = tracemalloc.get_traced_memory()[1]
                tracemalloc.stop()
                assert peak < (1 << 20), (name, v, peak)
            # Accepted only as a consistent file (e.g. a compression code changed and CRC refixed).
            assert refix, (name, v)
            assert (h, list(s)) == (ref[0], list(ref[1])) or unpack(pack(h, s))[0] == h


def _craft(data, **changes) -> bytes:
    """Set named fields of the first section-table entry (or prelude), then refix the CRCs."""
    b = bytearray(data)
    e = _entries(data)[changes.pop("entry", 0)]
    offs = {n: (e["at"] + o, w) for n, o, w in fuzzmod.ENTRY_FIELDS}
    offs.update({n: (o, w) for n, o, w in fuzzmod.PRELUDE_FIELDS})
    for k, v in changes.items():
        o, w = offs[k]
        struct.pack_into(fuzzmod._FMT[w], b, o, v)
    return _refixed(b)


def test_specific_messages():
    data = _small_file()   # sections: v (zstd*), i, e (empty), z (zstd)
    cases = [(dict(dtype=0), "unknown dtype code 0"), (dict(dtype=99), "unknown dtype code 99"),
             (dict(compression=9), "unknown compression code 9"), (dict(ndim=40), "run past|dimensions"),
             (dict(raw_len=10 ** 9), "raw length"), (dict(offset=0), "offset"),
             (dict(stored_len=2 ** 63), "raw length|stored"), (dict(header_len=2 ** 30), "header length"),
             (dict(section_count=10 ** 6), "section count"), (dict(table_len=2 ** 32 - 1), "truncated|section count")]
    for change, msg in cases:
        with pytest.raises(FormatError, match=msg):
            unpack(_craft(data, **change))
    with pytest.raises(FormatError, match="'v'"):   # section errors name the section
        unpack(_craft(data, dtype=0))


def test_zstd_ratio_bound_checked_before_allocating():
    data = pack({}, {"z": np.zeros(1 << 16, np.uint8)}, compress="zstd")
    e = _entries(data)[0]
    assert e["comp"] == C.ZSTD
    # Claim 2^40 raw bytes (a shape to match) behind a handful of stored bytes, CRCs all valid.
    b = bytearray(data)
    struct.pack_into("<Q", b, e["at"] + 8, 1 << 40)
    struct.pack_into("<Q", b, e["at"] + C._ENTRY.size + 1, 1 << 40)
    tracemalloc.start()
    with pytest.raises(FormatError, match="more than 32768"):
        unpack(_refixed(b))
    assert tracemalloc.get_traced_memory()[1] < (1 << 20)
    tracemalloc.stop()


def test_zstd_frame_size_mismatch_and_garbage():
    secs = {"a": np.arange(1000, dtype=np.uint8) % 7}
    data = pack({}, secs, compress="zstd")
    e = _entries(data)[0]
    other = zstandard.ZstdCompressor(level=3).compress(bytes(999) + b"x")   # 1000 bytes, wrong content
    assert len(other) <= e["stored"]
    # A frame that declares another size than the table; then garbage that is no frame at all.
    small = zstandard.ZstdCompressor(level=3).compress(bytes(500))
    for payload, msg in [(small, "declares 500"), (b"\x00" * 12, "not a zstd frame"),
                         (other + b"\x00" * 3, "damaged|unused")]:
        b = bytearray(data[:e["offset"]]) + payload
        b += bytes(C._align(len(b)) - len(b))
        struct.pack_into("<Q", b, e["at"] + 16, len(payload))
        with pytest.raises(FormatError, match=msg):
            unpack(_refixed(b))


def test_duplicate_names_padding_trailing_bool():
    data = pack({}, {"aa": np.zeros(3, np.uint8), "ab": np.ones(3, np.bool_)}, compress="none")
    e0, e1 = _entries(data)
    b = bytearray(data)
    b[e1["at"] + 32:e1["at"] + 34] = b"aa"
    with pytest.raises(FormatError, match="duplicate"):
        unpack(_refixed(b))
    b = bytearray(data)
    b[e0["offset"] + 3] = 1                       # padding after section "aa"
    with pytest.raises(FormatError, match="padding"):
        unpack(_refixed(b))
    with pytest.raises(FormatError, match="trailing"):
        unpack(data + bytes(8))
    b = bytearray(data)
    b[e1["offset"]] = 2                           # a bool that is neither 0 nor 1
    with pytest.raises(FormatError, match="bool"):
        unpack(_refixed(b))


@pytest.mark.parametrize("text", [b"[" * 100000, b"[]", b"1", b'"s"', b"", b"\xff\xfe", b'{"a":1,"a":2}',
                                  b'{"a":NaN}', b'{"a":1e999}', b'{"a":' + b"9" * 5000 + b"}",
                                  b"\xef\xbb\xbf{}", b'{"a":1} x', b"{\"a\":\"\xc3\"}"])
def test_bad_json_headers(text):
    data = _small_file()
    hlen = struct.unpack_from("<I", data, 12)[0]
    t_old, t_new = C._align(40 + hlen), C._align(40 + len(text))
    b = bytearray(data[:40]) + text + bytes(t_new - 40 - len(text)) + data[t_old:]
    struct.pack_into("<I", b, 12, len(text))
    for e in fuzzmod.layout(b, fields=False)["entries"]:
        struct.pack_into("<Q", b, e["at"] + 24, e["offset"] + t_new - t_old)
    with pytest.raises(FormatError, match="JSON"):
        unpack(_refixed(b))


def test_describe():
    data = _small_file()
    info = describe(data)
    assert info["version"] == FORMAT_VERSION and info["file_bytes"] == len(data)
    assert info["header"] == {"codec_id": "t", "m": [1, 2]}
    by = {s["name"]: s for s in info["sections"]}
    assert list(by) == ["v", "i", "e", "z"]
    assert by["v"]["dtype"] == "float16" and by["v"]["shape"] == [4, 6] and by["v"]["raw_bytes"] == 48
    assert by["z"]["compression"] == "zstd" and by["z"]["stored_bytes"] < by["z"]["raw_bytes"] == 256
    assert by["e"]["shape"] == [0, 3] and by["e"]["raw_bytes"] == 0
    assert info["raw_bytes"] == sum(s["raw_bytes"] for s in info["sections"])
    json.dumps(info)   # printable as is by `slfcl info`
    with pytest.raises(FormatError):
        describe(data[:-1])


# ------------------------------------------------------------------------------------- files

def test_save_load(tmp_path):
    data = _small_file()
    p = tmp_path / "a.slfc"
    save(p, data)
    assert load(p) == data and load(str(p)) == data
    save(p, _small_file("none"))                   # overwrite
    assert load(p) == _small_file("none")
    umask = os.umask(0o022)
    os.umask(umask)
    assert (p.stat().st_mode & 0o777) == (0o666 & ~umask)   # not mkstemp's 0600
    assert sorted(os.listdir(tmp_path)) == ["a.slfc"]
    with pytest.raises(ValueError, match="magic"):
        save(tmp_path / "b.slfc", b"not slfc data")
    with pytest.raises(FileNotFoundError):
        save(tmp_path / "missing" / "c.slfc", data)
    assert sorted(os.listdir(tmp_path)) == ["a.slfc"]


def test_load_errors(tmp_path):
    with pytest.raises(FileNotFoundError):
        load(tmp_path / "nope.slfc")
    (tmp_path / "short.slfc").write_bytes(C.MAGIC + b"\x01")
    with pytest.raises(FormatError, match="short.slfc.*truncated"):
        load(tmp_path / "short.slfc")
    (tmp_path / "x.png").write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(100))
    with pytest.raises(FormatError, match="x.png.*not an .slfc"):
        load(tmp_path / "x.png")


@pytest.mark.parametrize("where", ["write", "fsync", "replace"])
@pytest.mark.parametrize("exc", [OSError("disk full"), KeyboardInterrupt()])
def test_interrupted_save_keeps_old_file(tmp_path, monkeypatch, where, exc):
    old, new = _small_file("none"), _small_file()
    p = tmp_path / "scene.slfc"
    save(p, old)

    def boom(*a, **k):
        raise exc

    if where == "write":
        def half(f, data):   # the writer dies half-way through
            f.write(data[:len(data) // 2])
            f.flush()
            raise exc
        monkeypatch.setattr(C, "_write_all", half)
    else:
        monkeypatch.setattr(C.os, where, boom)
    with pytest.raises(type(exc)):
        save(p, new)
    monkeypatch.undo()
    assert p.read_bytes() == old
    assert os.listdir(tmp_path) == ["scene.slfc"]


# -------------------------------------------------------------------------------------- fuzzer

def test_fuzz_2000_cases(rng):
    files = fuzzmod.synthetic_corpus(0)
    r = fuzzmod.fuzz(files, cases=2000, seed=int(rng.integers(1 << 31)), time_limit_per_case=1.0)
    assert r["cases"] == 2000
    assert r["crashes"] == 0 and r["hangs"] == 0, r["failures"]
    assert r["rejected"] > 1500 and r["wrong"] == 0
    assert sum(v["cases"] for v in r["by_mutation"].values()) == 2000
    assert all(v["cases"] > 0 for v in r["by_mutation"].values())


@pytest.mark.parametrize("text, words", [(b'{"a":1,"a":2}', "'a' appears twice"), (b'{"a":-1e999}', "'-1e999'"),
                                         (b'{"a":[Infinity]}', "'Infinity'")])
def test_bad_json_header_says_what(text, words):
    """The header's JSON refusals say what and where (byte 40, where the header starts)."""
    data = pack({"a": 1}, {})
    b = bytearray(data[:40]) + text + bytes(C._align(40 + len(text)) - 40 - len(text))
    struct.pack_into("<I", b, 12, len(text))
    with pytest.raises(FormatError, match="JSON header at byte 40 does not parse") as e:
        unpack(_refixed(b))
    assert words in str(e.value)
