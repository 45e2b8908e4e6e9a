"""Run the suite's randomised tests (those taking the ``rng`` fixture) over many seeds.

Each test file runs in this one process (pytest.main per file, so OpenCL programs are built once
and the learned-state cache is shared), its randomised tests parametrised over the seeds FIRST,
..., FIRST + N - 1 (SLFCL_TEST_SEEDS, see tests/conftest.py) and the others deselected. A failing
case names its seed: rerun it with ``SLFCL_TEST_SEED=S pytest tests/FILE -k NAME``.

    python tools/seed_sweep.py [--seeds 300] [--first 0] [--only FILE=N ...] [FILE ...]

``--only test_stability.py=40`` runs that file with 40 seeds (slow files); FILEs default to every
test file with a randomised test. Prints one line per file (tests, seeds, cases, failed,
seconds) and the failing cases; exit status 1 if any failed.
"""
from __future__ import annotations

import argparse
import os
import re
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


class _Collect:
    """A pytest plugin that counts outcomes and keeps the failing node ids."""

    def __init__(self):
        self.passed = self.failed = self.skipped = 0
        self.tests = set()
        self.failures = []

    def pytest_runtest_logreport(self, report):
        if report.when == "call" or report.outcome != "passed":
            self.tests.add(re.sub(r"seed\d+-?|-?seed\d+", "", report.nodeid))
            if report.outcome == "passed" and report.when == "call":
                self.passed += 1
            elif report.outcome == "skipped":
                self.skipped += 1
            elif report.outcome == "failed":
                self.failed += 1
                msg = str(report.longrepr).strip().splitlines()
                self.failures.append(f"{report.nodeid}: {msg[-1][:200] if msg else ''}")


def randomised_files() -> list[str]:
    pat = re.compile(r"def test_\w+\([^)]*\brng\b")
    return sorted(p.name for p in (ROOT / "tests").glob("test_*.py") if pat.search(p.read_text()))


def sweep(files, seeds: int, first: int = 0, only: dict | None = None) -> list[dict]:
    rows = []
    for name in files:
        n = (only or {}).get(name, seeds)
        os.environ["SLFCL_TEST_SEEDS"] = f"{first}:{n}"
        col = _Collect()
        t = time.perf_counter()
        pytest.main([str(ROOT / "tests" / name), "-q", "-p", "no:cacheprovider", "--no-header", "-o",
                     "console_output_style=classic", "-W", "ignore::pytest.PytestAssertRewriteWarning"],
                    plugins=[col])
        rows.append({"file": name, "tests": len(col.tests), "seeds": n, "cases": col.passed + col.failed,
                     "failed": col.failed, "skipped": col.skipped, "seconds": time.perf_counter() - t,
                     "failures": col.failures})
        print(f"seed sweep: {name}: {rows[-1]['cases']} cases, {col.failed} failed, "
              f"{rows[-1]['seconds']:.0f} s", file=sys.stderr, flush=True)
    os.environ.pop("SLFCL_TEST_SEEDS", None)
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("files", nargs="*", help="test files (names under tests/); default: every randomised one")
    ap.add_argument("--seeds", type=int, default=300)
    ap.add_argument("--first", type=int, default=0)
    ap.add_argument("--only", nargs="*", default=[], metavar="FILE=N", help="seeds for particular (slow) files")
    args = ap.parse_args(argv)
    only = {k: int(v) for k, v in (x.split("=") for x in args.only)}
    files = args.files or randomised_files()
    rows = sweep(files, args.seeds, args.first, only)
    print(f"{'file':24s} {'tests':>5s} {'seeds':>6s} {'cases':>7s} {'failed':>6s} {'skipped':>7s} {'seconds':>8s}")
    for r in rows:
        print(f"{r['file']:24s} {r['tests']:5d} {r['seeds']:6d} {r['cases']:7d} {r['failed']:6d} {r['skipped']:7d} "
              f"{r['seconds']:8.0f}")
    for r in rows:
        for f in r["failures"][:20]:
            print(f"FAIL {f}")
    total = sum(r["failed"] for r in rows)
    print(f"seeds {args.first}..{args.first + args.seeds - 1} (fewer where --only says); failed: {total}")
    return 1 if total else 0


if __name__ == "__main__":
    sys.exit(main())
