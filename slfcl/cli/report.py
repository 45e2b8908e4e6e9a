"""``slfcl report``: the codecs compared at equal bytes (:mod:`slfcl.report` says what it measures)."""
from __future__ import annotations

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
        from ..inputs import parse_json
        try:
            v = parse_json(val, f"--set {key}")
        except ValueError:
            v = val
        if param.strip() == "max_iter" and isinstance(v, (int, float)) and not isinstance(v, bool):
            from .encode import MAX_ITER
            if not 0 <= v <= MAX_ITER:
                raise ValueError(f"--set {it!r}: max_iter must lie in [0, {MAX_ITER}]")
        out.setdefault(codec.strip(), {})[param.strip()] = v
    return out


def cmd_converged(args) -> int:
    """``slfcl report IN --converged REF --gbuffer VIEW``: every codec at every ratio judged by
    its rendered image against the render of the converged SLF (:mod:`slfcl.report.judge`)."""
    from .. import io
    from ..report import judge, parse_budget
    if not args.gbuffer:
        raise ValueError("--converged needs the --gbuffer of a view of the objects")
    ratios = []
    for b in args.budgets.split(","):
        if b.strip():
            kind, v = parse_budget(b)
            if kind != "ratio":
                raise ValueError(f"--converged judges compression ratios; budget {b!r} is a byte count")
            ratios.append(v)
    inputs, converged = io.load_slfs(args.input), io.load_slfs(args.converged)
    if args.object:
        if args.object not in inputs or args.object not in converged:
            raise ValueError(f"object {args.object!r} is not in both {args.input} and {args.converged}")
        inputs, converged = {args.object: inputs[args.object]}, {args.object: converged[args.object]}
    extra = set(inputs) ^ set(converged)
    if extra:
        raise ValueError(f"{args.input} and {args.converged} hold other objects: {sorted(extra)}")
    res = judge.judge(inputs, converged, io.load_gbuffer(args.gbuffer),
                      codecs=[c.strip() for c in args.codecs.split(",") if c.strip()], ratios=ratios,
                      denoise=args.denoise, params=parse_set(args.set), repeat=args.repeat,
                      progress=not args.quiet, blas=args.blas_threads)
    text = "\n".join([judge.table(res["rows"]), "", *("- " + n for n in res["notes"]), "",
                      *(f"{k}: {judge.fmt(v)}" for k, v in res["summary"].items() if k != "why"),
                      *(f"why {k}: {v}" for k, v in res["summary"]["why"].items())]) + "\n"
    out = Path(args.output)
    out.mkdir(parents=True, exist_ok=True)
    for name, content in (("converged.md", text), ("converged.json", judge.to_json(res))):
        with io.atomic_path(out / name) as tmp:
            Path(tmp).write_text(content)
    print(text, end="")
    print(f"files: {out / 'converged.md'}, {out / 'converged.json'}")
    return 1 if any(r["status"].startswith("failed") for r in res["rows"]) else 0


def _check_output_folder(path) -> Path:
    out = Path(path)
    if out.exists() and not out.is_dir():
        raise ValueError(f"{out}: the report's output folder is a file")
    parent = out.parent if str(out.parent) else Path(".")
    if not out.exists() and not parent.is_dir():
        raise ValueError(f"{out}: folder {parent} does not exist")
    return out


def cmd_report(args) -> int:
    """The inputs and arguments are checked before the output folder is made; a folder this
    command made is removed again on any error."""
    import shutil
    out = _check_output_folder(args.output)
    created = not out.exists()
    try:
        return _cmd_report(args)
    except BaseException:
        if created and out.is_dir():
            shutil.rmtree(out, ignore_errors=True)
        raise


def _cmd_report(args) -> int:
    from .. import io
    from ..report import parse_budget
    from .common import check_number
    if args.converged:
        return cmd_converged(args)
    check_number("--repeat", args.repeat, 1, 1000, integer=True)
    check_number("--blas-threads", args.blas_threads, 0, 1024, integer=True)
    try:
        iters = [int(v) for v in args.iterations.split(",") if v.strip()] if args.iterations else []
    except ValueError:
        raise ValueError(f"--iterations must be comma-separated integers, got {args.iterations!r}") from None
    for v in iters:
        check_number("--iterations", v, 0, 10000, integer=True)
    for b in args.budgets.split(","):
        if b.strip():
            parse_budget(b)
    params = parse_set(args.set)
    slfs = io.load_slfs(args.input)
    gb = io.load_gbuffer(args.gbuffer) if args.gbuffer else None
    ref = io.load_frame(args.reference) if args.reference else None
    res = run_report(slfs, args.output, gbuffer=gb, reference=ref, codecs=args.codecs,
                     budgets=args.budgets, object=args.object, iterations=iters, params=params,
                     progress=not args.quiet, repeat=args.repeat, blas=args.blas_threads, jobs=args.jobs)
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
    p.add_argument("--converged", metavar="REF",
                   help="SLF file of the same objects captured to convergence (high spp): judge every codec "
                        "at every ratio by its rendered image against REF's render (needs --gbuffer)")
    p.add_argument("--denoise", action="store_true",
                   help="with --converged: give every codec the input denoised by OIDN (slfcl.denoise); a flag, no value")
    p.add_argument("--codecs", default=",".join(CODEC_NAMES), help="comma-separated (default eob,cpca,sh,ksvd)")
    p.add_argument("--budgets", default=",".join(DEFAULT_BUDGETS),
                   help="comma-separated compression ratios (30, 30x) or sizes (40000B, 40kB); "
                        f"default {','.join(DEFAULT_BUDGETS)}")
    p.add_argument("--iterations", default=",".join(map(str, DEFAULT_ITERATIONS)),
                   help="max_iter values of the EOB iteration sweep (default "
                        f"{','.join(map(str, DEFAULT_ITERATIONS))}; empty: none)")
    p.add_argument("--set", action="append", metavar="CODEC.PARAM=VALUE",
                   help="codec parameter, e.g. --set eob.n_clusters=8 (repeatable)")
    p.add_argument("--repeat", type=int, default=3, help="shading launches timed per codec (best of; default 3)")
    p.add_argument("--blas-threads", type=int, default=1,
                   help="BLAS threads while encoding (default 1: timings without oversubscription; 0: library default)")
    p.add_argument("-j", "--jobs", type=int, default=0,
                   help="processes measuring the codecs at once (default 0: one per core, at most 2; the same "
                        "files and figures, timings of codecs that share the machine; 1: one at a time)")
    p.add_argument("-o", "--output", required=True, help="output folder")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bars (a flag: give it, no value)")
    p.set_defaults(func=cmd_report)
