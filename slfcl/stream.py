"""Older names, kept so scripts written against them still run: the chunked SLF lives in
:mod:`slfcl.chunked`, the encoder in :mod:`slfcl.eob.encoder`."""
from .chunked import CHUNK_TEXELS, ChunkedSLF, ChunkedWriter, write_chunked  # noqa: F401
from .eob.encoder import encode_chunked  # noqa: F401
