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
RATIOS_5_200 = (5, 10, 20, 50, 100, 200)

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
    # With the support the tolerance's largest file (the denoised one) is under a budget that a
    # lower kappa makes (one of its files: EOB's sizes jump by up to a tenth where a support
    # position enters, so a budget picked blind may lie in a jump on another CPU's capture): the
    # second stage lowers kappa until the budget is met.
    lo = rate.rate_knob(eob(), slf)[1]
    target = len(slfcl.EOBCodec.from_config({**eob().get_config(), "tolerance": lo, "noise_kappa": 1.0}).encode(slf, progress=False))
    data, used, trials = rate.encode_to_size(eob(), slf, target, rel_tol=0.02, strict=True, fill=True)
    assert abs(len(data) / target - 1) <= 0.02 and used.noise_kappa < eob().noise_kappa
    first = [t for t in trials if t["noise_kappa"] == eob().noise_kappa]
    edge = min(first, key=lambda t: t["tolerance"])
    # The premise: the tolerance alone (down to its range's end) falls short of the budget.
    assert edge["tolerance"] == pytest.approx(lo) and edge["bytes"] < target / 1.02, trials
    assert used.encode(slf, progress=False) == data
    # Without fill the budget is a cap: the tolerance's largest file, kappa untouched, a warning.
    with pytest.warns(RuntimeWarning, match=r"the largest file it makes is \d+ bytes"):
        capped, c2, t2 = rate.encode_to_size(eob(), slf, target, rel_tol=0.02)
    assert len(capped) == edge["bytes"] and all(t["noise_kappa"] == eob().noise_kappa for t in t2)
    assert c2.noise_kappa == eob().noise_kappa


def test_a_byte_budget_trains_once_per_cluster_count(runtime, trainings):
    """Training depends on neither the tolerance, kappa nor the budget: a rate search trains each
    cluster count its trials reach once (every cluster of it once), and "auto" trains only the
    counts its walk reaches (here fewer than the five)."""
    from slfcl import cache
    calls = trainings
    slf = glossy_slf(rows=12, cols=12, m1=6, m2=6, seed=7)     # small: few clusters pay
    codec = slfcl.EOBCodec(n_exemplars=2, train_sparsity=4, max_iter=3)    # n_clusters="auto"
    cache.clear()
    data, used, trials = rate.encode_to_size(codec, slf, slf.nbytes // 20, rel_tol=0.02)
    assert len(trials) > 2 and abs(len(data) / (slf.nbytes // 20) - 1) <= 0.02, trials
    counts = {k for k, _ in calls}
    assert len(set(calls)) == len(calls), f"{len(trials)} trials trained {sorted(calls)}"
    assert set(used.stats_["clusters_tried"]) <= counts and 1 < len(counts) < 5, sorted(calls)
    # Every cluster of each count trained: as many as a fixed count's encode trains.
    for k in counts:
        before = len(calls)
        cache.clear()
        slfcl.EOBCodec(n_clusters=k, n_exemplars=2, train_sparsity=4, max_iter=3).encode(slf, progress=False)
        assert sorted(c for q, c in calls[:before] if q == k) == sorted(c for _, c in calls[before:]), k


def test_trials_give_the_bytes_of_a_plain_encode(runtime, monkeypatch):
    """A rate search's trials share each count's prepared bases, support and projections, and the
    check of the SLF, which runs once (encoder.Trials): every trial's file is, byte for byte, the
    one a plain encode at its settings makes, whatever the order of tolerances and kappas (back to
    earlier ones too)."""
    from test_noise_aware import noisy_slf

    from slfcl.eob import encoder
    checked, check = [], encoder.check_task
    monkeypatch.setattr(encoder, "check_task", lambda *a: checked.append(a[1:]) or check(*a))
    _, noisy = noisy_slf(0.1, m=8)
    base = slfcl.EOBCodec(n_exemplars=3, train_sparsity=6, max_iter=3)
    settings = [(0.017, 4.0, "auto"), (0.003, 4.0, "auto"), (0.017, 2.5, "auto"), (0.05, 1.0, "auto"), (0.003, 0.0, "auto"),
                (0.017, 4.0, 2), (0.017, 4.0, "auto"), (1e-4, 3.0, 1), (1e-4, 3.0, "auto")]
    cfg = {k: v for k, v in base.get_config().items() if k != "id"}
    got = {}
    with base.rate_trials(noisy) as trials:
        for tol, kappa, k in settings:      # a count of the walk's too, as a pinned search codes it
            c = slfcl.EOBCodec(**{**cfg, "tolerance": tol, "noise_kappa": kappa, "n_clusters": k})
            got[tol, kappa, k] = trials.encode(c)
            assert c.stats_["noise"] == "variance"
        with pytest.raises(ValueError, match="one SLF and one codec configuration"):
            trials.encode(slfcl.EOBCodec(**{**cfg, "n_exemplars": 2}))
    assert checked == [(0, noisy.n_texels)]            # one check for every trial
    assert len(set(got.values())) == len(got)          # the settings make different files
    for (tol, kappa, k), data in got.items():
        plain = slfcl.EOBCodec(**{**cfg, "tolerance": tol, "noise_kappa": kappa, "n_clusters": k})
        assert plain.encode(noisy, progress=False) == data, (tol, kappa, k)


def test_a_rate_search_pins_the_count_its_walk_chose(runtime, trainings, monkeypatch):
    """At the first trial within PIN_WITHIN of the budget the search codes that trial's cluster
    count alone: every later trial codes one count, trains nothing new, and the codec returned
    names its count and remakes the file."""
    from test_noise_aware import noisy_slf

    from slfcl import cache
    from slfcl.eob import encoder
    coded, counts = [], encoder._counts
    monkeypatch.setattr(encoder, "_counts", lambda enc, choices, prepared: coded.append(choices) or
                        counts(enc, choices, prepared))
    _, noisy = noisy_slf(0.1, rows=20, cols=20, m=8)
    codec = slfcl.EOBCodec(n_exemplars=3, train_sparsity=6, max_iter=3)
    for ratio in (12, 25):
        cache.clear()
        coded.clear()
        target = noisy.nbytes // ratio
        data, used, trials = rate.encode_to_size(codec, noisy, target, rel_tol=0.02)
        assert abs(len(data) / target - 1) <= 0.02, trials
        first = next(i for i, t in enumerate(trials) if "pinned" in t)
        walked = trials[first - 1]
        assert abs(walked["rel_error"]) <= rate.PIN_WITHIN and all(abs(t["rel_error"]) > 0.02 for t in trials[:first])
        assert all(abs(t["rel_error"]) > rate.PIN_WITHIN for t in trials[:first - 1]), trials
        pin = trials[first]["pinned"]
        assert set(pin) == {"n_clusters"} and all(t.get("pinned") == pin for t in trials[first:])
        assert all(len(c) == 1 for c in coded[first:]) and len(coded[first - 1]) > 1, coded
        assert len(set(trainings)) == len(trainings)          # nothing trained twice
        again = slfcl.EOBCodec.from_config({**codec.get_config(), "tolerance": walked["tolerance"]})
        assert len(again.encode(noisy, progress=False)) == walked["bytes"] and again.stats_["count"] == pin["n_clusters"]
        assert used.n_clusters == pin["n_clusters"] and used.encode(noisy, progress=False) == data
        trainings.clear()
    # A fixed count is never pinned: the search is the one before.
    data, used, trials = rate.encode_to_size(slfcl.EOBCodec(n_clusters=2, n_exemplars=3, train_sparsity=6, max_iter=3),
                                             noisy, noisy.nbytes // 12, rel_tol=0.02)
    assert not any("pinned" in t for t in trials) and used.n_clusters == 2


def test_a_rate_search_pins_the_block_size_and_count_an_auto_encode_kept(runtime, monkeypatch):
    """block="auto": at the first trial within PIN_WITHIN of the budget the search goes on with the
    block size that trial kept and its count: every later trial codes one size and one count, and
    the codec returned names both and remakes the file."""
    from test_noise_aware import noisy_slf

    from slfcl import cache
    from slfcl.eob import blocks, encoder
    coded, counts = [], encoder._counts
    monkeypatch.setattr(encoder, "_counts", lambda enc, choices, prepared: coded.append(choices) or
                        counts(enc, choices, prepared))
    _, noisy = noisy_slf(0.1, rows=20, cols=20, m=8)
    codec = slfcl.EOBCodec(block="auto", n_exemplars=3, train_sparsity=6, max_iter=3)
    cache.clear()
    target = noisy.nbytes // 15
    data, used, trials = rate.encode_to_size(codec, noisy, target, rel_tol=0.02)
    assert abs(len(data) / target - 1) <= 0.02, trials
    first = next(i for i, t in enumerate(trials) if "pinned" in t)
    pin = trials[first]["pinned"]
    assert set(pin) == {"block", "n_clusters"} and all(t.get("pinned") == pin for t in trials[first:])
    sizes = len(blocks.AUTO_BLOCKS)          # 20 x 20 texels hold whole 2 x 2 and 4 x 4 blocks: each size coded
    assert len(coded) == sizes * first + len(trials) - first, (len(coded), first, len(trials))
    assert all(len(c) == 1 for c in coded[sizes * first:]), coded
    assert (used.block, used.n_clusters) == (pin["block"], pin["n_clusters"])
    assert used.encode(noisy, progress=False) == data


def test_noise_support_reaches_every_budget_from_5_to_200(runtime):
    """With the capture's variance the support leaves noise out, which caps the tolerance's
    largest file; the second stage (kappa lowered) moves that ceiling with the budget, so every
    budget from 5:1 to 200:1 is met within 2 %."""
    from test_noise_aware import noisy_slf
    _, noisy = noisy_slf(0.1, rows=24, cols=24, m=8)
    kw = dict(n_exemplars=4, train_sparsity=6, max_iter=4)
    capped = 0
    for ratio in RATIOS_5_200:
        target = noisy.nbytes // ratio
        data, used, trials = rate.encode_to_size(slfcl.EOBCodec(**kw), noisy, target, rel_tol=0.02, strict=True,
                                                 fill=True)
        assert abs(len(data) / target - 1) <= 0.02, (ratio, [(t["tolerance"], t["noise_kappa"], t["bytes"]) for t in trials])
        assert used.encode(noisy, progress=False) == data
        capped += used.noise_kappa < kw.get("noise_kappa", slfcl.EOBCodec().noise_kappa)
    assert capped >= 1       # the premise: some budget lies above what kappa's default allows


@pytest.mark.parametrize("make", [lambda: CPCACodec(n_clusters=16), lambda: KSVDCodec(n_atoms=64, sparsity=4)])
def test_a_linear_knob_steps_down_in_proportion_not_to_the_bottom(runtime, slf, make):
    """From a first file too large, the bits step in proportion to the bytes: no trial at the
    bottom of the range (bits 0, the codec's smallest file), which left regula falsi crawling
    back from the far end (6-9 trials per budget in slfcl report)."""
    codec = make()
    lo = rate.rate_knob(codec, slf)[1]
    target = slf.nbytes // 50
    data, used, trials = rate.encode_to_size(codec, slf, target, rel_tol=0.02)
    assert trials[0]["bytes"] > 1.2 * target                     # the premise: it starts too large
    assert abs(len(data) / target - 1) <= 0.02 and all(t["bits"] > lo for t in trials), trials
    assert len(trials) <= 6, [(t["bits"], t["bytes"]) for t in trials]


def test_a_smaller_file_with_less_error_wins_over_the_nearest():
    """rate._dominant, on made-up trials whose sizes and errors are not monotone in the knob: of
    the files no larger than the one nearest the budget, the one with the least error wins where
    it has less error than the nearest and was pinned as it was, and none under the least size
    asked; otherwise (no such file, or a codec that measures no error) the nearest stays."""
    def case(made):
        trials = [{"bytes": b, "distortion": d} for b, d in made]
        results = [(0.0, bytes(b), f"codec {i}", i) for i, (b, _) in enumerate(made)]
        return trials, results

    # (bytes, error): the nearest to a 1000-byte budget is 990 B with error 5.0.
    trials, results = case([(1200, 1.0), (990, 5.0), (900, 4.0), (700, 3.5), (400, 9.0)])
    data, c = rate._dominant(trials, results, results[1][1], results[1][2])
    assert (len(data), c) == (700, "codec 3")       # fewer bytes and the least error of those
    trials, results = case([(1200, 1.0), (990, 5.0), (900, 6.0), (400, 9.0)])
    assert rate._dominant(trials, results, results[1][1], results[1][2])[1] == "codec 1"
    trials, results = case([(990, None), (700, 3.5)])
    assert rate._dominant(trials, results, results[0][1], results[0][2])[1] == "codec 0"
    # Only trials pinned as the nearest was compete (a walk's trial would make its choice again).
    trials, results = case([(990, 5.0), (700, 3.5), (800, 4.5)])
    trials[0]["pinned"] = trials[2]["pinned"] = {"n_clusters": 2}
    assert rate._dominant(trials, results, results[0][1], results[0][2])[1] == "codec 2"
    # Asked to fill the budget (or to land within the tolerance): no file under least_bytes.
    trials, results = case([(990, 5.0), (700, 3.5), (980, 4.8)])
    assert rate._dominant(trials, results, results[0][1], results[0][2], 975)[1] == "codec 2"


def test_eob_measures_each_trials_error_against_its_input(runtime, slf):
    """Every trial of an EOB rate search records the error the encode measured against its input
    (EOBCodec.rate_distortion: the encode's residual), and no trial the search made pinned as the
    file returned was has both fewer bytes and less error than it."""
    data, used, trials = rate.encode_to_size(eob(), slf, slf.nbytes // 30, device=runtime)
    assert all(t["distortion"] is not None and t["distortion"] > 0 for t in trials)
    again = type(used).from_config(used.get_config())
    assert len(again.encode(slf, device=runtime, progress=False)) == len(data)
    assert again.rate_distortion() == pytest.approx(again.stats_["residual2"])
    mine = [t for t in trials if t["bytes"] == len(data)]
    assert mine
    err = min(t["distortion"] for t in mine)
    pins = {repr(t.get("pinned")) for t in mine}
    assert not any(t["bytes"] <= len(data) and t["distortion"] < err * (1 - 1e-12) and repr(t.get("pinned")) in pins
                   for t in trials)
