"""``slfcl capture`` and ``slfcl gbuffer``."""
from __future__ import annotations

from ..capture.cli import register  # noqa: F401
