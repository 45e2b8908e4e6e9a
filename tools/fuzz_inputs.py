#!/usr/bin/env python
"""Structure-aware fuzzing of every input slfcl reads and of the command line's arguments.

Each case takes a small valid file of one kind (SLF .exr / .npz / .npy, chunked SLF folder,
G-buffer, frame) or a valid command line, mutates it the way a damaged or forged input would be
(header values, JSON fields, depth and types, array headers, shapes, dtypes, masks, names and
texels, file kinds, truncation, flipped bytes; arguments out of range, bad output paths) and reads
it (or runs the command) in a child process under a memory cap (RLIMIT_AS) with a timeout per case.

Counted (all must be 0):
  traceback   an exception other than ValueError / TypeError (FormatError is a ValueError) from the
              API, or a command line that does not end in exit 0 or in one line on stderr, exit 2
  hang        a case that ran past its timeout
  alloc       MemoryError under the cap (an allocation the file's size does not justify)
  crash       the child died (a signal)
  silent      a file or argument known to be invalid accepted without an error
  left        a file left behind by a case that failed (or a temporary file by any case)

Usage: python tools/fuzz_inputs.py [--cases 2000] [--seed 0] [--jobs 2] [--per-child 200]
                                   [--mem-mb 3072] [--timeout 20] [--show 5]
Several cases run in one child (--per-child) to pay the start-up once; a child that dies is
replaced and the case it was running is counted.
"""
from __future__ import annotations

import argparse
import contextlib
import io as pyio
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import zipfile

import numpy as np

KINDS = ("exr", "npz", "npy", "chunked", "gbuffer", "frame", "cli")
OUTCOMES = ("refused", "accepted", "traceback", "hang", "alloc", "crash", "silent", "left")
BAD = ("traceback", "hang", "alloc", "crash", "silent", "left")
FAST = ["-q", "--clusters", "2", "--exemplars", "2", "--sparsity", "4", "--max-iter", "2"]


class Timeout(BaseException):
    pass


# Seeds: small valid inputs -------------------------------------------------------------------------

def _seed_slf(rng, name="obj", variance=True):
    from slfcl import SurfaceLightField
    n, atlas = 9, (3, 4)
    pos = rng.choice(atlas[0] * atlas[1], n, replace=False)
    r = rng.random((n, 4, 4, 3)).astype(np.float32)
    var = (rng.random(r.shape) * 1e-3).astype(np.float32) if variance else None
    mask = np.ones(n, bool)
    mask[2] = False
    return SurfaceLightField(r, np.stack(np.divmod(pos, atlas[1]), 1), atlas, mask, name=name,
                             meta={"spp": 4}, variance=var)


def _gbuffer(rng, objects=("a", "b")):
    from slfcl.gbuffer import GBuffer
    h, w = 5, 7
    idx = rng.integers(-1, len(objects), (h, w))
    uv = rng.random((h, w, 2)).astype(np.float32)
    d = rng.normal(size=(h, w, 3))
    d[..., 2] = np.abs(d[..., 2]) + 0.1
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    return GBuffer(idx, uv, d.astype(np.float32), list(objects), {"atlases": {o: [3, 4] for o in objects}})


# Mutation vocabulary -------------------------------------------------------------------------------

DEEP = "[" * 5000 + "]" * 5000
BAD_NUMBERS = [float("inf"), float("-inf"), float("nan"), -1, 0, 8.9, 2**40, 2**70, -2**31, "8", None, True]
BAD_JSON = [DEEP, "[1, 2]", "5", '"text"', "{", "", "null", '{"a": NaN}', "[" * 40 + "]" * 40, "\ud800"]


NOTES: list = []   # what the current case's generator chose (printed with a finding)


def _pick(rng, seq):
    v = seq[int(rng.integers(len(seq)))]
    NOTES.append(repr(v)[:40])
    return v


def _flip(rng, data: bytes, k=None) -> bytes:
    b = bytearray(data)
    for _ in range(k or int(rng.integers(1, 4))):
        i = int(rng.integers(len(b)))
        b[i] ^= 1 << int(rng.integers(8))
    return bytes(b)


def _npy_bytes(shape, descr="<f4", payload=16, fortran=False):
    b = pyio.BytesIO()
    np.lib.format.write_array_header_1_0(b, {"descr": descr, "fortran_order": fortran, "shape": shape})
    return b.getvalue() + b"\0" * payload


def _array_mutation(rng, a):
    """(mutated array or raw .npy bytes, invalid?) of one array."""
    k = int(rng.integers(7))
    NOTES.append(f"mutation {k}")
    NOTES.append(f"array mutation {k}")
    if k == 0:
        return _npy_bytes((10**12,) + a.shape[1:], a.dtype.str), True
    if k == 1:
        t = np.dtype(_pick(rng, [np.float64, np.int32, np.int8, np.float16]))
        b = a.astype(t)
        same = t == a.dtype or (t.kind in "iu" and a.dtype.kind in "iu" and np.array_equal(a, b))
        return b, None if same else True    # integers of another width holding the same values: valid
    if k == 2:
        return a.reshape(-1), a.ndim != 1
    if k == 3:
        return a[: max(len(a) - 1, 0)], None
    if k == 4:
        b = a.copy()
        if b.dtype.kind == "f" and b.size:
            b.flat[int(rng.integers(b.size))] = _pick(rng, [np.nan, np.inf, -1.0])
            return b, None
        return b, None
    if k == 5:
        return np.zeros((0,) + a.shape[1:], a.dtype), True
    return _npy_bytes(a.shape, "|O"), True


# Cases: each builds its input in ``d`` and returns (callable, invalid?, outputs allowed) ------------

def case_exr(rng, d):
    from slfcl import io
    slfs = {"a": _seed_slf(rng, "a"), "b": _seed_slf(rng, "b", variance=bool(rng.integers(2)))}
    parts = [list(io._slf_to_part(k, s)) for k, s in slfs.items()]
    p = os.path.join(d, "s.exr")
    k = int(rng.integers(9))
    NOTES.append(f"mutation {k}")
    invalid = None
    if k == 0:      # a header attribute
        name, header, chans = _pick(rng, parts)
        key = _pick(rng, ["slfcl_m1", "slfcl_m2", "slfcl_channels", "slfcl_n", "slfcl_atlas_rows",
                          "slfcl_atlas_cols", "slfcl_name", "slfcl_mapping", "slfcl_meta"])
        v = _pick(rng, BAD_NUMBERS + BAD_JSON)
        if v is None:
            header.pop(key)
        else:
            header[key] = v
        invalid = True
        if key in ("slfcl_name",) and isinstance(v, str):
            invalid = None
        if v is None and key in ("slfcl_name", "slfcl_mapping", "slfcl_meta"):
            invalid = None       # optional: the part's name, "concentric" and {} when absent
    elif k == 1:    # the mask
        name, header, chans = _pick(rng, parts)
        a = chans["A"].copy()
        a[chans["texel"] > 0] = _pick(rng, [np.nan, 0.5, 2.0, -1.0, np.inf])
        chans["A"] = a
        invalid = True
    elif k == 2:    # the texel channel
        name, header, chans = _pick(rng, parts)
        t = chans["texel"].copy()
        nz = np.flatnonzero(t.ravel())
        t.flat[nz[: len(nz) // 2]] = t.flat[nz[-1]]
        chans["texel"] = t
        invalid = True
    elif k == 3:    # a channel dropped or of another type
        name, header, chans = _pick(rng, parts)
        key = _pick(rng, sorted(chans))
        if rng.integers(2):
            chans.pop(key)
        else:
            chans[key] = chans[key].astype(np.float16 if chans[key].dtype == np.float32 else np.float32)
        invalid = True
    elif k == 4:    # NaN radiance in a valid texel
        name, header, chans = _pick(rng, parts)
        r = chans["R"].copy()
        r[chans["A"] > 0] = np.nan
        chans["R"] = r
        invalid = True
    io._write_exr_parts(p, [tuple(x) for x in parts])
    data = open(p, "rb").read()
    if k == 5:
        data = data[: int(rng.integers(1, len(data)))]
        invalid = True
    elif k == 6:
        data = _flip(rng, data)
    elif k == 7:    # the data window
        key = b"dataWindow\x00box2i\x00\x10\x00\x00\x00"
        at = data.index(key) + len(key)
        b = bytearray(data)
        b[at + 8:at + 16] = np.array(rng.integers(10**5, 2**31 - 1, 2), "<i4").tobytes()
        data = bytes(b)
        invalid = True
    elif k == 8:    # duplicate part names
        key = b"name\x00string\x00\x01\x00\x00\x00b"
        at = [i for i in range(len(data)) if data.startswith(key, i) and data[i - 6:i] != b"slfcl_"]
        if at:
            data = data[:at[0] + len(key) - 1] + b"a" + data[at[0] + len(key):]
            invalid = True
    open(p, "wb").write(data)
    which = int(rng.integers(3))
    if which == 0:
        return lambda: io.load_slfs(p), invalid, ()
    if which == 1:
        return lambda: io.load_gbuffer(p), True, ()
    return lambda: io.load_frame(p), None, ()


def case_npz(rng, d):
    from slfcl import io
    slfs = {"a": _seed_slf(rng, "a"), "b": _seed_slf(rng, "b", variance=False)}
    p = os.path.join(d, "s.npz")
    io.save_slfs(p, slfs)
    members = dict(np.load(p))
    raw = {}
    k = int(rng.integers(7))
    NOTES.append(f"mutation {k}")
    invalid = None
    if k == 0:     # info JSON
        i = int(rng.integers(2))
        info = json.loads(str(members[f"{i}_info"]))
        field = _pick(rng, ["atlas_shape", "mapping", "name", "meta", None])
        bad = _pick(rng, [5, [float("inf"), 4], [3.5, 4], [0, 4], [-3, 4], "x", [1, 2], None, {"a": 1}, [[3, 4]],
                          True, 2**70])
        if field is None:
            text = _pick(rng, BAD_JSON + ["[1, 2]", "7"])
        else:
            info[field] = bad
            text = json.dumps(info)
            if field == "meta" and isinstance(bad, dict):
                text = None
            if field == "name" and isinstance(bad, str):
                text = None
        if text is not None:
            members[f"{i}_info"] = np.array(text)
            invalid = True
    elif k == 1:   # names
        members["names"] = _pick(rng, [np.array(["a", "a"]), np.array([["a", "b"]]), np.array([1, 2]),
                                      np.array(["a"]), np.array(["a", "b", "c"]), np.array([], dtype="U1"),
                                      np.array("a")])
        invalid = True
    elif k == 2:   # an array member
        key = _pick(rng, [m for m in members if m != "names" and not m.endswith("_info")])
        v, invalid = _array_mutation(rng, members[key])
        if isinstance(v, bytes):
            raw[key] = v
            members.pop(key)
        else:
            members[key] = v
    elif k == 3:   # duplicate texels
        t = members["0_texels"].copy()
        t[3] = t[0]
        members["0_texels"] = t
        invalid = True
    elif k == 4:   # a member dropped
        members.pop(_pick(rng, sorted(members)))
        invalid = None
    with zipfile.ZipFile(p, "w", zipfile.ZIP_DEFLATED) as z:
        for key, v in members.items():
            b = pyio.BytesIO()
            np.save(b, v, allow_pickle=False)
            z.writestr(key + ".npy", b.getvalue())
        for key, v in raw.items():
            z.writestr(key + ".npy", v)
    data = open(p, "rb").read()
    if k == 5:
        data = _flip(rng, data)
    elif k == 6:
        data = data[: int(rng.integers(1, len(data)))]
        invalid = True
    open(p, "wb").write(data)
    return lambda: io.load_slfs(p), invalid, ()


def case_npy(rng, d):
    from slfcl import io
    s = _seed_slf(rng)
    p = os.path.join(d, "s.npy")
    k = int(rng.integers(4))
    NOTES.append(f"mutation {k}")
    invalid = None
    if k == 0:
        v, invalid = _array_mutation(rng, s.radiance)
        data = v if isinstance(v, bytes) else None
        if data is None:
            with open(p, "wb") as f:
                np.save(f, v)
            data = open(p, "rb").read()
    else:
        with open(p, "wb") as f:
            np.save(f, s.radiance)
        data = open(p, "rb").read()
        if k == 1:
            data = data[: int(rng.integers(1, len(data)))]
            invalid = True
        elif k == 2:
            data = _flip(rng, data[:128]) + data[128:]
        else:
            data = _npy_bytes((int(rng.integers(1, 2**40)), 4, 4, 3))
            invalid = True
    open(p, "wb").write(data)
    return lambda: io.load_slfs(p), invalid, ()


def case_chunked(rng, d):
    from slfcl.chunked import ChunkedSLF, unique_texels, write_chunked
    s = _seed_slf(rng, variance=bool(rng.integers(2)))
    c = os.path.join(d, "c.slfd")
    write_chunked(c, s)
    k = int(rng.integers(7))
    NOTES.append(f"mutation {k}")
    invalid = None
    info = os.path.join(c, "info.json")
    if k == 0:
        text = _pick(rng, BAD_JSON)
        open(info, "w", errors="surrogatepass").write(text)
        invalid = True
    elif k == 1:
        j = json.load(open(info))
        field = _pick(rng, ["atlas_shape", "mapping", "name", "format", "version"])
        j[field] = _pick(rng, [5, [float("inf"), 4], [3.5, 4], [0, 4], "x", [1, 2], None, {"a": 1}, True, [1, 1]])
        open(info, "w").write(json.dumps(j))
        invalid = not (field == "name" and isinstance(j[field], str))
    elif k == 2:
        os.remove(info)
        if rng.integers(2):
            os.symlink("/dev/zero", info)
        else:
            os.mkfifo(info)
        invalid = True
    elif k == 3:
        name = _pick(rng, ["radiance.npy", "mask.npy", "texels.npy"] + (["variance.npy"] if s.variance is not None else []))
        f = os.path.join(c, name)
        a = np.load(f)
        v, invalid = _array_mutation(rng, a)
        if isinstance(v, bytes):
            open(f, "wb").write(v)
        else:
            np.save(f, v)
    elif k == 4:
        f = os.path.join(c, _pick(rng, ["radiance.npy", "mask.npy", "texels.npy"]))
        data = open(f, "rb").read()
        open(f, "wb").write(data[: int(rng.integers(1, len(data)))])
        invalid = True
    elif k == 5:
        f = os.path.join(c, "texels.npy")
        t = np.load(f)
        t[3] = t[0]
        np.save(f, t)
        invalid = True
    else:
        f = os.path.join(c, _pick(rng, ["radiance.npy", "mask.npy", "texels.npy"]))
        data = open(f, "rb").read()
        open(f, "wb").write(_flip(rng, data[:128]) + data[128:])
    def read():   # every read a chunked SLF serves, and its texels' uniqueness (as the encoder checks)
        src = ChunkedSLF(c)
        src.read(0, src.n_texels), src.read_variance(0, src.n_texels)
        mask = src.mask()
        unique_texels(src, src.texels()[mask], np.flatnonzero(mask))
    return read, invalid, ()


def case_gbuffer(rng, d):
    from slfcl import io
    gb = _gbuffer(rng)
    p = os.path.join(d, "g.exr")
    io.save_gbuffer(p, gb)
    (name, header, chans), = io._read_exr_parts(p)
    header = {k: v for k, v in header.items() if k.startswith("slfcl")}
    k = int(rng.integers(6))
    NOTES.append(f"mutation {k}")
    invalid = None
    if k == 0:
        header["slfcl_objects"] = _pick(rng, BAD_JSON + ['"ab"', '{"a": 0}', '[["a"]]', '["a", "a"]', '[1, 2]',
                                                        '["a", ""]'])
        invalid = True
    elif k == 1:
        scale = _pick(rng, [1e38, 1e-30, 2.0, 0.0, np.nan, np.inf])
        fg = chans["object_index"] >= 0
        for key in ("view.x", "view.y", "view.z"):
            v = chans[key].copy()
            v[fg] *= scale
            chans[key] = v
        invalid = True
    elif k == 2:
        o = chans["object_index"].copy()
        o.flat[int(rng.integers(o.size))] = _pick(rng, [2.0, 7.0, -2.0, 0.5, np.nan, 1e30])
        chans["object_index"] = o
        invalid = True
    elif k == 3:
        chans.pop(_pick(rng, sorted(chans)))
        invalid = True
    elif k == 4:
        header["slfcl_camera"] = _pick(rng, BAD_JSON + ["[1]", "3"])
        invalid = True
    io._write_exr_parts(p, [(name, header, chans)])
    if k == 5:
        data = open(p, "rb").read()
        open(p, "wb").write(data[: int(rng.integers(1, len(data)))])
        invalid = True
    return lambda: io.load_gbuffer(p), invalid, ()


def case_frame(rng, d):
    from slfcl import io
    p = os.path.join(d, "f.exr")
    io.save_frame(p, rng.random((6, 5, 3)).astype(np.float32))
    os.remove(os.path.join(d, "f.png"))
    data = open(p, "rb").read()
    k = int(rng.integers(3))
    NOTES.append(f"mutation {k}")
    if k == 0:
        data, invalid = data[: int(rng.integers(1, len(data)))], True
    elif k == 1:
        data, invalid = _flip(rng, data), None
    else:
        key = b"dataWindow\x00box2i\x00\x10\x00\x00\x00"
        at = data.index(key) + len(key)
        b = bytearray(data)
        b[at + 8:at + 16] = np.array(rng.integers(10**5, 2**31 - 1, 2), "<i4").tobytes()
        data, invalid = bytes(b), True
    open(p, "wb").write(data)
    return lambda: io.load_frame(p), invalid, ()


_ENCODED = {}


def _encoded(d):
    """A valid .slfc of objects 'a' and 'b' (made once per child) and its G-buffer."""
    if "slfc" not in _ENCODED:
        from slfcl import io
        from slfcl.cli import main
        rng = np.random.default_rng(1)
        home = tempfile.mkdtemp(prefix="slfcl-fuzz-seed-")
        io.save_slfs(os.path.join(home, "s.npz"), {"a": _seed_slf(rng, "a"), "b": _seed_slf(rng, "b")})
        with contextlib.redirect_stdout(pyio.StringIO()):
            assert main(["encode", os.path.join(home, "s.npz"), "-o", os.path.join(home, "s.slfc")] + FAST) == 0
        io.save_gbuffer(os.path.join(home, "g.exr"), _gbuffer(rng))
        _ENCODED.update(slfc=os.path.join(home, "s.slfc"), npz=os.path.join(home, "s.npz"),
                        gbuffer=os.path.join(home, "g.exr"), home=home)
    return _ENCODED


def case_cli(rng, d):
    """A command line with one argument out of range or a bad output path: always invalid."""
    e = _encoded(d)
    out = os.path.join(d, "out")
    os.mkdir(out)
    bad_out = _pick(rng, [os.path.join(out, "missing", "x"), os.path.join(out, "x.wrong"), out])
    k = int(rng.integers(8))
    NOTES.append(f"mutation {k}")
    if k == 0:
        opt = _pick(rng, [["--max-iter", "1000000000"], ["--max-iter", "-1"], ["--tolerance", "nan"],
                          ["--clusters", "0"], ["--workers", "0"], ["--chunk-texels", "0"], ["--tolerance", "-1"],
                          ["--noise-kappa", "inf"], ["--prune", "maybe"], ["--gamma", "0"]])
        argv = ["encode", e["npz"], "-o", os.path.join(out, "x.slfc")] + FAST + opt
    elif k == 1:
        argv = ["encode", e["npz"], "-o", bad_out.replace("x.wrong", "x.exr") + ("" if bad_out == out else ".slfc"
                                                                                  if "missing" in bad_out else "")] + FAST
    elif k == 2:
        opt = _pick(rng, [["--exposure", "nan"], ["--exposure", "-2"], ["--exposure", "0"], ["--exposure", "inf"],
                          ["--lod", "0"], ["--lod", "-3"], ["--orbit", "0"]])
        argv = ["render", e["slfc"], "--gbuffer", e["gbuffer"], "-o", os.path.join(out, "f.exr")] + opt
    elif k == 3:
        argv = ["render", e["slfc"], "--gbuffer", e["gbuffer"], "-o", bad_out]
    elif k == 4:
        argv = ["decode", e["slfc"], "-o", bad_out]
    elif k == 5:
        argv = ["report", os.path.join(d, "missing.npz"), "-o", os.path.join(out, "rep"), "--codecs", "eob"]
    elif k == 6:
        opt = _pick(rng, [["--size", "100000x100000"], ["--size", "0x5"], ["--orbit", "0"], ["--texels", "0"],
                          ["--reference-spp", "-1"], ["--size", "axb"]])
        argv = ["gbuffer", "builtin:spheres", "-o", os.path.join(out, "g.exr")] + opt
    else:
        opt = _pick(rng, [["--angular", "300x300"], ["--angular", "0x8"], ["--spp", "0"], ["--texels", "1000000"],
                          ["--angular", "16"], ["--workers", "0"]])
        argv = ["capture", "builtin:spheres", "-o", os.path.join(out, "c.exr")] + opt
    return ("cli", [str(a) for a in argv]), True, ()


CASES = {"exr": case_exr, "npz": case_npz, "npy": case_npy, "chunked": case_chunked, "gbuffer": case_gbuffer,
         "frame": case_frame, "cli": case_cli}


def _run_cli(argv):
    from slfcl.cli import main
    err = pyio.StringIO()
    with contextlib.redirect_stdout(pyio.StringIO()), contextlib.redirect_stderr(err):
        try:
            rc = main(argv)
        except SystemExit as e:
            rc = e.code
    return rc, err.getvalue()


def run_case(seed, index, timeout):
    """(kind, outcome, detail) of case ``index``."""
    rng = np.random.default_rng([seed, index])
    kind = KINDS[index % len(KINDS)]
    d = tempfile.mkdtemp(prefix="slfcl-fuzz-")
    NOTES.clear()
    try:
        try:
            what, invalid, _ = CASES[kind](rng, d)
        except Exception as e:   # the seed could not be mutated this way: not a finding
            return kind, "refused", f"(generator: {type(e).__name__}: {e})"
        before = set(_tree(d))
        signal.alarm(timeout)
        try:
            if isinstance(what, tuple):
                rc, err = _run_cli(what[1])
                lines = err.strip().splitlines()
                if rc == 2 and len(lines) == 1 and "Traceback" not in err:
                    outcome, detail = "refused", lines[0]
                elif rc == 0:
                    outcome, detail = ("silent" if invalid else "accepted"), " ".join(what[1])
                else:
                    outcome, detail = "traceback", f"exit {rc}: {err[-500:]} ({' '.join(what[1])})"
            else:
                what()
                outcome, detail = ("silent" if invalid else "accepted"), ""
        except Timeout:
            outcome, detail = "hang", ""
        except MemoryError as e:
            outcome, detail = "alloc", str(e)[:200]
        except (ValueError, TypeError) as e:
            outcome, detail = "refused", str(e)[:200]
        except RecursionError as e:
            outcome, detail = "traceback", f"RecursionError: {str(e)[:200]}"
        except Exception as e:
            outcome, detail = "traceback", f"{type(e).__name__}: {str(e)[:300]}"
        finally:
            signal.alarm(0)
        after = set(_tree(d))
        new = sorted(after - before)
        if new and (outcome != "accepted" or any(".tmp" in n for n in new)):
            outcome, detail = "left", f"{new[:3]} after {outcome}: {detail}"
        if outcome in BAD:
            detail = f"{detail} [{', '.join(NOTES)}]"
        return kind, outcome, detail
    finally:
        _rmtree(d)


def _tree(d):
    out = []
    for root, dirs, files in os.walk(d):
        out += [os.path.relpath(os.path.join(root, f), d) for f in files + dirs]
    return out


def _rmtree(d):
    for root, dirs, files in os.walk(d):
        for f in files:      # a FIFO or a link: remove it, never open it
            with contextlib.suppress(OSError):
                os.remove(os.path.join(root, f))
    shutil.rmtree(d, ignore_errors=True)


def child(seed, first, count, mem_mb, timeout):
    import resource
    resource.setrlimit(resource.RLIMIT_AS, (mem_mb << 20, mem_mb << 20))

    def alarm(*_):
        raise Timeout()
    signal.signal(signal.SIGALRM, alarm)
    import warnings
    warnings.simplefilter("ignore")      # a warning is not a finding; an exception is
    for i in range(first, first + count):
        print(json.dumps({"start": i}), flush=True)
        kind, outcome, detail = run_case(seed, i, timeout)
        print(json.dumps({"i": i, "kind": kind, "outcome": outcome, "detail": detail}), flush=True)
    for v in _ENCODED.values():
        if os.path.isdir(v):
            shutil.rmtree(v, ignore_errors=True)


def fuzz(cases, seed=0, jobs=2, per_child=200, mem_mb=3072, timeout=20, show=5, progress=True, every=0,
         on_partial=None) -> dict:
    """Run ``cases`` cases; -> {"counts": {kind: {outcome: n}}, "bad": [details], "total": {outcome: n}}.
    ``on_partial(summary)`` is called every ``every`` cases and, on KeyboardInterrupt (or SIGTERM),
    with what was done (the children are stopped)."""
    todo = [(a, min(cases, a + per_child)) for a in range(0, cases, per_child)]
    results, bad = {}, []
    running = []
    env = dict(os.environ, SLFCL_FUZZ_CHILD="1")
    t0 = time.time()
    shown_at = [-1]

    def start(a, b):
        # The child's lines go to files, not pipes: a full pipe would block it.
        out, err = tempfile.TemporaryFile("w+"), tempfile.TemporaryFile("w+")
        p = subprocess.Popen([sys.executable, os.path.abspath(__file__), "--child", str(seed), str(a), str(b - a),
                              str(mem_mb), str(timeout)], stdout=out, stderr=err, text=True, env=env)
        p.files = (out, err)
        running.append((p, a, b, time.time()))

    def collect(p, a, b):
        p.wait()
        out_f, err_f = p.files
        out_f.seek(0)
        err_f.seek(0)
        out, err = out_f.read(), err_f.read()[-2000:]
        out_f.close()
        err_f.close()
        last = None
        for line in out.splitlines():
            with contextlib.suppress(ValueError):
                r = json.loads(line)
                if "start" in r:
                    last = r["start"]
                else:
                    results[r["i"]] = r
                    last = None
        if last is not None and last not in results:   # died inside a case
            results[last] = {"i": last, "kind": KINDS[last % len(KINDS)], "outcome": "crash",
                             "detail": f"child exit {p.returncode}: {err[-300:]}"}
        done = [i for i in range(a, b) if i in results]
        rest = max(done) + 1 if done else a
        if rest < b and p.returncode != 0 and last is None and not done:
            # the child failed before its first case: count the whole range as crashed
            for i in range(a, b):
                results[i] = {"i": i, "kind": KINDS[i % len(KINDS)], "outcome": "crash",
                              "detail": f"child exit {p.returncode}: {err[-300:]}"}
            rest = b
        if rest < b:
            todo.insert(0, (rest, b))

    next_report = every
    try:
        _loop(todo, running, jobs, start, collect, results, timeout, progress, cases, t0, shown_at, every,
              on_partial, next_report)
    except KeyboardInterrupt:
        for p, *_ in running:
            p.kill()
            p.wait()
        if on_partial is None:
            raise
        print("\ninterrupted", file=sys.stderr)
    if progress:
        print(file=sys.stderr)
    return summary(results, t0)


def _loop(todo, running, jobs, start, collect, results, timeout, progress, cases, t0, shown_at, every, on_partial,
          next_report):
    while todo or running:
        while todo and len(running) < jobs:
            start(*todo.pop(0))
        for item in list(running):
            p, a, b, ts = item
            if p.poll() is not None:
                running.remove(item)
                collect(p, a, b)
            elif time.time() - ts > (timeout + 5) * (b - a) + 60:   # a hang the alarm did not stop
                p.kill()
                running.remove(item)
                collect(p, a, b)
        if progress and len(results) != shown_at[0]:
            shown_at[0] = len(results)
            print(f"\r{len(results)}/{cases} cases, {time.time() - t0:.0f} s", end="", file=sys.stderr, flush=True)
        if every and on_partial and len(results) >= next_report:
            next_report += every
            on_partial(summary(results, t0))
        time.sleep(0.05)


def summary(results, t0):
    counts = {k: dict.fromkeys(OUTCOMES, 0) for k in KINDS}
    bad = []
    for r in results.values():
        counts[r["kind"]][r["outcome"]] += 1
        if r["outcome"] in BAD:
            bad.append(r)
    total = {o: sum(c[o] for c in counts.values()) for o in OUTCOMES}
    return {"counts": counts, "total": total, "bad": sorted(bad, key=lambda r: r["i"]), "cases": len(results),
            "seconds": time.time() - t0}


def report(res, seed, mem_mb, timeout, show) -> str:
    lines = [f"{res['cases']} cases in {res['seconds']:.0f} s (seed {seed}, cap {mem_mb} MB, timeout {timeout} s)",
             f"{'kind':<9}" + "".join(f"{o:>10}" for o in OUTCOMES)]
    for k, c in res["counts"].items():
        lines.append(f"{k:<9}" + "".join(f"{c[o]:>10}" for o in OUTCOMES))
    lines.append(f"{'total':<9}" + "".join(f"{res['total'][o]:>10}" for o in OUTCOMES))
    for o in BAD:
        for r in [r for r in res["bad"] if r["outcome"] == o][:show]:
            lines.append(f"  {o} case {r['i']} ({r['kind']}): {r['detail']}")
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cases", type=int, default=2000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--per-child", type=int, default=200)
    ap.add_argument("--mem-mb", type=int, default=3072)
    ap.add_argument("--timeout", type=int, default=20)
    ap.add_argument("--show", type=int, default=5, help="findings printed per outcome")
    ap.add_argument("--every", type=int, default=1000, help="print the table so far every N cases")
    a = ap.parse_args(argv)
    def stop(*_):
        raise KeyboardInterrupt()
    signal.signal(signal.SIGTERM, stop)

    def partial(res):
        print(report(res, a.seed, a.mem_mb, a.timeout, a.show) + "\n", flush=True)
    res = fuzz(a.cases, a.seed, a.jobs, a.per_child, a.mem_mb, a.timeout, a.show, every=a.every, on_partial=partial)
    print(report(res, a.seed, a.mem_mb, a.timeout, a.show))
    return 1 if any(res["total"][o] for o in BAD) else 0


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "--child":
        child(*(int(v) for v in sys.argv[2:7]))
    else:
        sys.exit(main())
