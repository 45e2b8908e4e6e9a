"""Baseline codecs for honest comparisons with CEOB at equal bytes: clustered PCA
(:class:`CPCACodec`), per-texel spherical harmonics (:class:`SHCodec`) and a learned sparse
dictionary (:class:`KSVDCodec`). Each is a registered :class:`slfcl.codecs.Codec` writing the
same ``.slfc`` container, so ``slfcl.decode`` reads their files once this package is imported;
each decodes with its own OpenCL kernel (cl_kernels/cpca.cl, sh.cl, ksvd.cl).

Every codec declares ``rate_knob = (parameter, lo, hi, scale, decreasing)``: the continuous
parameter :mod:`slfcl.rate` searches to hit a file size (``decreasing``: larger values give
smaller files).
"""
from __future__ import annotations

from .cpca import CPCACodec
from .ksvd import KSVDCodec
from .sh import SHCodec

__all__ = ["CPCACodec", "SHCodec", "KSVDCodec"]
