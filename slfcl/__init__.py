"""slfcl: surface light fields — capture, CEOB compression and real-time rendering with OpenCL.

``import slfcl`` needs no OpenCL; kernels are built on first use (see :mod:`slfcl.cl`).
"""
__version__ = "0.1.0"

from .slf import SurfaceLightField  # noqa: E402
from . import hemisphere  # noqa: E402

__all__ = ["SurfaceLightField", "hemisphere", "__version__"]
