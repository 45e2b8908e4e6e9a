"""slfcl: surface light fields — capture, CEOB compression and real-time rendering with OpenCL.

``import slfcl`` needs no OpenCL; kernels are built on first use (see :mod:`slfcl.cl`).
"""
from . import baselines  # noqa: F401  (registers cpca, sh, ksvd for slfcl.decode)
from . import hemisphere, metrics
from ._version import __version__
from .codecs import decode, get_codec, register_codec
from .container import FormatError, load, save
from .eob import EOBCodec
from .slf import SurfaceLightField

__all__ = ["SurfaceLightField", "EOBCodec", "FormatError", "decode", "get_codec", "register_codec",
           "save", "load", "hemisphere", "metrics", "__version__"]
