"""Capture from Mitsuba 3: scenes -> surface light fields, G-buffers and path-traced reference frames.

``import slfcl.capture`` needs no Mitsuba; functions that need it import it on first use and raise
a RuntimeError naming ``pip install slfcl[capture]`` when it is missing. Capture on a Dask cluster
(``capture_slf(..., workers=N | scheduler=ADDRESS | client=...)``, ``remote.py``) needs
``pip install slfcl[distributed]``; in-process capture never imports Dask.
"""
from .camera import Camera, capture_gbuffer, orbit_cameras, render_reference
from .mesh import texel_centre_uv, uv_to_texel
from .scenes import BUILTINS, DEFAULT_TEXELS, Scene, load_scene
from .trace import STREAM_VERSION, capture_slf

__all__ = ["load_scene", "Scene", "capture_slf", "capture_gbuffer", "render_reference", "orbit_cameras", "Camera",
           "uv_to_texel", "texel_centre_uv", "BUILTINS", "DEFAULT_TEXELS", "STREAM_VERSION"]
