"""K-SVD's rate-distortion planner in its faster form (one evaluation shared by both prune
settings, bits remembered per step across the rate search's trials, one table lookup for both
rate tables) against its first form, kept as the float64 twin ``reference.ksvd_plan``: the same
plans bit for bit, the same steps for every budget, the same files."""
import numpy as np
import pytest

from slfcl import cache
from slfcl.baselines import ksvd, reference
from slfcl.baselines.ksvd import KSVDCodec, Planner
from slfcl.baselines.quant import gauss_bits, gauss_bits_noise, gauss_noise, solve_budget
from slfcl.synthetic import glossy_slf


def _paths(rng, n, T, A, ended=0.2):
    """Random OMP-like paths: non-increasing residual energies, distinct atoms per HRDF, some
    paths ended early (atom -1 from some step on, no more gain), some HRDFs all zero."""
    g = rng.gamma(0.6, 1.0, (n, T)) * np.exp(-rng.uniform(0, 0.4) * np.arange(T))[None]
    order = np.stack([rng.permutation(A)[:T] for _ in range(n)])
    for i in np.flatnonzero(rng.random(n) < ended):
        k = int(rng.integers(0, T))
        order[i, k:] = -1
        g[i, k:] = 0
    g[rng.random(n) < 0.05] = 0
    R0 = g.sum(axis=1) * rng.uniform(1.0, 1.5, n)
    R = np.concatenate([R0[:, None], R0[:, None] - np.cumsum(g, axis=1)], axis=1)
    return np.maximum(R, 0), order


def test_one_lookup_gives_both_rate_tables_bit_for_bit(rng):
    r = np.concatenate([np.exp(rng.uniform(-14, 16, 5003)), rng.gamma(0.5, 3.0, 997),
                        [0.0, 1e-300, 2.0 ** -10, 2.0 ** 14, 2.0 ** 14 * (1 + 1e-15), 1e9]])
    for x in (r, r.reshape(-1, 6)[:, ::2], r[:7]):
        b, n = gauss_bits_noise(x)
        assert np.array_equal(b, gauss_bits(x)) and np.array_equal(n, gauss_noise(x))
        assert b.shape == np.shape(x)


@pytest.mark.parametrize("noise", [False, True])
def test_planner_gives_the_twins_plan_bit_for_bit(rng, noise):
    """Awkward sizes, ended paths, with and without the noise support, over a range of steps:
    bits, error, kept steps and atoms equal the first form's exactly, for both prune settings, and
    the remembered bits equal the plan's."""
    n, T = int(rng.integers(17, 90)), int(rng.integers(3, 23))
    A = T + int(rng.integers(0, 9))
    D = int(rng.integers(5, 80))
    R, order = _paths(rng, n, T, A)
    sn = (R[:, :-1] - R[:, 1:]) / rng.uniform(1, 9, (n, T)) if noise else None
    kappa = 4.0 if noise else 0.0
    pl = Planner(R, order, A, D, kappa, sn)
    scale = np.sqrt(R[:, 0].sum())
    kept_some = 0
    for step in scale * np.exp(rng.uniform(-12, 1, 9)):
        for prune in (True, False):
            got, want = pl.plan(step, prune), reference.ksvd_plan(R, order, A, D, step, prune, kappa, sn)
            assert got[0] == want[0] and got[1] == want[1], (step, prune, got[:2], want[:2])
            assert np.array_equal(got[2], want[2]) and np.array_equal(got[3], want[3])
            assert pl.bits(step, prune) == want[0]
            kept_some += int(want[2].any())
    assert kept_some > 0                        # premise: some steps keep coefficients


def test_plan_with_a_kept_planner_finds_the_twins_step_at_every_budget(rng):
    """One Planner reused over budgets in the order a rate search asks them (its memory filled
    by the earlier ones) finds, for each, the step the first form's bisection finds, and its plan."""
    n, T, A, D = 61, 19, 23, 47
    R, order = _paths(rng, n, T, A)
    codec = KSVDCodec(n_atoms=A)
    pl = Planner(R, order, A, D)
    peak = 2.0
    scale = float(np.sqrt(max(np.sum(R[:, 0]), 1e-300)))
    fine = max(peak * 2.0 ** -24, scale * 1e-15)
    full = reference.ksvd_plan(R, order, A, D, fine)[0]
    for frac in (0.3, 0.31, 0.1, 0.6, 0.305, 0.02):
        for prune in (True, False):
            step = solve_budget(lambda s: reference.ksvd_plan(R, order, A, D, s, prune)[0], frac * full,
                                lo=fine, hi=max(scale * 10.0, 2 * fine))
            want = reference.ksvd_plan(R, order, A, D, step, prune)
            got = codec._plan(R, order, A, D, frac * full, peak, prune, planner=pl)
            assert got[0] == step and got[1] == want[1]
            assert np.array_equal(got[2], want[2]) and np.array_equal(got[3], want[3])
    assert len(pl.memo) < 2 * 6 * 2 * 37         # premise: the searches shared steps


class _TwinPlanner:
    """The first form behind the Planner's interface: nothing shared, nothing remembered."""

    def __init__(self, R, order, A, D, kappa=0.0, step_noise=None):
        self.args = (R, order, A, D)
        self.kappa, self.sn = kappa, step_noise

    def bits(self, step, prune):
        return self.plan(step, prune)[0]

    def plan(self, step, prune):
        return reference.ksvd_plan(*self.args, step, prune, self.kappa, self.sn)


@pytest.mark.parametrize("noise", ["off", "variance"])
def test_encodes_give_the_first_forms_bytes(rng, monkeypatch, noise):
    """A rate search's worth of encodes (several bits values, the dictionary and planners kept
    between them) makes the files the first form makes, byte for byte, on fresh data of awkward
    size, linear and in a transfer with the capture's variance."""
    seed = int(rng.integers(0, 2 ** 31))
    slf = glossy_slf(int(rng.integers(5, 9)), int(rng.integers(5, 9)), 5, 7, seed=seed, invalid_fraction=0.15)
    if noise == "variance":
        slf.variance = (0.05 * slf.radiance) ** 2 * rng.uniform(0.5, 2.0, slf.radiance.shape).astype(np.float32)
    kw = dict(n_atoms=int(rng.integers(9, 20)), sparsity=3, ksvd_iter=1,
              **({"gamma": 1 / 3, "noise": "variance"} if noise == "variance" else {}))
    bits = [1.6, 1.55, 0.7, 3.0, 1.58]
    cache.clear()
    new = [KSVDCodec(bits=b, **kw).encode(slf) for b in bits]
    cache.clear()
    monkeypatch.setattr(ksvd, "Planner", _TwinPlanner)
    old = [KSVDCodec(bits=b, **kw).encode(slf) for b in bits]
    cache.clear()
    assert [len(x) for x in new] == [len(x) for x in old]
    assert new == old
    assert len(set(new)) == len(new)             # premise: every budget made another file


@pytest.mark.parametrize("noise", ["off", "variance"])
def test_rate_bounds_end_where_the_file_stops_growing(rng, noise):
    """"rd": the knob's top is where every prefix's plan sits at its finest step: a file there
    holds the sections of the file at bits = 16 (only the header's bits differ), and a file a
    little below it is smaller, so the search loses nothing and stops trying values past it."""
    from slfcl import container
    # enough texels that the atoms and the fixed cost leave the top below 16 bits per value
    slf = glossy_slf(int(rng.integers(11, 15)), int(rng.integers(11, 15)), 5, 5, seed=int(rng.integers(0, 2 ** 31)),
                     invalid_fraction=0.1)
    kw = dict(n_atoms=16, sparsity=3)
    if noise == "variance":
        slf.variance = (0.05 * slf.radiance) ** 2 * rng.uniform(0.5, 2.0, slf.radiance.shape).astype(np.float32)
        kw.update(gamma=1 / 3, noise="variance")
    cache.clear()
    lo, hi = KSVDCodec(**kw).rate_bounds(slf)
    assert lo == 0.0 and 0.0 < hi < 16.0
    top, at16 = (container.unpack(KSVDCodec(bits=b, **kw).encode(slf)) for b in (hi, 16.0))
    assert set(top[1]) == set(at16[1])
    for k in top[1]:
        assert np.array_equal(top[1][k], at16[1][k]), k
    assert top[0]["codec"]["bits"] == hi and at16[0]["codec"]["bits"] == 16.0
    below = KSVDCodec(bits=0.9 * hi, **kw).encode(slf)
    assert len(below) < len(container.pack(*top))
