"""What several subcommands share: reading SLF files with errors that name the file, and the
argparse parser whose usage errors are one line, like every other error."""
from __future__ import annotations

import argparse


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
