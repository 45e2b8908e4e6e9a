"""What several subcommands share: reading SLF files with errors that name the file, and the
argparse parser whose usage errors are one line, like every other error."""
from __future__ import annotations

import argparse
from pathlib import Path


class Parser(argparse.ArgumentParser):
    """argparse with usage errors as one line on stderr (exit code 2), like every other error."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def load_slfs(path) -> dict:
    from ..io import load_slfs
    try:
        return load_slfs(path)
    except ValueError as e:   # e.g. a .npy of the wrong dtype: say which file it was
        raise ValueError(e if str(path) in str(e) else f"{path}: {e}") from None


def one_slf(path, name=None):
    slfs = load_slfs(path)
    if name is not None:
        if name not in slfs:
            raise ValueError(f"{path}: no object {name!r}; it holds {', '.join(slfs)}")
        return slfs[name]
    if len(slfs) != 1:
        raise ValueError(f"{path} holds {len(slfs)} objects ({', '.join(slfs)}): choose one with --object")
    return next(iter(slfs.values()))


def check_output(path, suffixes, what="output") -> Path:
    """The output path checked before any long work: one of ``suffixes``, not a folder, in a
    folder that exists and is writable."""
    import os
    path = Path(path)
    if path.suffix.lower() not in suffixes:
        raise ValueError(f"{path}: {what} must end in {' or '.join(suffixes)}")
    if path.is_dir():
        raise ValueError(f"{path}: {what} is a folder")
    folder = path.parent if str(path.parent) else Path(".")
    if not folder.is_dir():
        raise ValueError(f"{path}: folder {folder} does not exist")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise ValueError(f"{path}: folder {folder} is not writable")
    return path


def check_number(name, value, lo=None, hi=None, integer=False, lo_open=False):
    """A finite command-line number in [lo, hi] (lo excluded with ``lo_open``)."""
    import math
    if value is None:
        return None
    if not math.isfinite(value) or (integer and value != int(value)):
        raise ValueError(f"{name} must be a finite {'integer' if integer else 'number'}, got {value!r}")
    if lo is not None and (value <= lo if lo_open else value < lo):
        raise ValueError(f"{name} must be {'>' if lo_open else '>='} {lo}, got {value!r}")
    if hi is not None and value > hi:
        raise ValueError(f"{name} must be <= {hi}, got {value!r}")
    return value
