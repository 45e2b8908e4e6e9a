"""Files: surface light fields (.exr, .npz, .npy), G-buffers (.exr) and frames (.exr + .png).

SLF as OpenEXR: one part per object, named by its key. Each texel's HRDF is an m1 x m2 tile at
its atlas position: pixel (row * m1 + i, col * m2 + j) holds direction cell (i, j) of texel
(row, col), so the part is an image of (rows * m1, cols * m2) pixels any EXR viewer shows.
Channels (all 32-bit, ZIP-compressed, exact for any float32 value):
  R, G, B (or Y for C = 1)  radiance;
  A                          the mask: 1 on valid texels, 0 elsewhere (so viewers show only charts);
  texel (UINT)               1 + the HRDF's index in the SLF, 0 where the atlas has no texel
                             (keeps the texel order, and texels the SLF holds but masks out);
  variance.R, variance.G, variance.B (or variance.Y), optional: the variance of each cell's
                             Monte-Carlo mean (``SurfaceLightField.variance``; a capture writes it),
                             at the same pixels as the radiance.
Header attributes: slfcl_version, slfcl_m1, slfcl_m2, slfcl_channels, slfcl_n, slfcl_mapping,
slfcl_name, slfcl_atlas_rows, slfcl_atlas_cols, slfcl_meta (JSON).

SLF as .npz (numpy, compressed): ``names`` (the object names in order) and per object i
``{i}_radiance`` (N, m1, m2, C) float32, ``{i}_texels`` (N, 2) int32, ``{i}_mask`` (N,) bool,
``{i}_info`` (JSON: atlas_shape, mapping, name, meta) and, optional, ``{i}_variance`` (radiance's
shape, float32). SLF as .npy: one object's radiance only. Files without variance load with
``variance = None``.

Every write goes to a temporary file in the target folder, then ``os.replace`` (atomic); on error
the temporary file is removed and the old file, if any, is untouched.
"""
from __future__ import annotations

import contextlib
import json
import os
import struct
import tempfile
import zlib
from pathlib import Path

import numpy as np

from .gbuffer import GBuffer
from .metrics import tonemap, to_uint8
from .slf import SurfaceLightField


# Atomic writes ------------------------------------------------------------------------------

@contextlib.contextmanager
def atomic_path(path):
    """Yield a temporary path beside ``path`` (same suffix); move it onto ``path`` on success."""
    path = Path(path)
    folder = path.parent if str(path.parent) else Path(".")
    if not folder.is_dir():
        raise ValueError(f"{path}: folder {folder} does not exist")
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp" + path.suffix, dir=folder)
    os.close(fd)
    try:
        yield tmp
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600; give the file normal permissions
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.remove(tmp)
        raise


def _exr():
    try:
        import OpenEXR
    except ImportError as e:  # pragma: no cover - OpenEXR is a hard dependency
        raise RuntimeError("reading/writing EXR needs the OpenEXR package: pip install OpenEXR") from e
    return OpenEXR


def _read_exr_parts(path):
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: no such file")
    OpenEXR = _exr()
    try:
        f = OpenEXR.File(str(path), separate_channels=True)
        return [(p.name(), dict(p.header), {k: c.pixels for k, c in p.channels.items()}) for p in f.parts]
    except Exception as e:  # OpenEXR raises RuntimeError/ValueError with its own text
        raise ValueError(f"{path}: not a readable OpenEXR file ({e})") from e


def _write_exr_parts(path, parts):
    """parts: list of (name, header dict, channels dict name -> 2-D array)."""
    OpenEXR = _exr()
    h = max(next(iter(c.values())).shape[0] for _, _, c in parts)
    w = max(next(iter(c.values())).shape[1] for _, _, c in parts)
    objs = []
    for name, header, chans in parts:
        hd = {"compression": OpenEXR.ZIP_COMPRESSION, "displayWindow": ((0, 0), (w - 1, h - 1))}
        hd.update(header)
        chans = {k: np.ascontiguousarray(v) for k, v in chans.items()}
        objs.append(OpenEXR.Part(hd, chans, name=name) if len(parts) > 1 or name else OpenEXR.Part(hd, chans))
    with atomic_path(path) as tmp:
        OpenEXR.File(objs).write(tmp)


def _attr(path, part, header, key, kind):
    if key not in header:
        raise ValueError(f"{path}: part {part!r} lacks header attribute {key!r} (not an slfcl file?)")
    v = header[key]
    try:
        return kind(v)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{path}: part {part!r} attribute {key!r} = {v!r} is not a valid {kind.__name__}") from e


# Surface light fields -----------------------------------------------------------------------

def _as_dict(slfs) -> dict:
    if isinstance(slfs, SurfaceLightField):
        return {slfs.name or "slf": slfs}
    if not isinstance(slfs, dict) or not slfs:
        raise ValueError("slfs must be a SurfaceLightField or a non-empty dict name -> SurfaceLightField")
    for k, v in slfs.items():
        if not isinstance(k, str) or not k:
            raise ValueError(f"object names must be non-empty strings, got {k!r}")
        if not isinstance(v, SurfaceLightField):
            raise ValueError(f"slfs[{k!r}] is a {type(v).__name__}, not a SurfaceLightField")
    return slfs


def _channel_names(c):
    return ("Y",) if c == 1 else ("R", "G", "B")


def _slf_to_part(name: str, s: SurfaceLightField):
    from ._version import __version__
    n, m1, m2, c = s.radiance.shape
    rows, cols = s.atlas_shape
    flat = s.texels[:, 0].astype(np.int64) * cols + s.texels[:, 1]
    uniq, first, counts = np.unique(flat, return_index=True, return_counts=True)
    if (counts > 1).any():
        dup = np.flatnonzero(flat == uniq[np.argmax(counts > 1)])
        raise ValueError(f"SLF {name!r}: texels {dup[0]} and {dup[1]} share atlas position "
                         f"{tuple(s.texels[dup[0]])}; an atlas image holds one HRDF per texel")
    if rows * m1 * cols * m2 > 2**31 - 1:
        raise ValueError(f"SLF {name!r}: atlas image of {rows * m1} x {cols * m2} pixels is too large for EXR")
    rad = np.zeros((rows, cols, m1, m2, c), np.float32)
    rad[s.texels[:, 0], s.texels[:, 1]] = s.radiance
    alpha = np.zeros((rows, cols), np.float32)
    alpha[s.texels[:, 0], s.texels[:, 1]] = s.mask
    index = np.zeros((rows, cols), np.uint32)
    index[s.texels[:, 0], s.texels[:, 1]] = np.arange(1, n + 1, dtype=np.uint32)
    img = rad.transpose(0, 2, 1, 3, 4).reshape(rows * m1, cols * m2, c)
    chans = {k: img[..., i] for i, k in enumerate(_channel_names(c))}
    chans["A"] = np.repeat(np.repeat(alpha, m1, 0), m2, 1)
    chans["texel"] = np.repeat(np.repeat(index, m1, 0), m2, 1)
    if s.variance is not None:
        var = np.zeros((rows, cols, m1, m2, c), np.float32)
        var[s.texels[:, 0], s.texels[:, 1]] = s.variance
        vimg = var.transpose(0, 2, 1, 3, 4).reshape(rows * m1, cols * m2, c)
        chans.update({"variance." + k: vimg[..., i] for i, k in enumerate(_channel_names(c))})
    try:
        meta = json.dumps(s.meta)
    except TypeError as e:
        raise ValueError(f"SLF {name!r}: meta must be JSON-serialisable ({e})") from e
    header = {"slfcl_version": __version__, "slfcl_m1": int(m1), "slfcl_m2": int(m2), "slfcl_channels": int(c),
              "slfcl_n": int(n), "slfcl_mapping": s.mapping, "slfcl_name": s.name,
              "slfcl_atlas_rows": int(rows), "slfcl_atlas_cols": int(cols), "slfcl_meta": meta}
    return name, header, chans


def _part_to_slf(path, part, header, chans) -> SurfaceLightField:
    m1 = _attr(path, part, header, "slfcl_m1", int)
    m2 = _attr(path, part, header, "slfcl_m2", int)
    c = _attr(path, part, header, "slfcl_channels", int)
    n = _attr(path, part, header, "slfcl_n", int)
    rows = _attr(path, part, header, "slfcl_atlas_rows", int)
    cols = _attr(path, part, header, "slfcl_atlas_cols", int)
    if min(m1, m2, n, rows, cols) < 1 or c not in (1, 3):
        raise ValueError(f"{path}: part {part!r} has impossible sizes m1={m1} m2={m2} C={c} N={n} atlas {rows}x{cols}")
    names = _channel_names(c) + ("A", "texel")
    for k in names:
        if k not in chans:
            raise ValueError(f"{path}: part {part!r} lacks channel {k!r} (has {sorted(chans)})")
        if chans[k].shape != (rows * m1, cols * m2):
            raise ValueError(f"{path}: part {part!r} channel {k!r} is {chans[k].shape}, "
                             f"expected {(rows * m1, cols * m2)} for a {rows}x{cols} atlas of {m1}x{m2} tiles")
    if chans["texel"].dtype != np.uint32 or any(chans[k].dtype != np.float32 for k in names[:-1]):
        raise ValueError(f"{path}: part {part!r} channels must be FLOAT (radiance, A) and UINT (texel)")
    index = chans["texel"][::m1, ::m2].astype(np.int64) - 1
    present = index >= 0
    rr, cc = np.nonzero(present)
    idx = index[rr, cc]
    if len(idx) != n or not np.array_equal(np.sort(idx), np.arange(n)):
        raise ValueError(f"{path}: part {part!r} texel channel does not hold each of the {n} HRDF indices once")
    texels = np.zeros((n, 2), np.int32)
    texels[idx, 0], texels[idx, 1] = rr, cc
    img = np.stack([chans[k] for k in _channel_names(c)], axis=-1)
    tiles = img.reshape(rows, m1, cols, m2, c).transpose(0, 2, 1, 3, 4)
    radiance = np.ascontiguousarray(tiles[texels[:, 0], texels[:, 1]])
    mask = chans["A"][::m1, ::m2][texels[:, 0], texels[:, 1]] > 0.5
    vnames = ["variance." + k for k in _channel_names(c)]
    variance = None
    if any(k in chans for k in vnames):
        for k in vnames:
            if k not in chans or chans[k].shape != (rows * m1, cols * m2) or chans[k].dtype != np.float32:
                raise ValueError(f"{path}: part {part!r} variance channel {k!r} is missing or not FLOAT of "
                                 f"{(rows * m1, cols * m2)} (has {sorted(chans)})")
        vimg = np.stack([chans[k] for k in vnames], axis=-1).reshape(rows, m1, cols, m2, c).transpose(0, 2, 1, 3, 4)
        variance = np.ascontiguousarray(vimg[texels[:, 0], texels[:, 1]])
    try:
        meta = json.loads(header.get("slfcl_meta", "{}"))
    except (TypeError, ValueError) as e:
        raise ValueError(f"{path}: part {part!r} attribute slfcl_meta is not JSON ({e})") from e
    try:
        return SurfaceLightField(radiance, texels, (rows, cols), mask, str(header.get("slfcl_mapping", "concentric")),
                                 str(header.get("slfcl_name", part)), meta, variance)
    except ValueError as e:
        raise ValueError(f"{path}: part {part!r}: {e}") from e


def save_slfs(path, slfs) -> None:
    """Write SLFs (a dict name -> SurfaceLightField, or one SLF) to .exr, .npz or .npy (one, radiance only)."""
    path = Path(path)
    slfs = _as_dict(slfs)
    ext = path.suffix.lower()
    if ext == ".exr":
        _write_exr_parts(path, [_slf_to_part(k, s) for k, s in slfs.items()])
    elif ext == ".npz":
        arrays = {"names": np.array(list(slfs), dtype=np.str_)}
        for i, (k, s) in enumerate(slfs.items()):
            arrays[f"{i}_radiance"] = s.radiance
            arrays[f"{i}_texels"] = s.texels
            arrays[f"{i}_mask"] = s.mask
            if s.variance is not None:
                arrays[f"{i}_variance"] = s.variance
            try:
                info = json.dumps({"atlas_shape": list(s.atlas_shape), "mapping": s.mapping,
                                   "name": s.name, "meta": s.meta})
            except TypeError as e:
                raise ValueError(f"SLF {k!r}: meta must be JSON-serialisable ({e})") from e
            arrays[f"{i}_info"] = np.array(info)
        with atomic_path(path) as tmp, open(tmp, "wb") as f:
            np.savez_compressed(f, **arrays)
    elif ext == ".npy":
        if len(slfs) != 1:
            raise ValueError(f"{path}: a .npy file holds one SLF's radiance; got {len(slfs)} objects (use .exr or .npz)")
        (s,) = slfs.values()
        with atomic_path(path) as tmp, open(tmp, "wb") as f:
            np.save(f, s.radiance, allow_pickle=False)
    else:
        raise ValueError(f"{path}: unknown SLF file type {path.suffix!r} (use .exr, .npz or .npy)")


def load_slfs(path) -> dict:
    """Read SLFs written by :func:`save_slfs`: dict name -> SurfaceLightField, in file order."""
    path = Path(path)
    ext = path.suffix.lower()
    if ext not in (".exr", ".npz", ".npy"):
        raise ValueError(f"{path}: unknown SLF file type {path.suffix!r} (use .exr, .npz or .npy)")
    if not path.is_file():
        raise ValueError(f"{path}: no such file")
    if ext == ".exr":
        out = {}
        for name, header, chans in _read_exr_parts(path):
            out[name or "slf"] = _part_to_slf(path, name, header, chans)
        return out
    try:
        data = np.load(path, allow_pickle=False)
    except Exception as e:
        raise ValueError(f"{path}: not a readable {ext} file ({e})") from e
    if ext == ".npy":
        if not isinstance(data, np.ndarray):
            raise ValueError(f"{path}: expected one array")
        return {path.stem: SurfaceLightField(np.asarray(data), name=path.stem)}
    with data:
        if "names" not in data.files:
            raise ValueError(f"{path}: no 'names' array (not an slfcl .npz file)")
        out = {}
        for i, k in enumerate(data["names"].tolist()):
            try:
                info = json.loads(str(data[f"{i}_info"]))
                var = data[f"{i}_variance"] if f"{i}_variance" in data.files else None
                out[k] = SurfaceLightField(data[f"{i}_radiance"], data[f"{i}_texels"], tuple(info["atlas_shape"]),
                                           data[f"{i}_mask"], info["mapping"], info["name"], info["meta"], var)
            except KeyError as e:
                raise ValueError(f"{path}: object {i} ({k!r}) lacks {e}") from e
            except ValueError as e:
                raise ValueError(f"{path}: object {i} ({k!r}): {e}") from e
        return out


# G-buffers ----------------------------------------------------------------------------------

_GB_CHANNELS = ("object_index", "u", "v", "view.x", "view.y", "view.z")


def save_gbuffer(path, gb: GBuffer) -> None:
    """EXR with FLOAT channels object_index (-1 background; exact as float), u, v, view.x/y/z;
    the object names (JSON list) in attribute slfcl_objects, the camera in slfcl_camera."""
    from ._version import __version__
    path = Path(path)
    if path.suffix.lower() != ".exr":
        raise ValueError(f"{path}: a G-buffer is written as .exr")
    if not isinstance(gb, GBuffer):
        raise ValueError(f"expected a GBuffer, got {type(gb).__name__}")
    planes = [gb.object_index.astype(np.float32), gb.uv[..., 0], gb.uv[..., 1],
              gb.view_dir[..., 0], gb.view_dir[..., 1], gb.view_dir[..., 2]]
    header = {"slfcl_version": __version__, "slfcl_kind": "gbuffer", "slfcl_objects": json.dumps(gb.objects),
              "slfcl_camera": json.dumps(gb.camera)}
    _write_exr_parts(path, [("", header, dict(zip(_GB_CHANNELS, planes)))])


def load_gbuffer(path) -> GBuffer:
    path = Path(path)
    parts = _read_exr_parts(path)
    name, header, chans = parts[0]
    missing = [k for k in _GB_CHANNELS if k not in chans]
    if missing:
        raise ValueError(f"{path}: not a G-buffer, channels {missing} missing (has {sorted(chans)})")
    try:
        objects = json.loads(header["slfcl_objects"])
        camera = json.loads(header.get("slfcl_camera", "{}"))
    except (KeyError, TypeError, ValueError) as e:
        raise ValueError(f"{path}: G-buffer header lacks a valid slfcl_objects list ({e})") from e
    c = {k: np.asarray(chans[k], np.float32) for k in _GB_CHANNELS}
    try:
        return GBuffer(c["object_index"], np.stack([c["u"], c["v"]], -1),
                       np.stack([c["view.x"], c["view.y"], c["view.z"]], -1), objects, camera)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{path}: invalid G-buffer: {e}") from e


# Frames -------------------------------------------------------------------------------------

def _png_bytes(img: np.ndarray) -> bytes:
    """Minimal PNG (8-bit RGB, no filtering) for an (H, W, 3) uint8 image."""
    h, w, _ = img.shape
    raw = b"".join(b"\x00" + img[y].tobytes() for y in range(h))

    def chunk(tag, data):
        return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(tag + data) & 0xFFFFFFFF)

    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0))
            + chunk(b"IDAT", zlib.compress(raw, 6)) + chunk(b"IEND", b""))


def _check_rgb(rgb, what="frame"):
    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.shape[0] < 1 or rgb.shape[1] < 1:
        raise ValueError(f"{what} must have shape (H, W, 3), got {rgb.shape}")
    return rgb.astype(np.float32, copy=False)


def save_png(path, img01) -> Path:
    """Write an (H, W, 3) image with values in [0, 1] (e.g. tone-mapped) as an 8-bit PNG, atomically."""
    path = Path(path)
    data = _png_bytes(to_uint8(_check_rgb(img01, "image")))
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        f.write(data)
    return path


def save_frame(path, rgb, exposure: float = 1.0) -> Path:
    """Write an (H, W, 3) linear frame as EXR at ``path`` and its tone-mapped PNG beside it
    (slfcl.metrics.tonemap: sRGB of clip(exposure * rgb, 0, 1)). Returns the PNG path."""
    path = Path(path)
    if path.suffix.lower() != ".exr":
        raise ValueError(f"{path}: a frame is written as .exr (the .png is written beside it)")
    rgb = _check_rgb(rgb)
    png = path.with_suffix(".png")
    data = _png_bytes(to_uint8(tonemap(np.nan_to_num(rgb, nan=0.0), exposure)))
    _write_exr_parts(path, [("", {"slfcl_kind": "frame"}, {"R": rgb[..., 0], "G": rgb[..., 1], "B": rgb[..., 2]})])
    with atomic_path(png) as tmp, open(tmp, "wb") as f:
        f.write(data)
    return png


def load_frame(path) -> np.ndarray:
    """(H, W, 3) float32 from an RGB EXR."""
    path = Path(path)
    name, header, chans = _read_exr_parts(path)[0]
    if not all(k in chans for k in "RGB"):
        raise ValueError(f"{path}: not an RGB frame (channels {sorted(chans)})")
    return np.stack([np.asarray(chans[k], np.float32) for k in "RGB"], axis=-1)
