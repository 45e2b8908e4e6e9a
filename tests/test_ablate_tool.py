"""tools/ablate_eob.py run end to end on a small synthetic pair (test_judge's noisy input and its
clean twin, written as SLF files): every printed bytes, SNR and share equals what slfcl.rate's file
of the same budget, decoded and measured here with numpy, gives; the pipeline variants (unit-norm
training, the training sample) equal the library run with the same module settings; the tool
leaves those settings as it found them."""
import importlib.util
import re
from pathlib import Path

import numpy as np
import pytest

from slfcl import container, hemisphere, io, rate, transfer
from slfcl.codecs import decode, get_codec
from slfcl.eob import codec as eob_codec
from slfcl.eob import coder, encoder, quant
from slfcl.report import judge, measure

ROOT = Path(__file__).resolve().parents[1]


def _tool():
    spec = importlib.util.spec_from_file_location("tool_ablate_eob", ROOT / "tools" / "ablate_eob.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _rows(text):
    """{(object, ratio, variant): cells} of the printed table."""
    out = {}
    for ln in text.splitlines():
        if not ln.startswith("| ") or ln.startswith("| object"):
            continue
        c = [x.strip() for x in ln.strip().strip("|").split("|")]
        out[(c[0], c[1], c[2])] = c
    return out


def _snr(ref, test):
    ref, test = np.asarray(ref, np.float64), np.asarray(test, np.float64)
    return 10 * np.log10(np.sum(ref ** 2) / np.sum((ref - test) ** 2))


def _peak(ref, test, frac):
    e_ref = np.sum(ref.astype(np.float64) ** 2, axis=-1).ravel()
    e_err = np.sum((test.astype(np.float64) - ref) ** 2, axis=-1).ravel()
    top = np.argsort(-e_ref, kind="stable")[:max(1, int(round(frac * e_ref.size)))]
    return e_err[top].sum() / e_err.sum()


@pytest.fixture
def pair(tmp_path, monkeypatch):
    from test_judge import SMALL, noisy_pair
    noisy, clean = noisy_pair()
    noisy = {"a": noisy["a"]}        # the object with a variance: the noise support acts
    clean = {"a": clean["a"]}
    io.save_slfs(tmp_path / "in.exr", noisy)
    io.save_slfs(tmp_path / "conv.exr", clean)
    monkeypatch.setattr(measure, "REPORT_DEFAULTS", SMALL)
    return tmp_path, io.load_slfs(tmp_path / "in.exr"), io.load_slfs(tmp_path / "conv.exr"), SMALL


def test_ablate_eob_prints_what_the_library_computes(pair, capsys):
    tmp, noisy, clean, small = pair
    saved = (encoder.MAX_TRAIN, quant.Budget.__dict__["for_bases"], eob_codec.EOBCodec._unit_training, coder.WIENER)
    tool = _tool()
    assert tool.main(["--input", str(tmp / "in.exr"), "--converged", str(tmp / "conv.exr"), "--ratios", "10",
                      "--vary", "noise_kappa=0", "--vary", "unit=0", "--vary", "max_train=9",
                      "--vary", "noise_kappa=0+unit=0", "--vary", "wiener=0",
                      "--baselines", "cpca", "-q"]) == 0
    assert (encoder.MAX_TRAIN, quant.Budget.__dict__["for_bases"], eob_codec.EOBCodec._unit_training,
            coder.WIENER) == saved
    printed = _rows(capsys.readouterr().out)
    assert set(printed) == {("a", "-", "input"), *(("a", "10:1", v) for v in
                            ("eob", "eob noise_kappa=0", "eob unit=0", "eob max_train=9",
                             "eob noise_kappa=0+unit=0", "eob wiener=0", "cpca"))}
    s, c = noisy["a"], clean["a"]
    m = c.mask & s.mask
    assert np.array_equal(m, c.mask)
    target = int(round(s.nbytes / 10))
    e = transfer.offset_for(c.radiance[m])
    # Grazing: the cells whose centre is more than 60 degrees from the normal, from the map's own
    # definition (slfcl.hemisphere), checked to be neither none nor all of them.
    m1, m2 = c.radiance.shape[1:3]
    graze = hemisphere.square_to_hemisphere(hemisphere.cell_centres(m1, m2))[..., 2] < np.cos(np.pi / 3)
    assert 0 < graze.sum() < graze.size

    def check(variant, codec, patch=None):
        with pytest.MonkeyPatch.context() as mp:
            if patch:
                patch(mp)
            data, _, _ = rate.encode_to_size(codec, s, target, rel_tol=0.02)
        out = decode(data).radiance[m]
        got = printed[("a", "10:1", variant)]
        assert got[3] == str(len(data)), (variant, got)
        assert got[4] == f"{100 * (len(data) / target - 1):.1f}"
        assert got[5] == f"{_snr(c.radiance[m], out):.2f}"
        y = lambda h: transfer.forward(np.maximum(h, 0), 1 / 3, e)
        assert got[6] == f"{_snr(y(c.radiance[m]), y(out)):.2f}"
        assert got[8] == f"{_snr(c.radiance[m][:, graze], out[:, graze]):.2f}"
        assert got[9] == f"{100 * _peak(c.radiance[m], out, 0.05):.1f}"
        if codec.codec_id == "eob":
            d = container.describe(data)
            basis = sum(x["stored_bytes"] for x in d["sections"] if x["name"] in ("U", "V", "basis_step", "shared_dct"))
            assert got[10] == f"{100 * basis / len(data):.1f}"
        return got

    rows = {"eob": check("eob", get_codec({"id": "eob", **small["eob"]})),
            "k0": check("eob noise_kappa=0", get_codec({"id": "eob", **small["eob"], "noise_kappa": 0.0})),
            "unit0": check("eob unit=0", get_codec({"id": "eob", **small["eob"]}),
                           lambda mp: mp.setattr(eob_codec.EOBCodec, "_unit_training", lambda self: False)),
            "train9": check("eob max_train=9", get_codec({"id": "eob", **small["eob"]}),
                            lambda mp: mp.setattr(encoder, "MAX_TRAIN", 9)),
            "both": check("eob noise_kappa=0+unit=0", get_codec({"id": "eob", **small["eob"], "noise_kappa": 0.0}),
                          lambda mp: mp.setattr(eob_codec.EOBCodec, "_unit_training", lambda self: False)),
            "wiener0": check("eob wiener=0", get_codec({"id": "eob", **small["eob"]}),
                             lambda mp: mp.setattr(coder, "WIENER", False)),
            "cpca": check("cpca", get_codec({"id": "cpca", **small["cpca"], **judge.KNOWLEDGE["cpca"]}))}
    # The variant changes the file (else the row would not be a variant), and d_best is the
    # difference to the one baseline's SNR.
    assert rows["k0"][3:6] != rows["eob"][3:6]
    for r in rows.values():
        assert abs(float(r[7]) - (float(r[5]) - float(rows["cpca"][5]))) <= 0.011
    inp = printed[("a", "-", "input")]
    assert inp[5] == f"{_snr(c.radiance[m], s.radiance[m]):.2f}" and inp[3] == str(s.nbytes)


def test_ablate_eob_refuses_bad_arguments(pair, capsys):
    tmp, *_ = pair
    tool = _tool()
    for bad in (["--vary", "noise_kappa"], ["--vary", "unit=0+noise_kappa"], ["--vary", "unit=0+noise_kappa=1,2"],
                ["--vary", "unit=0+unit=1"], ["--ratios", "0.5"], ["--peak", "0"]):
        with pytest.raises(SystemExit) as e:
            tool.main(["--input", str(tmp / "in.exr"), "--converged", str(tmp / "conv.exr"), *bad])
        assert e.value.code == 2, bad
    with pytest.raises(SystemExit, match="no object"):
        tool.main(["--input", str(tmp / "in.exr"), "--converged", str(tmp / "conv.exr"), "--objects", "zz"])
    with pytest.raises(SystemExit, match="go together"):
        tool.main(["--input", str(tmp / "in.exr")])


def test_parse_vary_gives_one_row_per_value_and_one_per_combination():
    tool = _tool()
    assert tool.parse_vary(["noise_kappa=1,2.5", "basis_dtype=float16+unit=0", "prune=False"]) == [
        ("eob noise_kappa=1", {"noise_kappa": 1}), ("eob noise_kappa=2.5", {"noise_kappa": 2.5}),
        ("eob basis_dtype=float16+unit=0", {"basis_dtype": "float16", "unit": 0}), ("eob prune=False", {"prune": False})]


def test_pipeline_settings_are_in_force_inside_and_restored_after():
    from slfcl.eob import blocks, neighbours
    saved = (coder.WIENER_RADIUS, blocks.POOL_BANDS, encoder.MAX_TRAIN, neighbours.LOCAL_NEAR)
    with _tool().pipeline({"wiener_radius": 2, "pool_bands": 0, "max_train": 7, "local_near": 5}):
        assert (coder.WIENER_RADIUS, blocks.POOL_BANDS, encoder.MAX_TRAIN, neighbours.LOCAL_NEAR) == (2, False, 7, 5.0)
    assert (coder.WIENER_RADIUS, blocks.POOL_BANDS, encoder.MAX_TRAIN, neighbours.LOCAL_NEAR) == saved
