"""The ``slfcl`` command line, one module per subcommand: capture and gbuffer (:mod:`.capture`),
encode, decode, info, render, report, demo, view.

Bad input never ends in a traceback: the error is one line on stderr and the exit code is 2, and
no output file is left half-written (every file is written to a temporary name and renamed).
"""
from __future__ import annotations

import sys

from .._version import __version__
from . import capture, decode, demo, encode, info, render, report, view
from .common import Parser

SUBCOMMANDS = (encode, decode, info, demo, capture, render, report, view)   # in the order of --help


def build_parser() -> Parser:
    p = Parser(prog="slfcl", description="Surface light fields: capture, compress (CEOB), render.")
    p.add_argument("--version", action="version", version=f"slfcl {__version__}")
    sub = p.add_subparsers(dest="command", required=True, parser_class=Parser)
    for module in SUBCOMMANDS:
        module.register(sub)
    return p


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (ValueError, TypeError, OSError, RuntimeError, MemoryError) as e:   # FormatError is a ValueError
        msg = " ".join(str(e).split()) or type(e).__name__   # one line, whatever the message holds
        print(f"slfcl {args.command}: error: {msg}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"slfcl {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
