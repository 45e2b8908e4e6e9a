"""``slfcl demo``: the whole chain on a built-in scene, with its figures (:mod:`slfcl.demo`)."""
from __future__ import annotations


def cmd_demo(args) -> int:
    from ..demo import run_demo
    return run_demo(args)


def register(sub) -> None:
    m = sub.add_parser("demo", help="the whole chain on a built-in scene, with its figures")
    m.add_argument("-o", "--output", default="slfcl-out", help="output folder (default slfcl-out)")
    m.add_argument("--quick", action="store_true", help="a small run, for tests")
    m.add_argument("--synthetic", action="store_true", help="use the built-in synthetic SLF (no renderer needed)")
    m.add_argument("-j", "--jobs", type=int, default=0,
                   help="processes encoding the objects (default 0: one per core, at most 2; the files are the same)")
    m.add_argument("-q", "--quiet", action="store_true", help="no progress bars")
    m.set_defaults(func=cmd_demo)
