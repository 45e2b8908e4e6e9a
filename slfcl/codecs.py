"""Codecs behind one numcodecs-style interface, and their registry.

Each codec is one module (:mod:`slfcl.eob.codec`, :mod:`slfcl.baselines.cpca`, ``sh``, ``ksvd``)
built on the file-layout and validation helpers of :mod:`slfcl.layout`.

A codec has a ``codec_id``, JSON-safe ``get_config()`` / ``from_config()``, equality by config,
``encode(slf) -> bytes`` (the content of a .slfc file) and ``decode(bytes) -> SurfaceLightField``.
Parameters are only stored (and checked) in ``__init__``; what encoding learns ends in ``_``
(scikit-learn style): ``stats_`` holds the last encode's figures (timings, training energies).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

from . import container
from ._version import __version__
from .container import FormatError
from .slf import SurfaceLightField

_REGISTRY: dict[str, type] = {}


def register_codec(cls):
    _REGISTRY[cls.codec_id] = cls
    return cls


def get_codec(config: dict):
    """A codec from its config (``{"id": ..., **params}``)."""
    config = dict(config)
    cid = config.pop("id", None)
    if cid not in _REGISTRY:
        raise ValueError(f"unknown codec id {cid!r}; known: {', '.join(sorted(_REGISTRY))}")
    return _REGISTRY[cid].from_config(config)


def decode(data, device=None) -> SurfaceLightField:
    """Decode the content of a .slfc file of any registered codec."""
    header, sections = container.unpack(data)
    return codec_class(header).decode_parts(header, sections, device=device)


def codec_class(header: dict) -> type:
    """The registered codec class a file's header names."""
    cid = _codec_id(header)
    if cid not in _REGISTRY:
        raise FormatError(f"header names codec {cid!r}, which this slfcl ({__version__}) does not know")
    return _REGISTRY[cid]


def _codec_id(header: dict):
    """The codec id a file's header names, or None (a damaged header may hold anything there)."""
    codec = header.get("codec")
    cid = codec.get("id") if isinstance(codec, dict) else None
    return cid if isinstance(cid, str) else None


@dataclass(frozen=True)
class CellCache:
    """A codec's use of the renderer's cell cache (cells.cl: each texel's direction cells that a
    frame looks at decoded once, then interpolated per pixel): its decode pass, kernel ``kernel``
    of the .cl file ``file``, which writes the wanted cells' values from the codes. Its arguments
    after the cache records are what the codec's ``cell_tables`` lists."""
    file: str
    kernel: str


@dataclass(frozen=True)
class Shader:
    """The passes by which :class:`slfcl.render.Renderer` shades a codec's files straight from
    their codes: a single pass (``kernel``, every pixel from the codes) and, with ``cells``, the
    cell cache (the renderer's default; the same image up to float rounding).

    files    the single pass's .cl files (after common.cl), each file after those it uses; the
             last holds ``kernel``, the others (the texel files) go into the cell cache's program
    kernel   (pix_object, pix_uv, pix_dir, objects, n_objects, atlas, *tables, n_pix, out) -> (NC, P)
             radiance (footprint.cl's GBUFFER: the G-buffer's arrays, the objects in planes)
    tables   the names of the tables it reads, in argument order: keys of ``shading_tables``
    refs     per column of the ``records`` table (one int4 per valid texel): the table whose rows
             it counts, shifted when the objects of a scene are concatenated, or None; or a dict
             {table: such columns} for int4 tables besides ``records``
    bound    the compile-time constant that gets the scene's largest ``records[:, 2]`` (a bound
             against damaged tables, and the cap of a level of detail), if any
    defines  further compile-time constants
    twin     the kernel's float64 twin: twin(obj, uv, view_dir, objects, atlas, (m1, m2, C), **tables)
    cells    the codec's decode pass for the cell cache, if it has one
    """
    files: tuple
    kernel: str
    tables: tuple
    twin: Callable
    refs: tuple | dict = ()
    bound: str | None = None
    defines: dict = field(default_factory=dict)
    cells: CellCache | None = None

    @property
    def cell_files(self) -> tuple:
        """The cell cache's program: the texel files (cells_finish shades a pixel the cache missed
        from the codes, as the single pass does), cells.cl, then the decode pass's file."""
        if self.cells is None:
            raise ValueError("this shader has no cell cache")
        return (*self.files[:-1], "cells.cl", self.cells.file)


class Codec:
    codec_id = ""
    _params: tuple = ()
    shader: Shader | None = None   # set by codecs the renderer shades from the codes (with shading_tables)
    choices: dict = {}             # {parameter: its allowed values}, for parameters that take one of a few

    def get_config(self) -> dict:
        return {"id": self.codec_id, **{k: getattr(self, k) for k in self._params}}

    @classmethod
    def from_config(cls, config: dict):
        config = {k: v for k, v in config.items() if k != "id"}
        unknown = set(config) - set(cls._params)
        if unknown:
            raise ValueError(f"{cls.__name__} has no parameter(s) {', '.join(sorted(unknown))}")
        return cls(**config)

    def __eq__(self, other):
        return type(self) is type(other) and self.get_config() == other.get_config()

    def __hash__(self):
        return hash(tuple(sorted(self.get_config().items())))

    def __repr__(self):
        args = ", ".join(f"{k}={getattr(self, k)!r}" for k in self._params)
        return f"{type(self).__name__}({args})"

    @classmethod
    def shades_codes(cls, header) -> bool:
        """Whether the renderer shades this file straight from its codes (else: decode it and
        shade the light field). A codec whose shader cannot take some of its files overrides it."""
        return cls.shader is not None

    @classmethod
    def shading_class(cls, header):
        """The class whose shader shades this file from its codes: the codec's own, or a subclass
        for files its own shader cannot take (a scene of several objects takes the subclass of
        them all, :func:`slfcl.render.scene_tables`)."""
        return cls

    @classmethod
    def shading_tables(cls, header, sections) -> dict:
        """The tables :attr:`shader` reads of one file (``shader.tables``, float32 but ``records``
        (n_valid, 4) int64) and its ``geometry`` (as :func:`slfcl.layout.geometry_from`)."""
        raise NotImplementedError(f"{cls.__name__} has no shader: decode its files and shade the light field")

    @staticmethod
    def cell_tables(tables: dict, texel_object) -> list:
        """The arguments of ``shader.cells``'s decode kernel after the cache records, from the
        scene's concatenated shading tables and each texel's object slot: arrays, or the name of a
        shading table (passed as the renderer already holds it)."""
        raise NotImplementedError("this codec's shader has no cell cache")

    @classmethod
    def lod_error_bound(cls, tables: dict, cap: int, channels: int):
        """(n_texels,) bound on what shading each texel from at most ``cap`` of its coefficients
        changes in its coded values, from the scene's shading tables; a codec whose shader caps
        its codes (``shader.bound``) and can bound the change overrides it."""
        raise ValueError(f"{cls.codec_id!r} files declare no bound on a level of detail's error")

    @classmethod
    def parts(cls, data) -> tuple[dict, dict]:
        """(header, sections) of the content of a .slfc file of this codec."""
        header, sections = container.unpack(data)
        if _codec_id(header) != cls.codec_id:
            raise FormatError(f"file holds codec {_codec_id(header)!r}, not {cls.codec_id!r}")
        return header, sections

    def decode(self, data, device=None) -> SurfaceLightField:
        return self.decode_parts(*self.parts(data), device=device)
