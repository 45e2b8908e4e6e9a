"""slfcl.report.judge: codecs at equal bytes judged against a converged reference. Runs on a small
synthetic scene (two objects, a noisy input and its clean "converged" twin): every codec's row
re-derived independently (the row's config encodes the row's given input again to the row's
bytes; the float64 shading twin and numpy metrics give its figures), with and without a
(deterministic, substituted) denoiser; the summary's rules; the captured pair's seeds and sample
counts (Mitsuba, a tiny scene). The noisy input records its variance, so every codec's
noise-aware path (equal knowledge, the default) is what is re-derived; the noise-blind rows too."""
import math

import numpy as np
import pytest

from slfcl import SurfaceLightField, decode, get_codec
from slfcl.gbuffer import GBuffer
from slfcl.render import Renderer
from slfcl.report.judge import (BLIND, BLIND_LABEL, CODECS, KNOWLEDGE, TRANSFER_GAMMA, common_texels, judge, object_table,
                                scene_pair, summary, table)
from slfcl.synthetic import glossy_slf


def _view(names, h=37, w=41):
    """A view showing each object on its own band of columns, uv sweeping its atlas."""
    y, x = np.mgrid[0:h, 0:w]
    obj = np.where(x < w // 2, 0, 1).astype(np.int32)
    obj[:3] = -1                                        # some background
    uv = np.stack([((x % (w // 2)) + 0.5) / (w // 2), (y + 0.5) / h], axis=-1)
    th = np.radians(70) * (y / h)
    d = np.stack([np.sin(th) * np.cos(x * 0.3), np.sin(th) * np.sin(x * 0.3), np.cos(th)], axis=-1)
    return GBuffer(obj, uv, d, list(names))


def noisy_pair():
    """({object: noisy SLF}, {object: clean SLF}): two small glossy objects, Gaussian noise whose
    per-cell variance "a" records (as a capture does)."""
    clean = {"a": glossy_slf(11, 13, 4, 4, seed=1, highlight=5.0, invalid_fraction=0.1),
             "b": glossy_slf(7, 9, 4, 4, seed=2, highlight=5.0)}
    rng = np.random.default_rng(3)
    noisy = {}
    for k, s in clean.items():
        s.name = k
        sd = 0.2 * s.radiance[s.mask].std()
        r = np.maximum(s.radiance + rng.normal(0, sd, s.radiance.shape), 0)
        r[~s.mask] = 0
        var = np.where(s.mask[:, None, None, None], sd * sd, 0.0).astype(np.float32) * np.ones_like(r)
        # "b" records none (an SLF from another renderer): codecs told "variance" code it as it is.
        noisy[k] = s.with_radiance(r.astype(np.float32), var.astype(np.float32) if k == "a" else None)
    return noisy, clean


@pytest.fixture(scope="module")
def scene():
    noisy, clean = noisy_pair()
    return noisy, clean, _view(list(clean))


@pytest.fixture(scope="module")
def result(scene):
    noisy, clean, gb = scene
    return judge(noisy, clean, gb, codecs=("sh", "cpca"), ratios=(10, 1000), progress=False, repeat=1)


# The float32 kernels against the float64 twin: image PSNRs agree to 4e-7 dB (measured here);
# 2 % of the noisy input mixed into the reference moves one by 0.005 dB.
PSNR_TOL = 1e-4
# Small settings of every codec, so that a judge run of all four takes seconds.
SMALL = {"eob": dict(n_clusters=2, n_exemplars=2, train_sparsity=4, max_iter=2),
         "cpca": dict(n_clusters=2), "ksvd": dict(n_atoms=12)}


def _psnr_numpy(a, b, fg):
    def srgb(x):
        x = np.clip(x.astype(np.float64), 0, 1)
        return np.where(x <= 0.0031308, 12.92 * x, 1.055 * x ** (1 / 2.4) - 0.055)
    return 10 * math.log10(1.0 / np.mean((srgb(a)[fg] - srgb(b)[fg]) ** 2))


def test_image_psnr_and_snr_recomputed_independently(scene, result):
    noisy, clean, gb = scene
    row = next(r for r in result["rows"] if r["codec"] == "sh" and r["ratio_target"] == 10)
    assert row["status"] == "ok", row["status"]
    # The same files again from the configs the rate search chose, decoded, shaded by the float64 twin.
    back = {k: decode(get_codec(row["config"][k]).encode(noisy[k], progress=False)) for k in noisy}
    assert row["bytes"] == sum(len(get_codec(row["config"][k]).encode(noisy[k], progress=False)) for k in noisy)
    fg = gb.object_index >= 0
    ref_img = Renderer(clean).reference(gb)
    img = Renderer(back).reference(gb)
    assert row["image_psnr_db"] == pytest.approx(_psnr_numpy(ref_img, img, fg), abs=PSNR_TOL)
    a = np.concatenate([clean[k].radiance[clean[k].mask].astype(np.float64).ravel() for k in clean])
    b = np.concatenate([back[k].radiance[clean[k].mask].astype(np.float64).ravel() for k in clean])
    assert row["snr_conv_db"] == pytest.approx(10 * math.log10((a * a).sum() / ((a - b) ** 2).sum()), abs=1e-6)
    raw = next(r for r in result["rows"] if r["codec"] == "input")
    assert raw["image_psnr_db"] == pytest.approx(_psnr_numpy(ref_img, Renderer(noisy).reference(gb), fg), abs=PSNR_TOL)
    assert raw["bytes"] == sum(s.nbytes for s in noisy.values()) and raw["snr_input_db"] == math.inf


def test_every_codec_and_ratio_has_a_row_and_an_unreachable_budget_says_so(result):
    rows = result["rows"]
    per = ["sh", "cpca", BLIND_LABEL.format("sh"), BLIND_LABEL.format("cpca")]
    assert [(r["codec"], r["ratio_target"]) for r in rows] == \
        [("input", 1)] + [(c, 10) for c in per] + [(c, 1000) for c in per]
    far = [r for r in rows if r["ratio_target"] == 1000]
    for r in far:                      # 1000:1 of a few hundred texels: smaller than any file can be
        assert r["status"].startswith("budget not reached: nearest"), r["status"]
        assert r["bytes"] > 0 and "%" in r["status"]
    assert "| sh | 10:1 |" in table(rows)


def test_a_failing_codec_is_one_row(scene):
    noisy, clean, gb = scene

    class Broken:
        codec_id = "broken"

        def get_config(self):
            return {"id": "broken"}

    res = judge(noisy, clean, gb, codecs={"broken": Broken()}, ratios=(10,), progress=False, repeat=1)
    assert res["rows"][-1]["codec"] == "broken" and res["rows"][-1]["status"].startswith("failed: ValueError")


def test_summary_compares_eob_with_the_best_other_within_budget():
    def row(codec, ratio, psnr, status="ok", encode_s=None, search_s=None):
        return {"codec": codec, "ratio_target": ratio, "image_psnr_db": psnr, "status": status, "ratio": ratio,
                "encode_s": encode_s, "search_s": search_s}
    rows = [row("input", 1, 30.0), row("eob", 20, 31.5, encode_s=6.0, search_s=10.0),
            row("cpca", 20, 30.5, encode_s=1.5, search_s=4.0), row("sh", 20, 29.0),
            row("ksvd", 20, 33.0, "budget not reached: nearest a 900 B for 500 B (+80 %)"),
            row("eob", 50, 25.0, "budget not reached: nearest a 300 B for 200 B (+50 %)"), row("cpca", 50, 28.0)]
    s = summary(rows)
    assert s["eob_minus_best_other_db@20"] == pytest.approx(1.0) and s["best_other@20"] == "cpca"
    assert s["eob_minus_best_other_db@50"] is None and "missed the 50:1 budget" in s["why"]["eob_minus_best_other_db@50"]
    assert "eob_minus_best_other_db@100" not in s
    # Encode time over CPCA's only where both reached the budget (EOB missed 50:1).
    assert s["encode_vs_cpca@20"] == pytest.approx(4.0) and "encode_vs_cpca@50" not in s
    assert s["search_vs_cpca@20"] == pytest.approx(2.5) and "search_vs_cpca@50" not in s
    assert s["eob20_minus_lowspp_input_db"] == pytest.approx(1.5) and s["eob20_beats_lowspp_input"] is True
    # With a denoised input the comparison is still against the noisy low-spp capture.
    s = summary([row("noisy input", 1, 32.0)] + rows)
    assert s["eob20_minus_lowspp_input_db"] == pytest.approx(-0.5) and s["eob20_beats_lowspp_input"] is False


def test_common_texels_and_bad_input(scene):
    noisy, clean, gb = scene
    other = {k: SurfaceLightField(s.radiance.copy(), s.texels, s.atlas_shape, s.mask.copy(), name=k)
             for k, s in clean.items()}
    other["a"].mask[np.flatnonzero(other["a"].mask)[:3]] = False
    a, b, dropped = common_texels(noisy, other)
    assert dropped == 3 and np.array_equal(a["a"].mask, b["a"].mask) and not a["a"].radiance[~a["a"].mask].any()
    assert a["b"] is noisy["b"]
    with pytest.raises(ValueError, match="objects"):
        common_texels({"a": noisy["a"]}, clean)
    with pytest.raises(ValueError, match="do not share"):
        common_texels({"a": noisy["a"], "b": noisy["a"]}, clean)
    with pytest.raises(ValueError, match="G-buffer shows"):
        judge(noisy, clean, _view(["a", "c"]), codecs=("sh",), ratios=(10,), progress=False)
    with pytest.raises(ValueError, match="ratios"):
        judge(noisy, clean, gb, codecs=("sh",), ratios=(0.5,), progress=False)


def _snr_numpy(ref, test):
    a = np.concatenate([ref[k].radiance[ref[k].mask].astype(np.float64).ravel() for k in ref])
    b = np.concatenate([test[k].radiance[ref[k].mask].astype(np.float64).ravel() for k in ref])
    return 10 * math.log10((a * a).sum() / ((a - b) ** 2).sum())


def _rederive(rows, given, clean, gb):
    """Every codec row from its config alone: the row's given input encoded again gives the row's
    bytes; its decode and its image (the float64 twin; EOB and CPCA shaded from their codes) give
    the row's SNRs and image PSNR."""
    fg = gb.object_index >= 0
    ref_img = Renderer(clean).reference(gb)
    seen = set()
    for row in rows:
        if row["codec"] in ("input", "noisy input"):
            continue
        assert row["status"].startswith("ok"), (row["codec"], row["status"])
        files = {k: get_codec(row["config"][k]).encode(given[k], progress=False) for k in given}
        assert row["bytes"] == sum(len(f) for f in files.values()), row["codec"]
        assert row["ratio"] == pytest.approx(sum(s.nbytes for s in given.values()) / row["bytes"], rel=1e-12)
        back = {k: decode(f) for k, f in files.items()}
        assert row["snr_input_db"] == pytest.approx(_snr_numpy(given, back), abs=1e-6), row["codec"]
        assert row["snr_conv_db"] == pytest.approx(_snr_numpy(clean, back), abs=1e-6), row["codec"]
        shaded = files if row["shader"] != "raw*" else back
        base = row["codec"].split(" ")[0]
        # CPCA's shader sums codes linearly: a CPCA file in the transfer is shaded from its decode.
        linear_cpca = base == "cpca" and all(row["config"][k]["gamma"] == 1.0 for k in given)
        assert (row["shader"] == "raw*") == (base in ("sh", "ksvd") or not linear_cpca and base == "cpca"), \
            (row["codec"], row["shader"])
        img = Renderer(shaded).reference(gb)
        assert row["image_psnr_db"] == pytest.approx(_psnr_numpy(ref_img, img, fg), abs=PSNR_TOL), row["codec"]
        assert row["snr_conv_transfer_db"] == pytest.approx(_snr_transfer_numpy(clean, back), abs=1e-6), row["codec"]
        for k in given:
            assert row["objects"][k]["snr_conv_db"] == pytest.approx(_snr_numpy({k: clean[k]}, {k: back[k]}), abs=1e-6)
        seen.add(row["codec"])
    assert seen == set(CODECS) | {BLIND_LABEL.format(c) for c in CODECS if c != "eob"}


def _snr_transfer_numpy(ref, test, g=1 / 3):
    """The SNR in the cube-root transfer, from its definition (offset: 1 % of each object's mean)."""
    num = den = 0.0
    for k in ref:
        m = ref[k].mask
        a = ref[k].radiance[m].astype(np.float64)
        b = np.maximum(test[k].radiance[m].astype(np.float64), 0)
        e = 0.01 * a.mean()
        ya, yb = (a + e) ** g - e ** g, (b + e) ** g - e ** g
        num += (ya * ya).sum()
        den += ((ya - yb) ** 2).sum()
    return 10 * math.log10(num / den)


def _knows(row, given, equal):
    """The row's codec was told what every codec is told: EOB's transfer and the variance (or,
    a noise-blind row, nothing)."""
    for k in given:
        cfg = row["config"][k]
        if row["codec"] == "eob" or equal:
            assert cfg["gamma"] == pytest.approx(TRANSFER_GAMMA, abs=0) and cfg["noise"] == "variance", (row["codec"], cfg)
        else:
            assert cfg["gamma"] == 1.0 and cfg["noise"] == "off", (row["codec"], cfg)


def test_every_codec_row_is_re_derived_from_its_config_and_the_given_input(scene):
    """EOB included: a judge that gave one codec other data (the converged SLFs, say) than the
    others would give rows no encode of the input reproduces."""
    noisy, clean, gb = scene
    res = judge(noisy, clean, gb, codecs=CODECS, params=SMALL, ratios=(10,), progress=False, repeat=1)
    blind = [BLIND_LABEL.format(c) for c in CODECS if c != "eob"]
    assert [r["codec"] for r in res["rows"]] == ["input", *CODECS, *blind]
    _rederive(res["rows"], noisy, clean, gb)
    for r in res["rows"][1:]:
        _knows(r, noisy, "noise-blind" not in r["codec"])
    # The summary of these real rows (each checked above): EOB minus the best of the others.
    psnr = {r["codec"]: r["image_psnr_db"] for r in res["rows"]}
    best = max(("cpca", "sh", "ksvd", *blind), key=psnr.get)
    assert res["summary"]["best_other@10"] == best
    assert res["summary"]["eob_minus_best_other_db@10"] == pytest.approx(psnr["eob"] - psnr[best], abs=1e-12)
    raw = res["rows"][0]
    assert raw["snr_conv_db"] == pytest.approx(_snr_numpy(clean, noisy), abs=1e-6)


def _smoothed(slf, progress=True, **opts):
    """A deterministic stand-in for the denoiser: each HRDF half-way to its mean over directions."""
    r = slf.radiance.astype(np.float64)
    return slf.with_radiance((0.5 * r + 0.5 * r.mean(axis=(1, 2), keepdims=True)).astype(np.float32))


def test_with_denoising_every_codec_gets_the_denoised_input(scene, monkeypatch):
    import slfcl.denoise
    noisy, clean, gb = scene
    monkeypatch.setattr(slfcl.denoise, "denoise_slf", _smoothed)
    res = judge(noisy, clean, gb, codecs=CODECS, params=SMALL, ratios=(10,), denoise=True, progress=False, repeat=1)
    rows = res["rows"]
    blind = [BLIND_LABEL.format(c) for c in CODECS if c != "eob"]
    assert [r["codec"] for r in rows] == ["noisy input", "input", *CODECS, *blind] and res["denoise_s"] >= 0
    den = {k: _smoothed(s) for k, s in noisy.items()}
    _rederive(rows, den, clean, gb)
    assert rows[0]["snr_conv_db"] == pytest.approx(_snr_numpy(clean, noisy), abs=1e-6)
    assert rows[1]["snr_conv_db"] == pytest.approx(_snr_numpy(clean, den), abs=1e-6)
    assert rows[1]["bytes"] == rows[0]["bytes"] and rows[1]["settings"].startswith("denoised")
    # The stand-in does change the data: the check above could not pass with the raw input.
    assert abs(rows[1]["snr_conv_db"] - rows[0]["snr_conv_db"]) > 0.5


def test_the_converged_capture_has_its_own_seed_and_samples(mitsuba_extra, tmp_path):
    """scene_pair: the input at (spp, seed), the reference at (ref_spp, ref_seed), each the very
    capture those settings give, and read back from the cache unchanged."""
    from slfcl.capture import capture_slf, load_scene
    kw = dict(texels=4, angular=(2, 2), spp=2, ref_spp=6, seed=3, ref_seed=5, objects=["sphere"], progress=False)
    pair = scene_pair("builtin:spheres", tmp_path, **kw)
    assert pair["settings"]["seed"] == 3 and pair["settings"]["ref_seed"] == 5
    sc = load_scene("builtin:spheres", texels=4, objects=["sphere"])
    for which, spp, seed in (("input", 2, 3), ("converged", 6, 5)):
        s = pair[which]["sphere"]
        assert (s.meta["spp"], s.meta["seed"]) == (spp, seed), which
        direct = capture_slf(sc, objects=["sphere"], angular=(2, 2), spp=spp, seed=seed, progress=False)["sphere"]
        assert np.array_equal(s.radiance, direct.radiance) and np.array_equal(s.mask, direct.mask), which
    assert not np.array_equal(pair["input"]["sphere"].radiance, pair["converged"]["sphere"].radiance)
    again = scene_pair("builtin:spheres", tmp_path, **kw)
    for which in ("input", "converged"):
        assert np.array_equal(again[which]["sphere"].radiance, pair[which]["sphere"].radiance)
    with pytest.raises(ValueError, match="independent"):
        scene_pair("builtin:spheres", tmp_path, **{**kw, "ref_seed": 3})
    with pytest.raises(ValueError, match="more samples"):
        scene_pair("builtin:spheres", tmp_path, **{**kw, "ref_spp": 2})


def test_the_variance_is_part_of_what_every_noise_aware_codec_is_given(scene):
    """The re-derivations above encode the given input with its variance: here, the same configs
    without the variance give other files for every baseline, so a judge that withheld it from
    one could not pass them."""
    noisy, clean, gb = scene
    res = judge(noisy, clean, gb, codecs=("cpca", "sh", "ksvd"), params=SMALL, ratios=(10,), progress=False,
                repeat=1, blind=False)
    for row in res["rows"][1:]:
        _knows(row, noisy, True)
        k = "a"
        codec = get_codec(row["config"][k])
        with_var = codec.encode(noisy[k], progress=False)
        without = codec.encode(noisy[k].with_radiance(noisy[k].radiance), progress=False)
        assert with_var != without, row["codec"]


def test_image_psnr_pools_every_view_and_the_summary_has_each_object(scene):
    noisy, clean, gb = scene
    gb2 = _view(list(clean), h=23, w=31)
    gb2 = GBuffer(gb2.object_index, gb2.uv, gb2.view_dir[:, ::-1].copy(), gb2.objects)   # other directions
    res = judge(noisy, clean, [gb, gb2], codecs=("eob", "sh"), params=SMALL, ratios=(10,), progress=False, repeat=1,
                blind=False)
    row = next(r for r in res["rows"] if r["codec"] == "sh")
    back = {k: decode(get_codec(row["config"][k]).encode(noisy[k], progress=False)) for k in noisy}

    def srgb(x):
        x = np.clip(x.astype(np.float64), 0, 1)
        return np.where(x <= 0.0031308, 12.92 * x, 1.055 * x ** (1 / 2.4) - 0.055)
    err, per = [], []
    for v in (gb, gb2):
        fg = v.object_index >= 0
        d = (srgb(Renderer(clean).reference(v)) - srgb(Renderer(back).reference(v)))[fg].ravel()
        err.append(d)
        per.append(10 * math.log10(1 / np.mean(d * d)))
    pooled = np.concatenate(err)
    assert row["image_psnr_db"] == pytest.approx(10 * math.log10(1 / np.mean(pooled ** 2)), abs=PSNR_TOL)
    assert row["image_psnr_views_db"] == pytest.approx(per, abs=PSNR_TOL)
    e = next(r for r in res["rows"] if r["codec"] == "eob")
    for k in clean:
        assert res["summary"][f"eob_minus_best_other_snr_{k}@10"] == pytest.approx(
            e["objects"][k]["snr_conv_db"] - row["objects"][k]["snr_conv_db"], abs=1e-12)
        assert res["summary"][f"eob_minus_best_other_snr_y_{k}@10"] == pytest.approx(
            e["objects"][k]["snr_conv_transfer_db"] - row["objects"][k]["snr_conv_transfer_db"], abs=1e-12)
    text = object_table(res["rows"])
    assert "view 1 PSNR dB" in text and f"| sh | 10:1 | {row['objects']['a']['snr_conv_db']:.2f} /" in text
