"""Codecs behind one numcodecs-style interface, and their registry.

Each codec is one module (:mod:`slfcl.eob_codec`, :mod:`slfcl.baselines.cpca`, ``sh``, ``ksvd``)
built on the file-layout and validation helpers of :mod:`slfcl.layout`.

A codec has a ``codec_id``, JSON-safe ``get_config()`` / ``from_config()``, equality by config,
``encode(slf) -> bytes`` (the content of a .slfc file) and ``decode(bytes) -> SurfaceLightField``.
Parameters are only stored (and checked) in ``__init__``; what encoding learns ends in ``_``
(scikit-learn style): ``stats_`` holds the last encode's figures (timings, training energies).
"""
from __future__ import annotations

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
    cid = _codec_id(header)
    if cid not in _REGISTRY:
        raise FormatError(f"header names codec {cid!r}, which this slfcl ({__version__}) does not know")
    return _REGISTRY[cid].decode_parts(header, sections, device=device)


def _codec_id(header: dict):
    """The codec id a file's header names, or None (a damaged header may hold anything there)."""
    codec = header.get("codec")
    cid = codec.get("id") if isinstance(codec, dict) else None
    return cid if isinstance(cid, str) else None


class Codec:
    codec_id = ""
    _params: tuple = ()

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

    def decode(self, data, device=None) -> SurfaceLightField:
        header, sections = container.unpack(data)
        if _codec_id(header) != self.codec_id:
            raise FormatError(f"file holds codec {_codec_id(header)!r}, not {self.codec_id!r}")
        return self.decode_parts(header, sections, device=device)
