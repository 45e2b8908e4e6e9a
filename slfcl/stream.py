"""Compatibility names for the README's ``slfcl.stream.write_chunked`` and ``encode_chunked``: the
chunked SLF lives in :mod:`slfcl.chunked`, the encoder in :mod:`slfcl.eob.encoder`."""
from .chunked import CHUNK_TEXELS, ChunkedSLF, ChunkedWriter, write_chunked  # noqa: F401
from .eob.encoder import encode_chunked  # noqa: F401
