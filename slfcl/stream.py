"""Older names, kept so scripts written against them still run: the chunked SLF lives in
:mod:`slfcl.chunked`, the streaming encode in :mod:`slfcl.eob.codec`."""
from .chunked import CHUNK_TEXELS, ChunkedSLF, ChunkedWriter, write_chunked  # noqa: F401
from .eob.codec import encode_chunked  # noqa: F401
