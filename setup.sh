#!/usr/bin/env bash
# Sets up slfcl on a Debian/Ubuntu machine: the OpenCL CPU driver (PoCL), the libraries the
# optional parts use, and a virtual environment in .venv with the pinned versions of
# constraints.txt. Safe to run again: it only installs what is missing.
set -euo pipefail
cd "$(dirname "$0")"

# libllvm19: Mitsuba's llvm_ad_rgb variant (PoCL's LLVM 15 crashes Dr.Jit; without it capture falls back
# to the ~7x slower scalar_rgb). chromium: the browser `slfcl view`'s tests drive (headless, WebGL2
# through its software rasteriser where there is no GPU; Playwright launches it, never its own download).
APT_PACKAGES="pocl-opencl-icd ocl-icd-libopencl1 clinfo libllvm19 chromium"
missing=""
for p in $APT_PACKAGES; do dpkg -s "$p" >/dev/null 2>&1 || missing="$missing $p"; done
if [ -n "$missing" ]; then
    SUDO=""; [ "$(id -u)" -eq 0 ] || SUDO="sudo"
    echo "setup: installing$missing" >&2
    $SUDO apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends $missing >/dev/null
fi

PYTHON=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
    "$PYTHON" -m venv .venv
fi
stamp=.venv/.slfcl-installed
if [ ! -f "$stamp" ] || [ setup.cfg -nt "$stamp" ] || [ constraints.txt -nt "$stamp" ]; then
    .venv/bin/python -m pip install -q --upgrade "pip==25.3" "setuptools==80.9.0" "wheel==0.45.1"
    .venv/bin/python -m pip install -q -c constraints.txt -e ".[capture,report,distributed,denoise,test]"
    touch "$stamp"
fi
