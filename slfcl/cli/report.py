"""``slfcl report``: the codecs compared at equal bytes (:mod:`slfcl.report` says what it measures)."""
from __future__ import annotations

import json
import sys
from pathlib import Path

from ..report import CODEC_NAMES, DEFAULT_BUDGETS, DEFAULT_ITERATIONS, run_report


def parse_set(items) -> dict:
    """["eob.max_iter=5", "cpca.n_clusters=8"] -> {"eob": {"max_iter": 5}, "cpca": {"n_clusters": 8}}."""
    out: dict = {}
    for it in items or []:
        key, sep, val = it.partition("=")
        codec, dot, param = key.partition(".")
        if not sep or not dot or not codec or not param:
            raise ValueError(f"--set {it!r}: expected CODEC.PARAMETER=VALUE, e.g. eob.max_iter=5")
        try:
            v = json.loads(val)
        except ValueError:
            v = val
        out.setdefault(codec.strip(), {})[param.strip()] = v
    return out


def cmd_report(args) -> int:
    iters = [int(v) for v in args.iterations.split(",") if v.strip()] if args.iterations else []
    res = run_report(args.input, args.output, gbuffer=args.gbuffer, reference=args.reference, codecs=args.codecs,
                     budgets=args.budgets, object=args.object, iterations=iters, params=parse_set(args.set),
                     progress=not args.quiet, repeat=args.repeat, blas=args.blas_threads)
    print((Path(args.output) / "report.md").read_text())
    print("files: " + ", ".join(str(p) for p in res["files"]))
    if res["failures"]:
        print(f"{len(res['failures'])} part(s) failed (see the table and stderr)", file=sys.stderr)
        return 1
    return 0


def register(sub) -> None:
    p = sub.add_parser("report", help="codecs at equal bytes: error against size and run time, plots, crops")
    p.add_argument("input", help="SLF file (.exr, .npz, .npy)")
    p.add_argument("--object", help="object of a multi-object SLF file (default: the largest)")
    p.add_argument("--gbuffer", help="G-buffer .exr of a view (image PSNR, shading time, crops)")
    p.add_argument("--reference", help="path-traced frame .exr of the same view (image PSNR)")
    p.add_argument("--codecs", default=",".join(CODEC_NAMES), help="comma-separated (default eob,cpca,sh,ksvd)")
    p.add_argument("--budgets", default=",".join(DEFAULT_BUDGETS),
                   help="comma-separated compression ratios (30, 30x) or sizes (40000B, 40kB); default 30,60")
    p.add_argument("--iterations", default=",".join(map(str, DEFAULT_ITERATIONS)),
                   help="max_iter values of the EOB iteration sweep (default 0,1,2,4,8; empty: none)")
    p.add_argument("--set", action="append", metavar="CODEC.PARAM=VALUE",
                   help="codec parameter, e.g. --set eob.n_clusters=8 (repeatable)")
    p.add_argument("--repeat", type=int, default=3, help="shading launches timed per codec (best of; default 3)")
    p.add_argument("--blas-threads", type=int, default=1,
                   help="BLAS threads while encoding (default 1: timings without oversubscription; 0: library default)")
    p.add_argument("-o", "--output", required=True, help="output folder")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=cmd_report)
