"""What native libraries print straight to the process's stdout/stderr (PoCL's compiler summary
"N warnings generated.", OpenEXR's complaints about a damaged file), caught so that it can become
part of an error message or a log instead of reaching the user."""
from __future__ import annotations

import contextlib
import os
import sys
import tempfile

MAX_CAPTURED = 1 << 16


@contextlib.contextmanager
def captured_output():
    """While the block runs, file descriptors 1 and 2 go to a temporary file; yields a list that,
    after the block, holds what was printed (non-empty lines, at most MAX_CAPTURED bytes)."""
    lines: list = []
    saved = []
    with tempfile.TemporaryFile() as tmp:
        try:
            for stream in (sys.stdout, sys.stderr):
                with contextlib.suppress(Exception):
                    stream.flush()
            for fd in (1, 2):
                try:
                    saved.append((fd, os.dup(fd)))
                except OSError:        # no such descriptor: nothing to redirect
                    continue
                os.dup2(tmp.fileno(), fd)
            yield lines
        finally:
            for fd, old in saved:
                os.dup2(old, fd)
                os.close(old)
            tmp.seek(0)
            text = tmp.read(MAX_CAPTURED).decode("utf-8", "replace")
            lines += [ln.strip() for ln in text.splitlines() if ln.strip()]
