"""Rate control: every codec lands within 2 % of a byte target; EOB at an SNR target."""
import pytest

import slfcl
from slfcl import metrics, rate
from slfcl.baselines import CPCACodec, KSVDCodec, SHCodec
from slfcl.synthetic import glossy_slf


pytestmark = pytest.mark.usefixtures("one_blas_thread")


@pytest.fixture(scope="module")
def slf():
    return glossy_slf(rows=23, cols=25, m1=8, m2=8, seed=2, invalid_fraction=0.05)


def eob():
    return slfcl.EOBCodec(n_clusters=4, n_exemplars=4, train_sparsity=8, max_iter=5)


# CPCA's size moves in steps of one component (~1 / components in the file): 16 clusters keep
# the steps under the tolerance at these budgets.
CODECS = {"eob": eob, "eob-absolute": lambda: slfcl.EOBCodec(n_clusters=4, n_exemplars=4, train_sparsity=8, max_iter=5,
                                                              threshold="absolute"),
          "cpca": lambda: CPCACodec(n_clusters=16),
          "sh": lambda: SHCodec(order=1), "ksvd": lambda: KSVDCodec(n_atoms=64, sparsity=4)}


# SNR floors a little under what each codec reaches here at each ratio (measured at 12:1: eob 35.1,
# eob-absolute 36.4, cpca 31.9, sh 10.3, ksvd 29.6 dB; at 20:1: 27.5, 29.0, 22.9, 8.05, 18.1); a
# decoder that outputs each texel's mean reaches 5.1 dB.
SNR_FLOORS = {12: {"eob": 34.5, "eob-absolute": 35.5, "cpca": 31.0, "sh": 9.5, "ksvd": 29.0},
              20: {"eob": 27.0, "eob-absolute": 28.5, "cpca": 22.0, "sh": 7.5, "ksvd": 17.5}}


@pytest.mark.parametrize("name", list(CODECS))
@pytest.mark.parametrize("ratio", [12, 20])
def test_encode_to_size_within_two_percent(runtime, slf, name, ratio):
    codec = CODECS[name]()
    target = slf.nbytes // ratio
    data, used, trials = rate.encode_to_size(codec, slf, target, rel_tol=0.02)
    knob = rate.rate_knob(codec)[0]
    assert abs(len(data) / target - 1) <= 0.02, trials
    assert len(trials) >= 1 and trials[-1]["bytes"] > 0 and all(knob in t and "seconds" in t for t in trials)
    assert any(t["bytes"] == len(data) and t[knob] == getattr(used, knob) for t in trials)
    # What it returns is the file of the codec it returns, and a complete one.
    assert used.encode(slf, progress=False) == data
    back = slfcl.decode(data)
    assert metrics.snr_db(slf.radiance[slf.mask], back.radiance[slf.mask]) > SNR_FLOORS[ratio][name]
    others = {k: v for k, v in used.get_config().items() if k != knob}
    assert others == {k: v for k, v in codec.get_config().items() if k != knob}


def test_unreachable_target_returns_the_nearest_with_a_warning(runtime, slf):
    with pytest.warns(RuntimeWarning, match="nearest"):
        data, used, trials = rate.encode_to_size(SHCodec(order=1), slf, 10)
    assert used.order == 0 and len(data) == min(t["bytes"] for t in trials)


def test_encode_to_snr(runtime, slf):
    target = 24.0
    data, used, trials = rate.encode_to_snr(eob(), slf, target, tol_db=0.5)
    snr = metrics.snr_db(slf.radiance[slf.mask], slfcl.decode(data).radiance[slf.mask])
    assert snr >= target and all("snr_db" in t for t in trials)
    # The smallest file found that reaches the target.
    ok = [t for t in trials if t["snr_db"] >= target]
    assert len(data) == min(t["bytes"] for t in ok)
    assert snr <= target + 0.5 or len(trials) == 16


def test_knobs_and_arguments():
    assert rate.rate_knob(eob())[:1] == ("tolerance",)
    assert rate.rate_knob(CPCACodec()) == CPCACodec.rate_knob[:3] + ("linear", False)
    with pytest.raises(ValueError, match="rate_knob"):
        rate.rate_knob(type("X", (), {"codec_id": "x"})())
    arr = glossy_slf(rows=2, cols=3, m1=4, m2=4)
    for kw, what in (({"target_bytes": 0}, "target_bytes"), ({"target_bytes": 100, "rel_tol": 0}, "rel_tol"),
                     ({"target_bytes": 100, "max_trials": 0}, "max_trials")):
        with pytest.raises(ValueError, match=what):
            rate.encode_to_size(SHCodec(), arr, **kw)


def test_every_codec_within_two_percent_on_the_builtin_scene(runtime, mitsuba_extra):
    """The rate control on a captured built-in scene (small), not only on synthetic data."""
    from slfcl.capture import capture_slf, load_scene
    slf = capture_slf(load_scene("builtin:spheres", texels=16), objects=["sphere"], angular=(8, 8), spp=4,
                      progress=False)["sphere"]
    # EOB without its noise support here; with it (after the loop) the budget needs the second stage.
    codecs = {"eob": slfcl.EOBCodec(n_clusters=4, n_exemplars=4, train_sparsity=8, max_iter=5, noise="off"),
              "cpca": CPCACodec(n_clusters=16), "sh": SHCodec(order=1), "ksvd": KSVDCodec(n_atoms=32, sparsity=4)}
    target = slf.nbytes // 15
    for name, codec in codecs.items():
        data, used, trials = rate.encode_to_size(codec, slf, target, rel_tol=0.02)
        assert abs(len(data) / target - 1) <= 0.02, (name, [t["bytes"] for t in trials])
    # With the support the tolerance's largest file (the denoised one) is under this budget: the
    # second stage lowers kappa until the budget is met.
    data, used, trials = rate.encode_to_size(eob(), slf, target, rel_tol=0.02, strict=True)
    assert abs(len(data) / target - 1) <= 0.02 and used.noise_kappa < eob().noise_kappa
    lo = rate.rate_knob(eob(), slf)[1]
    first = [t for t in trials if t["noise_kappa"] == eob().noise_kappa]
    edge = min(first, key=lambda t: t["tolerance"])
    # The premise: the tolerance alone (down to its range's end) falls short of the budget.
    assert edge["tolerance"] == pytest.approx(lo) and edge["bytes"] < target / 1.02, trials
    assert used.encode(slf, progress=False) == data


def test_a_byte_budget_trains_once_per_cluster_count(runtime, slf, monkeypatch):
    """Training depends on neither the tolerance nor the budget: every trial of a rate search
    reuses it, so a budget costs one training per cluster (of every count "auto" tries)."""
    from slfcl import cache
    from slfcl.eob import encoder
    calls = []
    real = encoder.train_cluster

    def counted(H, *a, **k):
        calls.append(len(H))
        return real(H, *a, **k)

    monkeypatch.setattr(encoder, "train_cluster", counted)
    codec = slfcl.EOBCodec(n_exemplars=4, train_sparsity=8, max_iter=5)    # n_clusters="auto"
    cache.clear()
    codec.encode(slf, progress=False)
    once = len(calls)
    tried = codec.stats_["clusters_tried"]
    assert len(tried) > 1 and once >= len(tried)     # several counts, at least a cluster each
    calls.clear()
    cache.clear()
    data, used, trials = rate.encode_to_size(codec, slf, slf.nbytes // 20, rel_tol=0.02)
    assert len(trials) > 2
    assert len(calls) == once, f"{len(trials)} trials trained {len(calls)} clusters, one encode {once}"
