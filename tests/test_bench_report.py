"""tools/bench_report.py on a tiny SLF file (the report's codecs at small settings): every row it
prints is the row of the report.json the same run wrote, its per-codec totals and eob_share are
re-derived from those rows, report_s lies between the sum of its parts and the wall time of the
call, and its planner figures agree with the printed CPU seconds."""
import importlib.util
import json
import re
import time
from pathlib import Path

import pytest

from slfcl import io
from slfcl.synthetic import glossy_slf

ROOT = Path(__file__).resolve().parents[1]
TINY = ["--set", "eob.n_clusters=2", "--set", "eob.n_exemplars=2", "--set", "eob.train_sparsity=4",
        "--set", "eob.max_iter=2", "--set", "cpca.n_clusters=4", "--set", "cpca.n_components=2",
        "--set", "ksvd.n_atoms=16", "--set", "ksvd.sparsity=3"]
ROW = re.compile(r"^(\w+) +@ +(\S+): search +([\d.]+) s \( *(\d+) trials\), encode +([\d.]+) s; "
                 r"CPU +([\d.]+) s, +([\d.]+) s; (.*)$", re.M)
SWEEP = re.compile(r"^eob sweep max_iter +(\d+): encode +([\d.]+) s$", re.M)
FIGURE = re.compile(r"^(\w+): (\S+)$", re.M)


def _tool():
    spec = importlib.util.spec_from_file_location("tool_bench_report", ROOT / "tools" / "bench_report.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_bench_report_prints_the_figures_of_its_own_report(runtime, tmp_path, capsys):
    slf = glossy_slf(9, 11, 6, 6, seed=5, invalid_fraction=0.1)
    slf.name = "obj"
    io.save_slfs(tmp_path / "in.exr", {"obj": slf})
    out = tmp_path / "rep"
    t = time.perf_counter()
    figures = _tool().main(["--slf", str(tmp_path / "in.exr"), "--out", str(out), "--codecs", "eob,cpca,ksvd",
                            "--budgets", "8,12", "--iterations", "0,1"] + TINY)
    wall = time.perf_counter() - t
    text = capsys.readouterr().out
    rec = json.loads((out / "report.json").read_text())
    rows = [r for r in rec["rows"] if r["codec"] != "raw"]
    printed = ROW.findall(text)
    assert len(printed) == len(rows) == 6, text
    cpu = {}
    for (codec, budget, search, trials, encode, search_cpu, encode_cpu, status), r in zip(printed, rows):
        cpu[codec] = cpu.get(codec, 0.0) + float(search_cpu) + float(encode_cpu)
        assert float(search_cpu) >= 0 and float(encode_cpu) >= 0
        assert (codec, budget) == (r["codec"], r["budget"])
        assert float(search) == pytest.approx(r["search_s"], abs=0.0051) and int(trials) == len(r["trials"])
        assert float(encode) == pytest.approx(r["encode_s"], abs=0.0051)
        assert r["status"].startswith(status.strip()[:20]) and status.startswith("ok"), status
    sweep = SWEEP.findall(text)
    assert [int(m) for m, _ in sweep] == [sw["max_iter"] for sw in rec["sweep"]] == [0, 1]
    for (_, e), sw in zip(sweep, rec["sweep"]):
        assert float(e) == pytest.approx(sw["encode_s"], abs=0.0051)
    shown = {k: v for k, v in FIGURE.findall(text)}
    assert set(shown) == set(figures), (shown, figures)
    for k, v in figures.items():
        assert shown[k] == f"{v:.3f}", k
    parts = 0.0
    for c in ("eob", "cpca", "ksvd"):
        mine = [r for r in rows if r["codec"] == c]
        assert figures[f"{c}_search_s"] == pytest.approx(sum(r["search_s"] for r in mine), rel=1e-12)
        assert figures[f"{c}_encode_s"] == pytest.approx(sum(r["encode_s"] for r in mine), rel=1e-12)
        parts += figures[f"{c}_search_s"] + figures[f"{c}_encode_s"]
    sw = sum(s["encode_s"] for s in rec["sweep"])
    assert figures["eob_sweep_s"] == pytest.approx(sw, rel=1e-12)
    assert parts + sw < figures["report_s"] < wall
    assert figures["other_s"] == pytest.approx(figures["report_s"] - parts - sw, rel=1e-9)
    eob = figures["eob_search_s"] + figures["eob_encode_s"] + sw
    assert figures["eob_share"] == pytest.approx(eob / figures["report_s"], rel=1e-12)
    assert 0 < figures["eob_share"] < 1
    # CPU seconds: the codecs' rows add up to their totals, and with the sweep and the rest to the whole
    for c, v in cpu.items():
        assert figures[f"{c}_cpu_s"] == pytest.approx(v, abs=0.03) and figures[f"{c}_cpu_s"] > 0
    whole = sum(figures[f"{c}_cpu_s"] for c in cpu) + figures["eob_sweep_cpu_s"] + figures["other_cpu_s"]
    assert whole == pytest.approx(figures["report_cpu_s"], rel=1e-9) and figures["other_cpu_s"] > 0
    assert figures["eob_cpu_share"] == pytest.approx(
        (figures["eob_cpu_s"] + figures["eob_sweep_cpu_s"]) / figures["report_cpu_s"], rel=1e-12)


def test_bench_report_planner_figures(runtime, tmp_path, capsys):
    """--planner --no-report: the ratio printed is the printed CPU seconds' ratio, the plans equal."""
    slf = glossy_slf(8, 9, 5, 5, seed=6)
    slf.name = "obj"
    io.save_slfs(tmp_path / "in.exr", {"obj": slf})
    figures = _tool().main(["--slf", str(tmp_path / "in.exr"), "--planner", "--no-report"])
    text = capsys.readouterr().out
    shown = dict(FIGURE.findall(text))
    assert shown["same_plans"] == "True" and figures["same_plans"] is True
    for k in ("ksvd_plan_cpu_s", "ksvd_first_form_cpu_s", "ksvd_plan_vs_first_form"):
        assert shown[k] == f"{figures[k]:.3f}", k
    new, old = figures["ksvd_plan_cpu_s"], figures["ksvd_first_form_cpu_s"]
    assert new > 0 and old > 0
    assert figures["ksvd_plan_vs_first_form"] == pytest.approx(old / new, rel=1e-12)
    cumulative = re.findall(r"^planner through (\S+)x: first form ([\d.]+) s, planner ([\d.]+) s", text, re.M)
    assert [b for b, _, _ in cumulative] == ["10", "20", "30", "60", "100"]
    assert float(cumulative[-1][1]) == pytest.approx(old, abs=0.051)
    assert float(cumulative[-1][2]) == pytest.approx(new, abs=0.051)
