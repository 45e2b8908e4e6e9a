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
the temporary file is removed and the old file, if any, is untouched. Every read goes through
:mod:`slfcl.inputs`: whatever a file holds, the answer is its content or a FormatError (a
ValueError) naming the file, the field and the value, decided before anything large is allocated.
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

from . import inputs
from .container import FormatError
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


def _read_exr_parts(path, what="EXR file"):
    return inputs.read_exr(path, what)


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


def _attr(path, part, header, key, kind, lo=None, hi=None):
    if key not in header:
        raise FormatError(f"{path}: part {part!r} lacks header attribute {key!r} (not an slfcl file?)")
    where = f"{path}: part {part!r} attribute {key!r}"
    if kind is int:
        return inputs.check_int(header[key], where, lo, hi)
    return inputs.check_str(header[key], where)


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
    m1 = _attr(path, part, header, "slfcl_m1", int, 1, 65536)
    m2 = _attr(path, part, header, "slfcl_m2", int, 1, 65536)
    c = _attr(path, part, header, "slfcl_channels", int, 1, 3)
    n = _attr(path, part, header, "slfcl_n", int, 1)
    rows = _attr(path, part, header, "slfcl_atlas_rows", int, 1)
    cols = _attr(path, part, header, "slfcl_atlas_cols", int, 1)
    if c not in (1, 3) or m1 * m2 > 65536 or n > rows * cols:
        raise FormatError(f"{path}: part {part!r} has impossible sizes m1={m1} m2={m2} C={c} N={n} atlas {rows}x{cols}")
    names = _channel_names(c) + ("A", "texel")
    for k in names:
        if k not in chans:
            raise FormatError(f"{path}: part {part!r} lacks channel {k!r} (has {sorted(chans)})")
        if chans[k].shape != (rows * m1, cols * m2):
            raise FormatError(f"{path}: part {part!r} channel {k!r} is {chans[k].shape}, "
                             f"expected {(rows * m1, cols * m2)} for a {rows}x{cols} atlas of {m1}x{m2} tiles")
    if chans["texel"].dtype != np.uint32 or any(chans[k].dtype != np.float32 for k in names[:-1]):
        raise FormatError(f"{path}: part {part!r} channels must be FLOAT (radiance, A) and UINT (texel)")
    index = chans["texel"][::m1, ::m2].astype(np.int64) - 1
    present = index >= 0
    rr, cc = np.nonzero(present)
    idx = index[rr, cc]
    if len(idx) != n or not np.array_equal(np.sort(idx), np.arange(n)):
        raise FormatError(f"{path}: part {part!r} texel channel does not hold each of the {n} HRDF indices once")
    texels = np.zeros((n, 2), np.int32)
    texels[idx, 0], texels[idx, 1] = rr, cc
    img = np.stack([chans[k] for k in _channel_names(c)], axis=-1)
    tiles = img.reshape(rows, m1, cols, m2, c).transpose(0, 2, 1, 3, 4)
    radiance = np.ascontiguousarray(tiles[texels[:, 0], texels[:, 1]])
    alpha = chans["A"][::m1, ::m2][texels[:, 0], texels[:, 1]]
    bad = (alpha != 0) & (alpha != 1)
    if bad.any():
        i = int(np.argmax(bad))
        raise FormatError(f"{path}: part {part!r} channel 'A' (the mask) is {alpha[i]!r} at texel {i} "
                          f"(atlas row/col {tuple(texels[i])}); a mask value is 0 or 1")
    mask = alpha == 1
    vnames = ["variance." + k for k in _channel_names(c)]
    variance = None
    if any(k in chans for k in vnames):
        for k in vnames:
            if k not in chans or chans[k].shape != (rows * m1, cols * m2) or chans[k].dtype != np.float32:
                raise FormatError(f"{path}: part {part!r} variance channel {k!r} is missing or not FLOAT of "
                                 f"{(rows * m1, cols * m2)} (has {sorted(chans)})")
        vimg = np.stack([chans[k] for k in vnames], axis=-1).reshape(rows, m1, cols, m2, c).transpose(0, 2, 1, 3, 4)
        variance = np.ascontiguousarray(vimg[texels[:, 0], texels[:, 1]])
    where = f"{path}: part {part!r} attribute 'slfcl_meta'"
    meta = inputs.check_dict(inputs.parse_json(inputs.check_str(header.get("slfcl_meta", "{}"), where), where), where)
    mapping = inputs.check_str(header.get("slfcl_mapping", "concentric"), f"{path}: part {part!r} attribute 'slfcl_mapping'")
    name = inputs.check_str(header.get("slfcl_name", part), f"{path}: part {part!r} attribute 'slfcl_name'")
    try:
        return SurfaceLightField(radiance, texels, (rows, cols), mask, mapping, name, meta, variance)
    except (TypeError, ValueError) as e:
        raise FormatError(f"{path}: part {part!r}: {e}") from None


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


def _unique_texels(path, where, texels, atlas_shape):
    """FormatError naming the first two texels that share an atlas position."""
    flat = texels[:, 0].astype(np.int64) * int(atlas_shape[1]) + texels[:, 1]
    order = np.argsort(flat, kind="stable")
    same = np.flatnonzero(flat[order][1:] == flat[order][:-1])
    if same.size:
        i, j = sorted((int(order[same[0]]), int(order[same[0] + 1])))
        raise FormatError(f"{path}: {where}: texels {i} and {j} share atlas position {tuple(int(v) for v in texels[i])}")


def _npz_object(path, z, i, name):
    where = f"{path}: member '{i}_info'"
    info = z.array(f"{i}_info")
    if info.shape != () or info.dtype.kind != "U":
        raise FormatError(f"{where} is {info.dtype} {info.shape}, not a JSON string")
    info = inputs.check_dict(inputs.parse_json(str(info), where), where)
    for key in ("atlas_shape", "mapping", "name", "meta"):
        if key not in info:
            raise FormatError(f"{where} lacks {key!r}")
    atlas = info["atlas_shape"]
    if not isinstance(atlas, list) or len(atlas) != 2:
        raise FormatError(f"{where} atlas_shape = {atlas!r} is not [rows, cols]")
    atlas = tuple(inputs.check_int(v, f"{where} atlas_shape[{k}]", 1, 2**31 - 1) for k, v in enumerate(atlas))
    mapping = inputs.check_str(info["mapping"], f"{where} mapping")
    oname = inputs.check_str(info["name"], f"{where} name")
    meta = inputs.check_dict(info["meta"], f"{where} meta")
    for key in ("radiance", "texels", "mask"):
        if f"{i}_{key}" not in z:
            raise FormatError(f"{path}: object {i} ({name!r}) lacks member '{i}_{key}'")
    var = z.array(f"{i}_variance") if f"{i}_variance" in z else None
    try:
        slf = SurfaceLightField(z.array(f"{i}_radiance"), z.array(f"{i}_texels"), atlas, z.array(f"{i}_mask"),
                                mapping, oname, meta, var)
    except (TypeError, ValueError) as e:
        raise FormatError(f"{path}: object {i} ({name!r}): {e}") from None
    _unique_texels(path, f"object {i} ({name!r})", slf.texels, slf.atlas_shape)
    return slf


def load_slfs(path) -> dict:
    """Read SLFs written by :func:`save_slfs`: dict name -> SurfaceLightField, in file order.
    Any file that is not a valid SLF file raises FormatError (a ValueError) naming the file and
    what in it is wrong (:mod:`slfcl.inputs`)."""
    path = Path(path)
    ext = path.suffix.lower()
    if ext not in (".exr", ".npz", ".npy"):
        raise ValueError(f"{path}: unknown SLF file type {path.suffix!r} (use .exr, .npz or .npy)")
    inputs.regular_file(path, "SLF file")
    if ext == ".exr":
        out = {}
        for name, header, chans in _read_exr_parts(path, "SLF file"):
            key = name or "slf"
            if key in out:
                raise FormatError(f"{path}: object {key!r} appears twice")
            out[key] = _part_to_slf(path, name, header, chans)
        return out
    if ext == ".npy":
        data = inputs.load_npy(path, "SLF file")
        try:
            return {path.stem: SurfaceLightField(data, name=path.stem)}
        except (TypeError, ValueError) as e:
            raise FormatError(f"{path}: {e}") from None
    with inputs.Npz(path) as z:
        if "names" not in z:
            raise FormatError(f"{path}: no 'names' array (not an slfcl .npz file)")
        names = z.array("names")
        if names.ndim != 1 or names.dtype.kind != "U" or names.size == 0:
            raise FormatError(f"{path}: member 'names' is {names.dtype} {names.shape}, not a list of object names")
        names = inputs.check_names(names.tolist(), f"{path}: member 'names'")
        for m in z.files:
            k = m.split("_", 1)[0]
            if k.isdigit() and int(k) >= len(names):
                raise FormatError(f"{path}: member {m!r} belongs to no object of 'names' ({len(names)} listed)")
        return {k: _npz_object(path, z, i, k) for i, k in enumerate(names)}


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
    """The GBuffer of :func:`save_gbuffer`'s file; FormatError (a ValueError) naming the file
    and field for anything else: other channels, object names that are not a list of unique names,
    view directions that are not unit vectors on object pixels."""
    path = Path(path)
    parts = _read_exr_parts(path, "G-buffer")
    name, header, chans = parts[0]
    missing = [k for k in _GB_CHANNELS if k not in chans]
    if missing:
        raise FormatError(f"{path}: not a G-buffer, channels {missing} missing (has {sorted(chans)})")
    bad = [k for k in _GB_CHANNELS if chans[k].dtype != np.float32]
    if bad:
        raise FormatError(f"{path}: G-buffer channels {bad} are not FLOAT")
    if "slfcl_objects" not in header:
        raise FormatError(f"{path}: G-buffer header lacks attribute 'slfcl_objects' (the object names)")
    where = f"{path}: attribute 'slfcl_objects'"
    objects = inputs.check_names(inputs.parse_json(inputs.check_str(header["slfcl_objects"], where), where), where)
    where = f"{path}: attribute 'slfcl_camera'"
    camera = inputs.check_dict(inputs.parse_json(inputs.check_str(header.get("slfcl_camera", "{}"), where), where), where)
    c = {k: np.asarray(chans[k], np.float32) for k in _GB_CHANNELS}
    view = np.stack([c["view.x"], c["view.y"], c["view.z"]], -1)
    fg = c["object_index"] >= 0
    with np.errstate(over="ignore", invalid="ignore"):
        length = np.sqrt(np.sum(view.astype(np.float64) ** 2, axis=-1))
    off = fg & ~(np.abs(length - 1.0) <= 1e-3)
    if off.any():
        y, x = np.argwhere(off)[0]
        raise FormatError(f"{path}: view direction at pixel (row {y}, col {x}) has length {length[y, x]:.6g}, "
                          "not 1 (a G-buffer holds unit directions)")
    try:
        return GBuffer(c["object_index"], np.stack([c["u"], c["v"]], -1), view, objects, camera)
    except (TypeError, ValueError) as e:
        raise FormatError(f"{path}: invalid G-buffer: {e}") from None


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
    name, header, chans = _read_exr_parts(path, "frame")[0]
    if not all(k in chans for k in "RGB"):
        raise FormatError(f"{path}: not an RGB frame (channels {sorted(chans)})")
    return np.stack([np.asarray(chans[k], np.float32) for k in "RGB"], axis=-1)
