"""``slfcl report`` end to end at a tiny size: every promised file, sane figures, failures contained."""
import argparse
import csv
import json
from pathlib import Path

import numpy as np
import pytest

import slfcl
from slfcl import container, io, report
from slfcl.cli import report as report_cli
from slfcl.codecs import codec_class
from slfcl.gbuffer import GBuffer
from slfcl.metrics import psnr_db, snr_db, tonemap
from slfcl.render import Renderer
from slfcl.synthetic import glossy_slf

PNG = b"\x89PNG\r\n\x1a\n"
TINY = ["--set", "eob.n_clusters=2", "--set", "eob.n_exemplars=2", "--set", "eob.train_sparsity=4",
        "--set", "eob.max_iter=2", "--set", "cpca.n_clusters=4", "--set", "cpca.n_components=2",
        "--set", "ksvd.n_atoms=16", "--set", "ksvd.sparsity=3"]


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    """A two-object SLF file (the larger one is reported on by default), a view of it with
    background and grazing pixels, and a 'path-traced' frame (the raw render, perturbed)."""
    d = tmp_path_factory.mktemp("inputs")
    big = glossy_slf(11, 13, 6, 6, seed=3, invalid_fraction=0.1)
    big.name = "big"
    small = glossy_slf(4, 5, 6, 6, seed=4)
    small.name = "small"
    io.save_slfs(d / "slf.exr", {"small": small, "big": big})
    h, w = 29, 37
    y, x = np.mgrid[0:h, 0:w]
    uv = np.stack([(x + 0.5) / w, (y + 0.5) / h], axis=-1)
    th = np.radians(89) * x / (w - 1)
    view = np.stack([np.sin(th), 0.1 * np.ones_like(th), np.cos(th)], axis=-1)
    view /= np.linalg.norm(view, axis=-1, keepdims=True)
    obj = np.zeros((h, w), int)
    obj[:4] = -1
    obj[-3:, :9] = 1
    gb = GBuffer(obj, uv, view, ["big", "small"])
    io.save_gbuffer(d / "view.exr", gb)
    ref = Renderer({"big": big, "small": small}).render(gb)
    ref *= 1 + 0.02 * np.random.default_rng(0).standard_normal(ref.shape).astype(np.float32)
    io.save_frame(d / "ref.exr", np.maximum(ref, 0))
    return d, big


def _cli(argv):
    ap = argparse.ArgumentParser()
    report_cli.register(ap.add_subparsers(dest="command", required=True))
    args = ap.parse_args(argv)
    return args.func(args)


def test_report_end_to_end(runtime, inputs, tmp_path, capsys):
    d, big = inputs
    out = tmp_path / "rep"
    rc = _cli(["report", str(d / "slf.exr"), "--gbuffer", str(d / "view.exr"), "--reference", str(d / "ref.exr"),
               "--budgets", "8,9kB", "--iterations", "0,1,2", "-q", "-o", str(out)] + TINY)
    assert rc == 0, capsys.readouterr().err
    promised = ["report.csv", "report.md", "report.json", "rate_distortion.png", "error_vs_time.png",
                "eob_iterations.png", "crops_8x.png", "crops_9000B.png"]
    for f in promised:
        assert (out / f).is_file() and (out / f).stat().st_size > 200, f
        if f.endswith(".png"):
            assert (out / f).read_bytes()[:8] == PNG
    with open(out / "report.csv") as f:
        rows = list(csv.DictReader(f))
    assert [r["codec"] for r in rows] == ["raw"] + ["eob", "cpca", "sh", "ksvd"] * 2
    assert set(report.COLUMNS) <= set(rows[0])
    targets = {"8x": big.nbytes / 8, "9000B": 9000}
    for r in rows[1:]:
        assert r["status"].startswith("ok"), r
        assert abs(int(r["bytes"]) / targets[r["budget"]] - 1) <= 0.02 or "nearest" in r["status"], r
        assert float(r["ratio"]) == pytest.approx(big.nbytes / int(r["bytes"]))
        assert 0 < float(r["snr_db"]) < 80 and 0 < float(r["image_psnr_db"]) < 80 and float(r["psnr_vs_raw_db"]) > 0
        assert float(r["encode_s"]) > 0 and float(r["decode_s"]) > 0 and float(r["shade_ms"]) > 0
        assert r["shader"] == {"eob": "eob", "cpca": "cpca"}.get(r["codec"], "raw*")
        assert json.loads(r["config"])["id"] == r["codec"]
    rederive_rows(d, rows)
    md = (out / "report.md").read_text()
    assert md.count("\n| ") == 1 + len(rows) and "raw*" in md and "raw shader" in md
    summary = json.loads((out / "report.json").read_text())
    assert summary["object"] == "big" and not summary["failures"]
    sweep = summary["sweep"]
    assert [s["max_iter"] for s in sweep] == [0, 1, 2]
    assert [s["iterations_run"] for s in sweep] == [0, 1, 2]          # tol = 0: every iteration runs
    # The training energy of the longest run never rises (Procrustes steps are reverted if they would).
    for c in sweep[-1]["training"]:
        assert all(b <= a * (1 + 1e-9) for a, b in zip(c["energy"], c["energy"][1:]))
    assert "report.md" in capsys.readouterr().out


def rederive_rows(d, rows):
    """Every codec's row at the first budget, figure by figure from its config alone: the same
    bytes, the SNR of its decode, the PSNR of its render against the reference frame and against
    the uncompressed render (tone-mapped, over the object's pixels, as the report states)."""
    slf = io.load_slfs(d / "slf.exr")["big"]
    gb, ref = io.load_gbuffer(d / "view.exr"), io.load_frame(d / "ref.exr")
    fg = gb.object_index == gb.objects.index("big")

    def psnr(a, b):
        return psnr_db(tonemap(a)[fg], tonemap(b)[fg])

    def shade(renderer):
        with pytest.warns(UserWarning, match="small"):      # the view shows the other object too
            return renderer.render(gb)
    raw_img = shade(Renderer({"big": slf}))
    assert float(rows[0]["image_psnr_db"]) == pytest.approx(psnr(ref, raw_img), abs=1e-9)
    first = [r for r in rows[1:] if r["budget"] == rows[1]["budget"]]
    assert [r["codec"] for r in first] == ["eob", "cpca", "sh", "ksvd"]
    for r in first:
        data = slfcl.get_codec(json.loads(r["config"])).encode(slf, progress=False)
        assert len(data) == int(r["bytes"]), r
        back = slfcl.decode(data)
        assert float(r["snr_db"]) == pytest.approx(snr_db(slf.radiance[slf.mask], back.radiance[slf.mask]), abs=1e-9)
        # From the file where the codec has a shader of its own, else the decoded SLF.
        header = container.unpack(data)[0]
        own = codec_class(header).shades_codes(header)
        img = shade(Renderer({"big": data if own else back}))
        assert float(r["image_psnr_db"]) == pytest.approx(psnr(ref, img), abs=1e-9), r["codec"]
        assert float(r["psnr_vs_raw_db"]) == pytest.approx(psnr(raw_img, img), abs=1e-9), r["codec"]


def test_one_failure_is_reported_and_the_rest_comes_out(runtime, inputs, tmp_path, capsys, monkeypatch):
    from slfcl.baselines import KSVDCodec
    d, big = inputs

    def boom(self, *a, **k):
        raise RuntimeError("dictionary exploded")
    monkeypatch.setattr(KSVDCodec, "encode", boom)
    small = big.with_radiance(big.radiance)
    gb = report.atlas_view(small, "big", (17, 19))
    res = report.run_report({"big": small}, tmp_path, gbuffer=gb, codecs="eob,ksvd,cpca", budgets=[8],
                            iterations=[], params={"eob": {"n_clusters": 2, "n_exemplars": 2, "max_iter": 1},
                                                   "cpca": {"n_clusters": 4, "n_components": 2}}, progress=False)
    err = capsys.readouterr().err
    assert "ksvd at 8x failed: RuntimeError: dictionary exploded" in err
    assert len(res["failures"]) == 1 and "ksvd" in res["failures"][0]
    status = {r["codec"]: r["status"] for r in res["rows"]}
    assert status["ksvd"].startswith("failed") and status["eob"].startswith("ok") and status["cpca"].startswith("ok")
    md = (tmp_path / "report.md").read_text()
    assert "failed: RuntimeError: dictionary exploded" in md
    for f in ("report.csv", "rate_distortion.png", "error_vs_time.png", "crops_8x.png", "report.json"):
        assert (tmp_path / f).is_file(), f
    assert not (tmp_path / "eob_iterations.png").exists()       # no sweep was asked for


def test_budgets_objects_and_bad_arguments(inputs, tmp_path):
    assert report.parse_budget("30") == ("ratio", 30.0) == report.parse_budget("30x") == report.parse_budget(30)
    assert report.parse_budget("40kB") == ("bytes", 40000.0) and report.parse_budget("1.5MB") == ("bytes", 1.5e6)
    assert report.parse_budget("123B") == ("bytes", 123.0) and report.parse_budget("12:1") == ("ratio", 12.0)
    for bad in ("0.5", "-3", "abc", "kB", "nan"):
        with pytest.raises(ValueError, match="budget"):
            report.parse_budget(bad)
    slfs = io.load_slfs(inputs[0] / "slf.exr")
    assert report.choose_object(slfs)[0] == "big" and report.choose_object(slfs, "small")[0] == "small"
    with pytest.raises(ValueError, match="no object 'nope'"):
        report.choose_object(slfs, "nope")
    with pytest.raises(ValueError, match="CODEC.PARAMETER"):
        report_cli.parse_set(["max_iter=3"])
    assert report_cli.parse_set(["eob.max_iter=3", "eob.feature=log"]) == {"eob": {"max_iter": 3, "feature": "log"}}
    with pytest.raises(ValueError, match="unknown codec"):
        report.run_report(slfs, tmp_path, codecs="eob,jpeg")
    with pytest.raises(ValueError, match="needs the --gbuffer"):
        report.run_report(slfs, tmp_path, reference=np.zeros((2, 2, 3)))
    with pytest.raises(ValueError, match="codec 'eob'"):
        report.run_report(slfs, tmp_path, params={"eob": {"max_iter": -1}})


@pytest.mark.parametrize("lo,hi", [(0.21, 0.93), (0.004, 0.02), (3e3, 2e6), (1.2, 1.9)])
def test_log_axes_have_labels_that_do_not_overlap(lo, hi):
    """The plots' log x axes: at least two tick labels inside the range, none overlapping (before,
    a range under a decade labelled every minor tick: "2x10^-1 3x10^-1 ..." over each other)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from slfcl.report.plots import log_x
    fig, ax = plt.subplots(figsize=(4.5, 4.2))            # the width of one error-vs-time panel
    ax.plot(np.geomspace(lo, hi, 5), np.arange(5), "o")
    log_x(ax)
    fig.canvas.draw()
    r = fig.canvas.get_renderer()
    x0, x1 = ax.get_xlim()
    boxes = sorted((t.get_window_extent(r) for t in ax.xaxis.get_majorticklabels() + ax.xaxis.get_minorticklabels()
                    if t.get_text() and t.get_visible() and x0 <= t.get_position()[0] <= x1), key=lambda b: b.x0)
    plt.close(fig)
    assert len(boxes) >= 2, (lo, hi, len(boxes))
    assert all(a.x1 < b.x0 for a, b in zip(boxes, boxes[1:])), [(b.x0, b.x1) for b in boxes]


def test_progress_lines_without_a_terminal(inputs, tmp_path, capsys):
    """Where the progress stream is no terminal (here captured) the report and the EOB sweep
    print one plain line per step as it starts, and a line when done."""
    d, big = inputs
    report.run_report(str(d / "slf.exr"), tmp_path / "p", gbuffer=str(d / "view.exr"), codecs="sh", budgets="8,9kB",
                      iterations=(), progress=True)
    tiny = {"n_clusters": 2, "n_exemplars": 2, "train_sparsity": 4}
    report.eob_sweep(report.default_codec("eob", **tiny), big, (0, 1), progress=True)
    err = capsys.readouterr().err
    for line in ("report 1/2: sh @ 8x (elapsed ", "report 2/2: sh @ 9000B", "report: 2 encodes done in ",
                 "EOB iterations 1/2: max_iter 0", "EOB iterations 2/2: max_iter 1", "EOB iterations: 2 runs done in "):
        assert line in err, (line, err)
    report.run_report(str(d / "slf.exr"), tmp_path / "q", gbuffer=str(d / "view.exr"), codecs="sh", budgets="8",
                      iterations=(), progress=False)
    assert "report" not in capsys.readouterr().err                  # -q: nothing


def test_plot_labels_do_not_overlap_and_legends_stay_off_the_data(tmp_path):
    """error_vs_time: budget labels of close points (four codecs, five budgets, near-equal times)
    do not overlap one another, and the legend lies outside every panel; lod: the same for the cap
    labels and the legend."""
    from slfcl.report import plots
    rng = np.random.default_rng(3)
    rows = []
    for c, base in (("eob", 30), ("cpca", 29.5), ("sh", 20), ("ksvd", 29)):
        for b in (10, 20, 30, 60, 100):
            rows.append({"codec": c, "budget": f"{b}x", "bytes": 600000 // b, "status": "ok",
                         "snr_db": base - 3 * np.log(b / 10) + rng.normal(0, 0.05), "encode_s": 2 + 0.1 * rng.random(),
                         "decode_s": 0.05 + 0.001 * rng.random(), "shade_ms": 3.0 + 0.05 * rng.random(),
                         "shader": c if c in ("eob", "cpca") else "raw*",
                         "lod": [{"lod": n, "shade_ms": 3 + 0.02 * n, "single_pass_ms": 10 + 2 * n,
                                  "psnr_vs_raw_db": 30 - 10 / n - 3 * np.log(b / 10)} for n in (1, 2, 4, 8, 16, 32)]})
    for fig in (plots.error_vs_time_figure(rows, "t", {"shade_ms": 2.9}), plots.lod_figure(rows[:5], "t")):
        fig.canvas.draw()
        r = fig.canvas.get_renderer()
        axes = [ax for ax in fig.axes if ax.get_xlabel()]
        for ax in axes:
            boxes = [t.get_window_extent(r) for t in ax.texts]
            assert len(boxes) >= 5
            assert not any(a.overlaps(b) for i, a in enumerate(boxes) for b in boxes[i + 1:]), ax.get_xlabel()
        legends = fig.legends + [ax.get_legend() for ax in axes if ax.get_legend() is not None]
        assert len(legends) == 1
        lb = legends[0].get_window_extent(r)
        assert not any(lb.overlaps(ax.get_window_extent(r)) for ax in axes)
        plots._plt().close(fig)


def test_later_budgets_start_their_search_next_to_the_target():
    """start_near: the knob interpolated (on its own scale) in log size between the trials of other
    budgets around the target, else the nearest trial's, clamped to the knob's range."""
    from slfcl.report.measure import start_near
    eob = slfcl.EOBCodec()
    tr = [{"tolerance": 0.01, "bytes": 1000}, {"tolerance": 0.1, "bytes": 100}, {"tolerance": 0.5, "bytes": 40}]
    assert start_near(eob, None, tr, 316).tolerance == pytest.approx(10 ** -1.5, rel=1e-2)     # log-log
    assert start_near(eob, None, tr, 5000).tolerance == 0.01 and start_near(eob, None, tr, 10).tolerance == 0.5
    assert start_near(eob, None, [], 316) is eob
    from slfcl.baselines import CPCACodec
    cp = CPCACodec()
    got = start_near(cp, None, [{"bits": 1.0, "bytes": 1000}, {"bits": 2.0, "bytes": 4000}], 2000).bits
    assert got == pytest.approx(1.5, rel=1e-6)                               # linear knob, log size


def test_a_flat_of_equal_sizes_brackets_at_its_end_nearest_the_target():
    """start_near where several trials made the same bytes (K-SVD past its largest file; EOB's
    tolerance below the one that keeps everything): the bracket's end is the trial of the flat on
    the target's side, not the one the sort by size happens to put first (which started K-SVD's
    search at 20:1 inside the flat, and the search ended on its smallest file)."""
    from slfcl.baselines import KSVDCodec
    from slfcl.report.measure import start_near
    tr = [{"bits": 1.6, "bytes": 254912}, {"bits": 3.6, "bytes": 475904}, {"bits": 4.66, "bytes": 475904},
          {"bits": 10.5, "bytes": 475904}, {"bits": 16.0, "bytes": 475888}]
    goal = np.log(309965)
    want = 1.6 + (goal - np.log(254912)) / (np.log(475904) - np.log(254912)) * (3.6 - 1.6)
    assert start_near(KSVDCodec(), None, tr, 309965).bits == pytest.approx(want, rel=1e-12)
    eob = slfcl.EOBCodec()                                   # decreasing knob, log scale
    tr = [{"tolerance": 1e-4, "bytes": 407232}, {"tolerance": 3e-4, "bytes": 407232},
          {"tolerance": 3e-3, "bytes": 255600}, {"tolerance": 0.017, "bytes": 157952}]
    t = (np.log(300000) - np.log(255600)) / (np.log(407232) - np.log(255600))
    want = np.exp(np.log(3e-3) + t * (np.log(3e-4) - np.log(3e-3)))
    assert start_near(eob, None, tr, 300000).tolerance == pytest.approx(want, rel=1e-12)


def test_learning_runs_once_per_codec_and_the_cold_figure_adds_it(inputs, monkeypatch):
    """The first budget's cold figure: the timed encode plus the learning (a cold encode of the
    search's start less its warm re-encode), learnt once for the search, the timed encodes and
    the other budgets: K-SVD's dictionary learnt once in a report of three budgets."""
    from slfcl.baselines import ksvd
    d, big = inputs
    calls = []
    learn = ksvd.learn_dictionary
    monkeypatch.setattr(ksvd, "learn_dictionary", lambda *a, **k: calls.append(1) or learn(*a, **k))
    codecs = {"ksvd": report.default_codec("ksvd", n_atoms=16, sparsity=3)}
    rows, _ = report.measure_codecs(big, "big", codecs, [("ratio", 8.0), ("ratio", 12.0), ("bytes", 9000.0)],
                                    progress=False, repeat=1)
    assert len(calls) == 1
    first = next(r for r in rows if r["budget"] == "8x")
    assert first["encode_cold"] and first["learn_s"] >= 0 and first["encode_s"] >= first["learn_s"]
    assert all(not r["encode_cold"] and "learn_s" not in r for r in rows if r is not first)
    assert all(r["status"].startswith("ok") for r in rows), [r["status"] for r in rows]


def test_one_image_psnr_for_the_report_and_the_judge(rng):
    """measure.image_psnr, which both harnesses use: over the foreground only, a one-channel
    image compared as grey with a three-channel one, views pooled into one mean squared error,
    nan without foreground pixels; exposure scales before the tone map."""
    from slfcl.report.measure import image_psnr
    h, w = int(rng.integers(5, 17)), int(rng.integers(5, 17))
    ref = rng.random((h, w, 3)).astype(np.float32)
    grey = rng.random((h, w, 1)).astype(np.float32)
    fg = rng.random((h, w)) < 0.6
    noisy = ref + np.where(fg[..., None], 0, 5.0).astype(np.float32)      # background errors do not count
    assert image_psnr(ref, noisy, fg) == np.inf
    want = psnr_db(tonemap(ref)[fg], tonemap(np.repeat(grey, 3, axis=-1))[fg])
    assert image_psnr(ref, grey, fg) == pytest.approx(want, abs=1e-12)
    assert image_psnr(grey, ref, fg) == pytest.approx(want, abs=1e-12)
    other = rng.random((h, w, 3)).astype(np.float32)
    fg2 = ~fg
    pooled = psnr_db(np.concatenate([tonemap(ref, 2.0)[fg], tonemap(ref, 2.0)[fg2]]),
                     np.concatenate([tonemap(other, 2.0)[fg], tonemap(grey.repeat(3, -1), 2.0)[fg2]]))
    assert image_psnr([ref, ref], [other, grey], [fg, fg2], exposure=2.0) == pytest.approx(pooled, abs=1e-12)
    assert np.isnan(image_psnr(ref, other, np.zeros((h, w), bool)))


def test_json_safe_writes_what_json_cannot_hold():
    from slfcl.report.plots import json_safe
    got = json_safe({1: (np.float32(0.5), np.int64(3), np.bool_(True), float("inf"), float("nan")), "p": Path("x")})
    assert json.loads(json.dumps(got)) == {"1": [0.5, 3, True, "inf", "nan"], "p": "x"}
    assert type(got["1"][1]) is int and type(got["1"][2]) is bool


def test_processes_give_the_rows_of_one_process(inputs, tmp_path):
    """slfcl report's default runs the codecs in two processes: the same files and figures as one
    process (timings aside), the codecs split by cost, the notes saying so."""
    d, big = inputs
    params = {"eob": {"n_clusters": 2, "n_exemplars": 2, "train_sparsity": 4, "max_iter": 2},
              "cpca": {"n_clusters": 4, "n_components": 2}}
    kw = dict(gbuffer=str(d / "view.exr"), reference=str(d / "ref.exr"), codecs="eob,cpca,sh", budgets="8,9kB",
              iterations=(0, 1), params=params, progress=False)
    one = report.run_report(str(d / "slf.exr"), tmp_path / "one", jobs=1, **kw)
    two = report.run_report(str(d / "slf.exr"), tmp_path / "two", jobs=2, **kw)
    assert one["groups"] == [["eob", "cpca", "sh"]] and two["groups"] == [["eob"], ["cpca", "sh"]]
    keys = ("codec", "budget", "bytes", "snr_db", "image_psnr_db", "psnr_vs_raw_db", "config", "status")
    assert [tuple(r[k] for k in keys) for r in one["rows"]] == [tuple(r[k] for k in keys) for r in two["rows"]]
    assert [(s["max_iter"], s["bytes"], s["snr_db"]) for s in one["sweep"]] == \
        [(s["max_iter"], s["bytes"], s["snr_db"]) for s in two["sweep"]]
    assert "measured in 2 processes at once (eob | cpca, sh)" in (tmp_path / "two" / "report.md").read_text()
    assert "processes at once" not in (tmp_path / "one" / "report.md").read_text()
    assert report.codec_groups(["sh", "cpca", "ksvd", "eob"], 2, True) == [["eob"], ["ksvd", "sh", "cpca"]]
    assert report.codec_groups(["eob", "cpca"], 4, False) == [["eob"], ["cpca"]]
    with pytest.raises(ValueError, match="jobs"):
        report.run_report(str(d / "slf.exr"), tmp_path / "bad", jobs=-1, **kw)
    assert not (tmp_path / "bad").exists()


def test_a_captured_input_states_its_own_noise(tmp_path):
    """With the capture's variance the report says what the input's noise alone costs in SNR (the
    figure a codec that leaves the noise out scores near), in the notes, the raw row and the plot."""
    slf = glossy_slf(9, 10, 6, 6, seed=5)
    rng = np.random.default_rng(2)
    var = ((0.1 * slf.radiance + 1e-3) ** 2).astype(np.float32)
    noisy = slf.with_radiance(np.maximum(slf.radiance + rng.normal(size=var.shape) * np.sqrt(var), 0).astype(np.float32))
    noisy.variance = var
    res = report.run_report({"obj": noisy}, tmp_path / "n", codecs="sh", budgets=[8], iterations=(), progress=False)
    m = noisy.mask
    want = 10 * np.log10(np.sum(noisy.radiance[m].astype(np.float64) ** 2) / np.sum(var[m].astype(np.float64)))
    assert res["raw"]["noise_snr_db"] == pytest.approx(want, rel=1e-12)
    assert f"that noise alone (the capture's variance) is at {want:.2f} dB" in (tmp_path / "n" / "report.md").read_text()
    quiet = report.run_report({"obj": slf}, tmp_path / "c", codecs="sh", budgets=[8], iterations=(), progress=False)
    assert quiet["raw"]["noise_snr_db"] is None
    assert "that noise alone" not in (tmp_path / "c" / "report.md").read_text()
