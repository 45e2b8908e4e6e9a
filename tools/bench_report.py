#!/usr/bin/env python
"""Where ``slfcl report``'s time goes, and K-SVD's planner against its first form, in one run.

report   ``slfcl.report.run_report`` at the command's defaults (every codec, every default budget,
         the EOB iteration sweep) on one object of --slf: report_s (wall seconds in all) and
         report_cpu_s (the process's CPU seconds, all threads: on a loaded machine), then per
         codec the seconds of its rate searches (search_s, with the trials) and its timed encodes
         (encode_s), per budget, then the sweep's seconds per run; other_s = the rest (decodes,
         shading, plots, files); eob_share = EOB's searches, encodes and sweep over report_s;
         the same in process CPU seconds (<codec>_cpu_s: searches and encodes, eob_sweep_cpu_s,
         other_cpu_s, eob_cpu_share), the figures to scale to a quiet machine.
planner  (--planner) K-SVD's planning on the object's own OMP paths (the report's K-SVD: 64 atoms,
         each prefix, both prune settings) for the bits per value a rate search asks at each
         default budget (the budget's own bits and four trials within 2 % around it, in that
         order): the faster planner (slfcl.baselines.ksvd.Planner, kept over the trials) and the
         first form (slfcl.baselines.reference.ksvd_plan, nothing kept) interleaved budget by
         budget, process CPU seconds each (the wall clock of a shared machine is noisier);
         ksvd_plan_vs_first_form = first form's CPU seconds / the planner's; same_plans: whether
         every step, error, kept step and atom was equal.

Usage: python tools/bench_report.py --slf FILE [--object NAME] [--out DIR] [--planner] [--no-report]
       [--codecs eob,cpca,sh,ksvd] [--budgets 10,20,30,60,100] [--iterations 0,1,2,4,8] [--set CODEC.PARAM=V]
(a script imports the slfcl its environment has installed: PYTHONPATH=. measures this checkout's)
"""
import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from slfcl import io
from slfcl.cli.report import parse_set
from slfcl.report import CODEC_NAMES, DEFAULT_BUDGETS, DEFAULT_ITERATIONS


def report_wall(slf_path, obj, out, jobs, **kw) -> dict:
    """The report in ``jobs`` processes (slfcl report's default is 0: one per core, at most 2):
    its wall seconds and the CPU seconds of this process and its children."""
    import resource
    import slfcl.report as rep
    t = time.perf_counter()
    c0 = time.process_time() + resource.getrusage(resource.RUSAGE_CHILDREN).ru_utime
    res = rep.run_report(str(slf_path), out, object=obj, progress=True, jobs=jobs, **kw)
    cpu = time.process_time() + resource.getrusage(resource.RUSAGE_CHILDREN).ru_utime - c0
    return {"report_s": time.perf_counter() - t, "report_cpu_s": cpu,
            "groups": " | ".join(",".join(g) for g in res["groups"]), "failures": len(res["failures"])}


def report_times(slf_path, obj, out, **kw) -> dict:
    import slfcl.report as rep
    from slfcl.report import measure
    calls: list = []                # (part, codec, process CPU seconds) of each call, in call order

    def counted(fn, part):
        def wrapper(*a, **k):
            c = time.process_time()
            try:
                return fn(*a, **k)
            finally:
                calls.append((part, a[0].codec_id, time.process_time() - c))
        return wrapper
    saved = measure.encode_to_size, measure._fresh_encode, rep.eob_sweep
    measure.encode_to_size = counted(saved[0], "search")
    measure._fresh_encode = counted(saved[1], "encode")
    rep.eob_sweep = counted(saved[2], "sweep")
    try:
        t, c0 = time.perf_counter(), time.process_time()
        res = rep.run_report(str(slf_path), out, object=obj, progress=True, jobs=1, **kw)
        total, total_cpu = time.perf_counter() - t, time.process_time() - c0
    finally:
        measure.encode_to_size, measure._fresh_encode, rep.eob_sweep = saved
    figures = {"report_s": total, "report_cpu_s": total_cpu}
    # A codec's budgets run one after the other, each one search; its encodes (the first budget's
    # cold one before the search, the timed ones after) belong to the budget of the search they follow.
    cpu: dict = {}                  # (codec, budget index) -> [search CPU s, encode CPU s]
    searches: dict = {}
    for part, c, sec in calls:
        if part == "sweep":
            continue
        if part == "search":
            searches[c] = searches.get(c, -1) + 1
        cpu.setdefault((c, max(searches.get(c, 0), 0)), [0.0, 0.0])[part == "encode"] += sec
    eob = parts = parts_cpu = 0.0
    seen: dict = {}
    for r in res["rows"]:
        c = r["codec"]
        i = seen[c] = seen.get(c, -1) + 1         # the rows of a codec come in the order it ran them
        s, e = r.get("search_s") or 0.0, r.get("encode_s") or 0.0
        sc, ec = cpu.get((c, i), (0.0, 0.0))
        print(f"{c:5s} @ {r['budget']:>6s}: search {s:8.2f} s ({r.get('search_trials', 0):2d} trials), "
              f"encode {e:7.2f} s; CPU {sc:8.2f} s, {ec:7.2f} s; {r['status'][:60]}")
        for k, v in ((f"{c}_search_s", s), (f"{c}_encode_s", e), (f"{c}_cpu_s", sc + ec)):
            figures[k] = figures.get(k, 0.0) + v
        eob += (s + e) if c == "eob" else 0.0
        parts, parts_cpu = parts + s + e, parts_cpu + sc + ec
    for sw in res["sweep"]:
        print(f"eob sweep max_iter {sw['max_iter']:2d}: encode {sw['encode_s']:7.2f} s")
    sweep = sum(sw["encode_s"] for sw in res["sweep"])
    figures["eob_sweep_s"] = sweep
    figures["eob_sweep_cpu_s"] = sum(sec for part, _, sec in calls if part == "sweep")
    figures["other_s"] = total - parts - sweep          # decodes, shading, plots, files
    figures["other_cpu_s"] = total_cpu - parts_cpu - figures["eob_sweep_cpu_s"]
    figures["eob_share"] = (eob + sweep) / total
    figures["eob_cpu_share"] = (figures.get("eob_cpu_s", 0.0) + figures["eob_sweep_cpu_s"]) / total_cpu
    return figures


def planner_times(slf_path, obj) -> dict:
    from slfcl import cache
    from slfcl.baselines import reference
    from slfcl.baselines.ksvd import Planner
    from slfcl.baselines.quant import rd_start, solve_budget
    from slfcl.report import DEFAULT_BUDGETS, choose_object, default_codec, parse_budget
    _, slf = choose_object(io.load_slfs(slf_path), obj)
    codec = default_codec("ksvd")
    Hv, X, _, _, _, _, _ = rd_start(codec, slf)
    cache.clear()
    Dict, paths, _ = codec._dictionary(X, cache.data_key(Hv))
    D, peak = X.shape[1], float(np.max(np.abs(X)))
    planners = {A: Planner(R, order, A, D) for A, (R, order) in paths.items()}
    new_s = old_s = 0.0
    same = True
    for b in DEFAULT_BUDGETS:
        bits = 32.0 / parse_budget(b)[1]
        for f in (1.0, 1.015, 0.99, 1.005, 0.997):
            budget = bits * f * X.size
            for A, (R, order) in paths.items():
                scale = float(np.sqrt(max(np.sum(R[:, 0]), 1e-300)))
                fine = max(peak * 2.0 ** -24, scale * 1e-15)
                for pa in (True, False):
                    t = time.process_time()
                    got = codec._plan(R, order, A, D, budget, peak, pa, planner=planners[A])
                    t1 = time.process_time()
                    step = solve_budget(lambda s: reference.ksvd_plan(R, order, A, D, s, pa)[0], budget, lo=fine,
                                        hi=max(scale * 10.0, 2 * fine))
                    want = (step,) + reference.ksvd_plan(R, order, A, D, step, pa)[1:]
                    t2 = time.process_time()
                    new_s, old_s = new_s + t1 - t, old_s + t2 - t1
                    same &= (got[0] == want[0] and got[1] == want[1] and np.array_equal(got[2], want[2])
                             and np.array_equal(got[3], want[3]))
        print(f"planner through {b}x: first form {old_s:.1f} s, planner {new_s:.1f} s (CPU, cumulative)")
    return {"ksvd_plan_cpu_s": new_s, "ksvd_first_form_cpu_s": old_s, "ksvd_plan_vs_first_form": old_s / new_s,
            "same_plans": same}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--slf", required=True)
    ap.add_argument("--object")
    ap.add_argument("--out", help="the report's folder (default: a temporary one)")
    ap.add_argument("--planner", action="store_true", help="also time K-SVD's planner against its first form")
    ap.add_argument("--no-report", action="store_true", help="the planner comparison only")
    ap.add_argument("--codecs", default=",".join(CODEC_NAMES), help="the report's codecs (default: all)")
    ap.add_argument("--budgets", default=",".join(DEFAULT_BUDGETS), help="the report's budgets (default: its own)")
    ap.add_argument("--iterations", default=",".join(map(str, DEFAULT_ITERATIONS)),
                    help="the EOB sweep's max_iter values (default: the report's; empty: none)")
    ap.add_argument("--set", action="append", metavar="CODEC.PARAM=VALUE", help="as slfcl report's --set")
    ap.add_argument("--jobs", type=int, default=1,
                    help="1 (default): the report in this process, with the breakdown per codec; otherwise "
                         "as slfcl report --jobs (0: its default), its wall and CPU seconds only")
    a = ap.parse_args(argv)
    kw = dict(codecs=a.codecs, budgets=a.budgets, params=parse_set(a.set),
              iterations=[int(v) for v in a.iterations.split(",") if v.strip()])
    figures = {}
    if a.planner:
        figures.update(planner_times(a.slf, a.object))
    if not a.no_report:
        with tempfile.TemporaryDirectory() as tmp:
            if a.jobs == 1:
                figures.update(report_times(a.slf, a.object, a.out or tmp, **kw))
            else:
                figures.update(report_wall(a.slf, a.object, a.out or tmp, a.jobs, **kw))
    for k, v in figures.items():
        print(f"{k}: {v:.3f}" if isinstance(v, float) else f"{k}: {v}")
    return figures


if __name__ == "__main__":
    main()
