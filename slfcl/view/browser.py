"""Driving the page in a real headless browser (tests, benchmarks, screenshots): Playwright for
Python pointed at the system's Chromium (Debian's ``chromium``; setup.sh installs it), WebGL2
through its software rasteriser (SwiftShader) where there is no GPU. Playwright's own browser
download is never used."""
from __future__ import annotations

import base64
import os
import shutil
from contextlib import contextmanager

import numpy as np

# SwiftShader's WebGL2; /dev/shm is often 64 MB in containers, where
# Chromium's renderer crashes on large frames: --disable-dev-shm-usage keeps its memory in /tmp.
ARGS = ["--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--disable-dev-shm-usage"]
GPU_ARGS = ["--no-sandbox", "--disable-dev-shm-usage", "--ignore-gpu-blocklist", "--enable-gpu", "--use-angle=vulkan", "--enable-features=Vulkan"]


def chromium_path() -> str:
    """The system Chromium (``SLFCL_CHROMIUM`` overrides), or a RuntimeError naming what to install."""
    path = os.environ.get("SLFCL_CHROMIUM") or shutil.which("chromium") or shutil.which("chromium-browser")
    if not path:
        raise RuntimeError("no chromium on PATH: install Debian's chromium (setup.sh does) or set SLFCL_CHROMIUM")
    return path


@contextmanager
def browser(gpu: bool = False):
    """A headless Chromium (software WebGL2 by default; ``gpu``: ask for the machine's GPU)."""
    try:
        from playwright.sync_api import sync_playwright
    except ImportError as e:
        raise RuntimeError("driving the viewer needs Playwright: pip install slfcl[view]") from e
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=chromium_path(), args=GPU_ARGS if gpu else ARGS)
        try:
            yield b
        finally:
            b.close()


def open_view(b, url: str, width: int = 800, height: int = 600, init_script: str | None = None, timeout_s: float = 60):
    """A page of ``b`` at ``url``, waited for until the viewer is ready or has shown an error."""
    page = b.new_page(viewport={"width": int(width), "height": int(height)})
    if init_script:
        page.add_init_script(init_script)
    page.goto(url)
    page.wait_for_function("window.slfcl && (window.slfcl.ready || window.slfcl.error)", timeout=timeout_s * 1e3)
    return page


def page_error(page) -> str | None:
    return page.evaluate("window.slfcl.error")


def read_linear(page, pane: int = 0) -> np.ndarray:
    """(H, W, 4) float32 of pane ``pane``'s last frame: linear radiance, and in alpha the object
    slot seen + 1 (the pane's objects in file order; 0.5 a mesh without a light field, 0 nothing)."""
    err = page_error(page)
    if err:
        raise RuntimeError(f"the viewer shows an error: {err}")
    w, h = page.evaluate("window.slfcl.size()")
    raw = base64.b64decode(page.evaluate(f"window.slfcl.readLinear({int(pane)})"))
    return np.frombuffer(raw, np.float32).reshape(int(h), int(w), 4).copy()
