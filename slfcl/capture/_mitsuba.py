"""Lazy Mitsuba import and the one variant choice: ``llvm_ad_rgb`` when libLLVM 19 is present
(LLVM 15/16, pulled in by PoCL, crash Dr.Jit), else ``scalar_rgb``; said once on stderr.
``SLFCL_MITSUBA_VARIANT`` overrides the choice; a variant set before slfcl is used as is."""
from __future__ import annotations

import glob
import os
import sys
import sysconfig

_chosen = None


def _find_libllvm19() -> str | None:
    env = os.environ.get("DRJIT_LIBLLVM_PATH")
    if env:
        return env if os.path.exists(env) else None
    arch = sysconfig.get_config_var("MULTIARCH") or ""
    cands = [os.path.join("/usr/lib", arch, "libLLVM.so.19.1"), os.path.join("/usr/lib", arch, "libLLVM-19.so"),
             "/usr/lib/llvm-19/lib/libLLVM.so.19.1", "/usr/lib/llvm-19/lib/libLLVM-19.so"]
    cands += sorted(glob.glob("/usr/lib/*/libLLVM.so.19*"))
    return next((c for c in cands if os.path.exists(c)), None)


def mitsuba():
    """The mitsuba module with an RGB variant set (chosen once per process)."""
    global _chosen
    if _chosen is None:
        lib = None
        want = os.environ.get("SLFCL_MITSUBA_VARIANT", "")
        if not want:
            lib = _find_libllvm19()
            if lib:
                os.environ["DRJIT_LIBLLVM_PATH"] = lib  # before Dr.Jit loads: the choice is deterministic
    try:
        import mitsuba as mi
    except ImportError as e:
        raise RuntimeError("capture needs Mitsuba 3: pip install slfcl[capture]") from e
    if _chosen is None:
        current = mi.variant()
        if want:
            mi.set_variant(want)
            why = "from SLFCL_MITSUBA_VARIANT"
        elif current and current.endswith("_rgb"):
            why = "set by the caller"
        else:
            why = "libLLVM 19 not found"
            mi.set_variant("scalar_rgb")
            if lib or os.environ.get("DRJIT_LIBLLVM_PATH"):
                try:
                    mi.set_variant("llvm_ad_rgb")
                    import drjit as dr
                    dr.eval(mi.Float([1.0, 2.0]) * 2.0)  # the LLVM backend initialises here
                    why = f"libLLVM at {os.environ.get('DRJIT_LIBLLVM_PATH')}"
                except Exception as e:  # LLVM backend failed to initialise
                    mi.set_variant("scalar_rgb")
                    why = f"llvm_ad_rgb unavailable ({e})"
        _chosen = mi.variant()
        print(f"slfcl: Mitsuba {mi.__version__} variant {_chosen} ({why})", file=sys.stderr)
    elif mi.variant() != _chosen:
        mi.set_variant(_chosen)
    return mi


def is_jit(mi) -> bool:
    return not mi.variant().startswith("scalar")
