"""slfcl: surface light fields — capture, CEOB compression and real-time rendering with OpenCL.

``import slfcl`` needs no OpenCL; kernels are built on first use (see :mod:`slfcl.cl`).
"""
__version__ = "0.1.0"

from . import hemisphere, metrics  # noqa: E402
from .slf import SurfaceLightField  # noqa: E402
from .container import FormatError, save, load  # noqa: E402
from .codecs import EOBCodec, decode, get_codec, register_codec  # noqa: E402
from . import baselines  # noqa: E402,F401  (registers cpca, sh, ksvd for slfcl.decode)

__all__ = ["SurfaceLightField", "EOBCodec", "FormatError", "decode", "get_codec", "register_codec",
           "save", "load", "hemisphere", "metrics", "__version__"]
