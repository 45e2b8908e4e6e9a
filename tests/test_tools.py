"""The tools whose figures the README quotes, run end to end on small data: what they print is
what the library computes when called directly.

tools/bench_budgets.py: a 6 x 6-texel object; every printed size and SNR ("reach" on the clean
object, "converged" on its noisy copy against the clean one) equals slfcl.rate's file of the same
budget, decoded and measured here, the noisy input made as the tool's docstring says.

tools/bench_codec.py: a 12 x 12-texel scene, at a tolerance and searched to an SNR: its bytes,
ratio and SNR are those of EOBCodec (and slfcl.rate.encode_to_snr) called directly.

tools/bench_variance.py: builtin:spheres at 4 texels, 2 x 2 directions, 2 and 6 spp (Mitsuba):
its quantiles of real / predicted error are those of two captures made here with independent
seeds, the prediction their summed variances.

tools/bench_compare.py: a small SLF file and a view of it (the report's codecs at small
settings): its SNR and image-PSNR differences are those of each codec's file at each budget
(slfcl.rate) measured here, images by the float64 shading twins.

tools/bench_images.py: its scene pair replaced by the small synthetic pair of test_judge (a noisy
input and its clean twin), the report's codecs at small settings, the denoiser by a deterministic
stand-in; every printed table cell and summary figure (raw and denoised) equals slfcl.report.judge's
own, run here on the same data (at equal knowledge, with the noise-blind rows, the per-object
table too), and the JSON it writes holds the same rows."""
import importlib.util
import json
import re
from pathlib import Path

import numpy as np
import pytest

from slfcl import metrics, rate
from slfcl.report import judge

ROOT = Path(__file__).resolve().parents[1]


def _tool(name):
    spec = importlib.util.spec_from_file_location(f"tool_{name}", ROOT / "tools" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _tables(text):
    """{section title: (table rows as cell lists, {summary key: printed value})} of the tool's output."""
    out = {}
    for part in re.split(r"^### ", text, flags=re.M)[1:]:
        title, _, body = part.partition("\n")
        first = next(b for b in body.split("\n\n") if b.lstrip().startswith("| codec"))   # the main table
        rows = [[c.strip() for c in ln.strip().strip("|").split("|")] for ln in first.strip().splitlines()
                if ln.startswith("| ") and not ln.startswith("| codec")]
        summ = dict(re.findall(r"^(eob\w*@?\d*|best_other@\d+|(?:encode|search)_vs_cpca@\d+): (\S+(?: \(noise-blind\))?)", body, flags=re.M))
        out[title.strip()] = (rows, summ)
    return out


@pytest.fixture
def small_world(monkeypatch):
    from slfcl.report import measure
    import slfcl.denoise
    from test_judge import SMALL, _smoothed, _view, noisy_pair
    noisy, clean = noisy_pair()
    gb = _view(list(clean))
    calls = []

    def pair(scene, cache_dir, **kw):
        calls.append((scene, kw))
        return {"input": noisy, "converged": clean, "gbuffer": gb,
                "settings": dict(scene=scene, seed=0, ref_seed=1, **kw)}

    monkeypatch.setattr(judge, "scene_pair", pair)
    monkeypatch.setattr(measure, "REPORT_DEFAULTS", SMALL)
    monkeypatch.setattr(slfcl.denoise, "denoise_slf", _smoothed)
    return noisy, clean, gb, calls


def test_bench_images_prints_what_judge_computes(small_world, capsys, tmp_path):
    noisy, clean, gb, calls = small_world
    tool = _tool("bench_images")
    out_json = tmp_path / "out.json"
    assert tool.main(["--scenes", "spheres", "--ratios", "10", "--both", "--repeat", "1", "-q",
                      "--spp", "4", "--ref-spp", "64", "--cache", str(tmp_path), "--json", str(out_json)]) == 0
    text = capsys.readouterr().out
    assert [c[0] for c in calls] == ["builtin:spheres"] and calls[0][1]["spp"] == 4 and calls[0][1]["ref_spp"] == 64
    printed = _tables(text)
    assert list(printed) == ["builtin:spheres, raw input", "builtin:spheres, denoised input (OIDN RTLightmap)"]
    saved = json.loads(out_json.read_text())
    for title, dn in zip(printed, (False, True)):
        want = judge.judge(noisy, clean, gb, codecs=judge.CODECS, ratios=(10,), denoise=dn, repeat=1, progress=False)
        rows, summ = printed[title]
        assert len(rows) == len(want["rows"]) == (1 + dn) + len(judge.CODECS) + len(judge.BLIND)
        assert [r["codec"] for r in want["rows"][1 + dn + len(judge.CODECS):]] == \
            [judge.BLIND_LABEL.format(c) for c in judge.CODECS if c in judge.BLIND]
        for got, w in zip(rows, want["rows"]):
            # codec, ratio, bytes, real ratio, image PSNR, SNR vs conv, SNR vs input, SNR vs conv in the
            # transfer (not the timings), shader, status
            expect = [w["codec"], f"{w['ratio_target']}:1", judge.fmt(w["bytes"]), judge.fmt(w["ratio"], 1),
                      judge.fmt(w["image_psnr_db"]), judge.fmt(w["snr_conv_db"]), judge.fmt(w["snr_input_db"]),
                      judge.fmt(w["snr_conv_transfer_db"])]
            assert got[:8] == expect, (title, got, expect)
            assert got[11] == w["shader"] and got[12] == w["status"].replace("|", "/"), (got, w["status"])
        assert judge.object_table(want["rows"]) in text
        # Timings differ run to run: encode_ and search_vs_cpca are checked for presence and sign, the rest exactly.
        timing = {k for k in want["summary"] if k.startswith(("encode_vs_cpca@", "search_vs_cpca@"))}
        assert timing == {k for k in summ if k.startswith(("encode_vs_cpca@", "search_vs_cpca@"))} and timing, (summ, want["summary"])
        assert {k.split("@")[0] for k in timing} == {"encode_vs_cpca", "search_vs_cpca"}
        assert all(float(summ[k]) > 0 for k in timing)
        figures = {k: judge.fmt(v) for k, v in want["summary"].items() if k != "why" and k not in timing}
        assert {k: v for k, v in summ.items() if k not in timing} == figures, (summ, figures)
        assert summ["eob_minus_best_other_db@10"] not in ("-", None)
        rec = saved[f"builtin:spheres {'denoised' if dn else 'raw'}"]
        assert [(r["codec"], r["bytes"]) for r in rec["rows"]] == [(r["codec"], r["bytes"]) for r in want["rows"]]
        assert np.allclose([r["image_psnr_db"] for r in rec["rows"]], [r["image_psnr_db"] for r in want["rows"]],
                           rtol=0, atol=1e-9)


def test_bench_images_hands_a_codec_its_settings(small_world, capsys, tmp_path):
    tool = _tool("bench_images")
    out_json = tmp_path / "out.json"
    assert tool.main(["--scenes", "spheres", "--ratios", "10", "--codecs", "eob", "--set", "eob.block=2", "--repeat",
                      "1", "-q", "--spp", "4", "--ref-spp", "64", "--cache", str(tmp_path), "--json", str(out_json)]) == 0
    rows = json.loads(out_json.read_text())["builtin:spheres raw"]["rows"]
    eob = [r for r in rows if r["codec"] == "eob"]
    assert len(eob) == 1 and not eob[0]["status"].startswith("failed"), eob
    # The judge's knowledge stays (gamma 1/3), the setting is added; a file of blocks shades from its
    # codes (slfcl.eob.codec.EOBSegments).
    assert all(c["block"] == 2 and abs(c["gamma"] - 1 / 3) < 1e-12 for c in eob[0]["config"].values())
    assert eob[0]["shader"] == "eob"
    with pytest.raises(SystemExit):
        tool.main(["--set", "block=2"])


def test_bench_budgets_prints_what_rate_and_metrics_compute(capsys):
    import slfcl
    from threadpoolctl import threadpool_limits
    from slfcl.synthetic import glossy_slf
    tool = _tool("bench_budgets")
    tool.main(["--texels", "6", "--codecs", "eob,cpca,sh,ksvd", "--reach", "10", "--ratios", "10", "--noise", "0.1"])
    text = capsys.readouterr().out
    clean = glossy_slf(6, 6, 16, 16, seed=0)
    rms = float(np.sqrt(np.mean(clean.radiance.astype(np.float64) ** 2)))
    noise = np.random.default_rng(1).normal(0, 0.1 * rms, clean.radiance.shape)
    # As the tool makes it, its name included (the header's length, so the file's, holds the name).
    noisy = slfcl.SurfaceLightField(np.maximum(clean.radiance + noise, 0).astype(np.float32),
                                    atlas_shape=clean.atlas_shape, mask=clean.mask, name="noisy")
    m = clean.mask
    head = re.search(r"noisy input SNR vs clean (\S+) dB", text)
    assert head and head.group(1) == f"{metrics.snr_db(clean.radiance[m], noisy.radiance[m]):.2f}"
    lines = re.findall(r"^(reach|converged) (\w+) +(\d+):1 bytes +(\d+) \( *(\S+) %\) SNR(?:_vs_clean)? +(\S+) dB",
                       text, flags=re.M)
    assert [(k, c) for k, c, *_ in lines] == [(k, c) for c in ("eob", "cpca", "sh", "ksvd") for k in ("reach", "converged")]
    got = {}
    with threadpool_limits(1, "blas"):
        for kind, name, ratio, nbytes, pct, snr in lines:
            src = clean if kind == "reach" else noisy
            target = src.nbytes // int(ratio)
            data, _, _ = rate.encode_to_size(slfcl.get_codec({"id": name}), src, target)
            back = slfcl.decode(data)
            assert int(nbytes) == len(data), (kind, name)
            assert pct == f"{100 * (len(data) / target - 1):+.1f}", (kind, name)
            got[kind, name] = metrics.snr_db(clean.radiance[m], back.radiance[m])
            assert snr == f"{got[kind, name]:.2f}", (kind, name)
    # EOB's margin over each other codec, per measurement: from the same files.
    diffs = re.findall(r"^eob_minus_(\w+) (reach|converged)@10 (\S+) dB", text, flags=re.M)
    assert sorted((c, k) for c, k, _ in diffs) == sorted((c, k) for c in ("cpca", "sh", "ksvd") for k in ("reach", "converged"))
    for other, kind, d in diffs:
        assert d == f"{got[kind, 'eob'] - got[kind, other]:+.2f}", (other, kind)


def test_bench_budgets_gives_every_codec_the_transfer_and_eob_its_settings(capsys):
    import slfcl
    from slfcl.baselines import CPCACodec
    from slfcl.eob import EOBCodec
    from slfcl.synthetic import glossy_slf
    tool = _tool("bench_budgets")
    tool.main(["--texels", "8", "--codecs", "eob,cpca", "--reach", "10", "--ratios", "", "--gamma", "1",
               "--set", "eob.block=2", "--set", "eob.n_clusters=1"])
    text = capsys.readouterr().out
    eob, cpca = EOBCodec(gamma=1.0, block=2, n_clusters=1), CPCACodec(gamma=1.0)
    assert f"eob: {eob!r}" in text and f"cpca: {cpca!r}" in text
    clean = glossy_slf(8, 8, 16, 16, seed=0)
    for name, codec in (("eob", eob), ("cpca", cpca)):
        data, _, _ = rate.encode_to_size(codec, clean, clean.nbytes // 10)
        assert re.search(rf"^reach {name} +10:1 bytes +{len(data)} ", text, flags=re.M), name
    with pytest.raises(SystemExit):
        tool.main(["--set", "eob.block=9"])


@pytest.mark.parametrize("mode", [["--tolerance", "0.03"], ["--snr", "30"]])
def test_bench_codec_prints_what_the_codec_makes(capsys, mode):
    import slfcl
    from slfcl.synthetic import glossy_slf
    tool = _tool("bench_codec")
    opts = dict(n_clusters=2, n_exemplars=2, train_sparsity=4, max_iter=2)
    tool.main(["--side", "12", "--m", "8", "--clusters", "2", "--exemplars", "2", "--sparsity", "4", "--max-iter", "2",
               *mode])
    got = dict(re.findall(r"^(bytes|ratio|snr_db|tolerance): (\S+)", capsys.readouterr().out, flags=re.M))
    slf = glossy_slf(12, 12, 8, 8, seed=0)
    if mode[0] == "--tolerance":
        codec = slfcl.EOBCodec(tolerance=0.03, **opts)
        data = codec.encode(slf, progress=False)
        assert "tolerance" not in got
    else:
        data, codec, _ = rate.encode_to_snr(slfcl.EOBCodec(tolerance=0.05, **opts), slf, 30.0, tol_db=0.1)   # the tool's start
        assert got["tolerance"] == f"{codec.tolerance:.5g}"
    back = slfcl.decode(data)
    assert int(got["bytes"]) == len(data)
    assert got["ratio"] == f"{slf.nbytes / len(data):.1f}"
    assert got["snr_db"] == f"{metrics.snr_db(slf.radiance[slf.mask], back.radiance[slf.mask]):.2f}"


def test_bench_variance_prints_what_two_independent_captures_give(mitsuba_extra, capsys):
    from slfcl.capture import capture_slf, load_scene
    tool = _tool("bench_variance")
    tool.main(["--texels", "4", "--angular", "2x2", "--low", "2", "--high", "6"])
    got = dict(re.findall(r"^(\w+): (.+)$", capsys.readouterr().out, flags=re.M))
    scene = load_scene("builtin:spheres", texels=4)
    low = capture_slf(scene, angular=(2, 2), spp=2, seed=1, progress=False)
    high = capture_slf(scene, angular=(2, 2), spp=6, seed=2, progress=False)
    assert all(s.meta["seed"] == 1 for s in low.values()) and all(s.meta["seed"] == 2 for s in high.values())
    assert set(got) == {f"{k}_{f}" for k in low for f in ("texels", "error_over_variance_median",
                                                           "error_over_variance_q10_q90")}
    for k in low:
        m = low[k].mask
        real = np.sum((low[k].radiance[m].astype(np.float64) - high[k].radiance[m]) ** 2, axis=(1, 2, 3))
        pred = np.sum(low[k].variance[m].astype(np.float64) + high[k].variance[m], axis=(1, 2, 3))
        q10, q50, q90 = np.quantile(real / np.maximum(pred, 1e-30), [0.1, 0.5, 0.9])
        assert got[f"{k}_texels"] == str(int(m.sum()))
        assert got[f"{k}_error_over_variance_median"] == f"{q50:.3f}"
        assert got[f"{k}_error_over_variance_q10_q90"] == f"{q10:.3f} {q90:.3f}"


@pytest.mark.filterwarnings("ignore:objects .* have no light field")
def test_bench_compare_prints_what_the_files_give(monkeypatch, capsys, tmp_path):
    import slfcl
    from slfcl import io
    from slfcl.metrics import psnr_db, tonemap
    from slfcl.render import Renderer
    from slfcl.report import measure
    from slfcl.synthetic import glossy_slf
    from test_judge import SMALL, _view
    monkeypatch.setattr(measure, "REPORT_DEFAULTS", SMALL)
    slf = glossy_slf(11, 13, 6, 6, seed=2, highlight=5.0, invalid_fraction=0.1)
    slf.name = "obj"
    io.save_slfs(tmp_path / "in.exr", {"obj": slf})
    gb = _view(["obj", "other"])
    io.save_gbuffer(tmp_path / "view.exr", gb)
    tool = _tool("bench_compare")
    tool.main(["--slf", str(tmp_path / "in.exr"), "--gbuffer", str(tmp_path / "view.exr"), "--budgets", "10,20",
               "--codecs", "eob,cpca,sh", "--repeat", "1"])
    got = dict(re.findall(r"^(eob_minus_\w+): (\S+)$", capsys.readouterr().out, flags=re.M))
    slf = io.load_slfs(tmp_path / "in.exr")["obj"]
    gb = io.load_gbuffer(tmp_path / "view.exr")
    fg = gb.object_index == gb.objects.index("obj")
    raw = Renderer({"obj": slf}).reference(gb)
    snr, img = {}, {}
    for c in ("eob", "cpca", "sh"):
        seen = []                      # the report's search at each budget starts from the earlier budgets' trials
        for ratio in (10, 20):
            target = int(round(slf.nbytes / ratio))
            codec = measure.start_near(measure.default_codec(c), slf, seen, target)
            data, _, trials = rate.encode_to_size(codec, slf, target, rel_tol=0.02)
            seen += trials
            back = slfcl.decode(data)
            snr[c, ratio] = metrics.snr_db(slf.radiance[slf.mask], back.radiance[slf.mask])
            shaded = Renderer({"obj": data if c != "sh" else back}).reference(gb)
            img[c, ratio] = psnr_db(tonemap(raw)[fg], tonemap(shaded)[fg])
    for other in ("cpca", "sh"):
        want = np.mean([snr["eob", r] - snr[other, r] for r in (10, 20)])
        assert got[f"eob_minus_{other}_db"] == f"{want:.2f}", other
    assert got["eob_minus_ksvd_db"] == "nan"                 # not compared here
    want = np.mean([img["eob", r] - img["cpca", r] for r in (10, 20)])
    assert got["eob_minus_cpca_image_db"] == f"{want:.2f}"
