"""Scene files: several objects' .slfc contents in one file.

A scene file is itself a container (same magic, version and checks) whose header lists the
object names and whose sections ``object0``, ``object1``, ... hold each object's complete .slfc
bytes, any codec. A plain single-object .slfc file reads as a scene of one object.
"""
from __future__ import annotations

import numpy as np

from . import container
from ._version import __version__
from .codecs import decode
from .container import FormatError


def pack_scene(parts: dict) -> bytes:
    """{name: .slfc bytes} -> the scene file's bytes."""
    if not parts:
        raise ValueError("a scene needs at least one object")
    names = [str(n) for n in parts]
    if len(set(names)) != len(names) or any(not n for n in names):
        raise ValueError(f"object names must be unique and non-empty, got {names}")
    sections = {f"object{i}": np.frombuffer(bytes(b), np.uint8) for i, b in enumerate(parts.values())}
    return container.pack({"scene": {"objects": names}, "slfcl_version": __version__}, sections, compress="none")


def unpack_scene(data) -> dict:
    """The scene file's (or a single .slfc file's) objects: {name: .slfc bytes}."""
    header, sections = container.unpack(data)
    scene = header.get("scene")
    if scene is None:
        return {header.get("name") or "object": bytes(data)}
    names = scene.get("objects") if isinstance(scene, dict) else None
    if not isinstance(names, list) or not names or not all(isinstance(n, str) and n for n in names) \
            or len(set(names)) != len(names):
        raise FormatError(f"scene header lists invalid object names: {names!r}")
    if set(sections) != {f"object{i}" for i in range(len(names))}:
        raise FormatError(f"scene sections {sorted(sections)} do not match its {len(names)} objects")
    return {n: sections[f"object{i}"].tobytes() for i, n in enumerate(names)}


def iter_scene(data, device=None):
    """(name, SurfaceLightField) of each object of a scene file (or a single .slfc file), decoded
    one at a time: peak memory is the file plus one object's decode, not the whole scene's."""
    for name, part in unpack_scene(data).items():
        yield name, decode(part, device=device)


def decode_scene(data, device=None) -> dict:
    """{name: SurfaceLightField} of a scene file or a single .slfc file."""
    return dict(iter_scene(data, device=device))
