"""The renderer restricted to CPCA files, for the speed comparison of EOB's and CPCA's shaders.

:class:`slfcl.render.Renderer` shades CPCA files itself (their codec declares ``shade_cpca``,
cl_kernels/cpca_shade.cl, with the tables of :meth:`CPCACodec.shading_tables`):
:class:`CPCARenderer` only refuses every other input.
"""
from __future__ import annotations

from ..render import Renderer
from .cpca import CPCACodec


class CPCARenderer(Renderer):
    """A :class:`slfcl.render.Renderer` of CPCA-coded objects only."""

    def __init__(self, objects: dict, device=None):
        super().__init__(objects, device, codec_id=CPCACodec.codec_id)
