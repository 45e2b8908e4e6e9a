"""KSVDCodec: a learned dictionary of vectorised HRDFs with sparse codes (the K-SVD baseline).

Training (on up to ``MAX_TRAIN`` lit HRDFs, each scaled to unit norm so bright texels do not
own the dictionary and atoms learn shapes, as CEOB's clustering does):
 1. scikit-learn ``MiniBatchDictionaryLearning`` (L1-coded mini-batch updates) gives the
    initial ``n_atoms`` atoms;
 2. ``ksvd_iter`` sweeps of K-SVD proper (Aharon et al. 2006): OMP codes with ``sparsity``
    atoms per HRDF (``sklearn.linear_model.orthogonal_mp_gram``), then each atom and its
    coefficients replaced by the rank-1 SVD of the residual of the HRDFs that use it (an
    unused atom is re-seeded with the worst-coded HRDF).
Coding: OMP on the *stored* (float16) atoms until the residual is within ``tolerance`` of
|H| (relative) or absolute, at most ``max_coefs`` atoms per HRDF: the count varies per texel,
and ``tolerance`` is the continuous rate knob.

Knowledge ("rd" only; the same as EOB's, :mod:`slfcl.noise`): ``gamma`` < 1 codes the transfer's
domain (recorded in the header; decoding takes it back). ``noise = "variance"`` uses the capture's
per-cell variance through the transfer's derivative: the noise energy a coefficient of HRDF i on
atom a holds is n_ia = sum_d d_ad^2 var_id; a path step stays only where its gain exceeds
``noise_kappa`` n_ia (and the path stops at the first that does not), and an atom only where its
coefficients' energy exceeds ``noise_kappa`` times the noise they hold (EOB's support principle).

Storage: atoms float16 (unit norm); per texel a count (uint16) and exponent (int8); the codes
as (atom uint16, value float16 mantissa) pairs.

Threshold ``"rd"`` (the default) chooses the dictionary and the precision for the budget
instead: ``bits`` (bits per stored HRDF value of the whole file) is the continuous rate knob.
The trained atoms are ordered by use; for each prefix of the dictionary (``n_atoms``, half as
many, ... at least 8; only the whole one when ``prune`` is off) the OMP path of every HRDF is
computed once (up to ``max_coefs``, default 64, atoms). For a uniform quantisation step s, each
HRDF stops where its error plus s-priced bits (:mod:`slfcl.baselines.quant`) is least, and an
atom stays only while the error its coefficients remove exceeds its own bytes and theirs at
that price; s is solved for so the modelled file meets the budget, and the prefix with the least
modelled error wins. Atom a is stored at step s / sqrt(U_a) (U_a: the energy its coefficients
carry, water-filling), values at s, the codes refitted by least squares on the stored atoms;
integers zigzag-coded, entropy-coded by the container's zstd. "rd" layout: ``atoms`` (A, D) and
``value`` zigzag integers, ``atom_step`` (A,) and ``value_step`` (1,) float32, ``count`` and
``atom`` (uint16) as above, no exponent (docs/FORMAT.md).
"""
from __future__ import annotations

import warnings

import numpy as np

from .. import container
from .. import noise as noise_mod
from .. import transfer
from ..cache import cached, data_key
from ..codecs import Codec, register_codec
from ..container import FormatError
from ..layout import as_slf, assemble, check_choice, check_number, geometry_from, geometry_parts, section
from . import kernels
from .float16 import quantise16
from .quant import (LAMBDA_PER_BIT, gauss_bits_noise, label_bits, rd_start, solve_budget, steps_section,
                    unzigzag, v1_config, valid_rows, zigzag)

MAX_TRAIN = 20000
THRESHOLDS = ("rd", "relative", "absolute")      # the rate-distortion plan, then the v1 OMP stops
BITS_DEFAULT = 1.6          # 20:1 for float32 radiance
AUTO_MAX_ATOMS = 256
RD_MAX_COEFS = 64
MIN_PREFIX = 8
NOISE_KAPPA = 4.0           # as EOB's noise support


def omp(Dict: np.ndarray, X: np.ndarray, n_nonzero=None, tol2=None, norms2=None) -> np.ndarray:
    """(n, n_atoms) OMP codes of the rows of X over the rows of Dict (sklearn, via the Gram)."""
    from sklearn.linear_model import orthogonal_mp_gram
    if len(X) == 0:
        return np.zeros((0, len(Dict)))
    G = Dict @ Dict.T
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)   # "ended prematurely due to linear dependence"
        A = orthogonal_mp_gram(G, Dict @ X.T, n_nonzero_coefs=n_nonzero, tol=tol2, norms_squared=norms2)
    return np.asarray(A).reshape(len(Dict), len(X)).T


def learn_dictionary(Xn: np.ndarray, n_atoms: int, sparsity: int, ksvd_iter: int, alpha: float,
                     random_state: int) -> np.ndarray:
    from sklearn.decomposition import MiniBatchDictionaryLearning
    rng = np.random.default_rng(random_state)
    if len(Xn) > MAX_TRAIN:
        Xn = Xn[np.sort(rng.choice(len(Xn), MAX_TRAIN, replace=False))]
    k = min(n_atoms, len(Xn))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")                    # convergence chatter of the L1 solver
        mbdl = MiniBatchDictionaryLearning(n_components=k, alpha=alpha, batch_size=256, max_iter=10,
                                           fit_algorithm="cd", random_state=random_state)
        Dict = mbdl.fit(Xn).components_.astype(np.float64)
    Dict /= np.maximum(np.linalg.norm(Dict, axis=1, keepdims=True), 1e-300)
    T = min(sparsity, k)
    for _ in range(ksvd_iter):
        A = omp(Dict, Xn, n_nonzero=T)
        R = Xn - A @ Dict
        for a in range(k):
            users = np.flatnonzero(A[:, a])
            if users.size == 0:
                worst = int(np.argmax(np.sum(R * R, axis=1)))
                Dict[a] = Xn[worst] / max(np.linalg.norm(Xn[worst]), 1e-300)
                continue
            E = R[users] + np.outer(A[users, a], Dict[a])
            u, s, vt = np.linalg.svd(E, full_matrices=False)
            Dict[a] = vt[0]
            A[users, a] = s[0] * u[:, 0]
            R[users] = E - np.outer(A[users, a], Dict[a])
    return Dict


def solve_codes(G: np.ndarray, y: np.ndarray) -> np.ndarray:
    """(r, t) solutions of the (r, t, t) normal equations G x = y; where one is singular (an atom
    stored as zeros: little use at a coarse step), the least-norm least-squares solutions."""
    try:
        return np.linalg.solve(G, y[..., None])[..., 0]
    except np.linalg.LinAlgError:
        return np.stack([np.linalg.lstsq(G[j], y[j], rcond=None)[0] for j in range(len(G))])


def omp_path(Dict: np.ndarray, X: np.ndarray, T: int):
    """OMP paths of the rows of X over the rows of Dict, T steps: (R (n, T+1) residual energies
    after 0..T steps, non-increasing; order (n, T) the atom added at each step, -1 once a path
    ended early). One HRDF at a time: scikit-learn's path for several targets assumes they all
    run the same number of steps."""
    from sklearn.linear_model import orthogonal_mp_gram
    n = len(X)
    R = np.zeros((n, T + 1))
    order = np.full((n, T), -1, np.int64)
    R[:, 0] = np.sum(X * X, axis=1)
    G = Dict @ Dict.T
    XY = X @ Dict.T
    for i in np.flatnonzero(R[:, 0] > 0) if T > 0 else ():
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            P = np.asarray(orthogonal_mp_gram(G, XY[i], n_nonzero_coefs=T, return_path=True)).reshape(len(Dict), -1)
        nz = P != 0
        steps = P.shape[1]
        R[i, 1:steps + 1] = R[i, 0] - 2 * (XY[i] @ P) + np.einsum("at,ab,bt->t", P, G, P)
        R[i, steps + 1:] = R[i, steps] if steps else R[i, 0]
        new = nz & ~np.concatenate([np.zeros((len(Dict), 1), bool), nz[:, :-1]], axis=1)
        has = new.any(axis=0)
        order[i, :steps][has] = np.argmax(new[:, has], axis=0)
        # A step that added nothing (the path ended): it stays where it was.
        for t in np.flatnonzero(~has):
            R[i, t + 1] = R[i, t]
    R = np.minimum.accumulate(np.maximum(R, 0.0), axis=1)
    return R, order


class Planner:
    """The rate-distortion plan of one dictionary prefix's OMP paths (R (n, T+1), order (n, T))
    at a quantisation step (see the module): per HRDF the path steps kept, per atom whether it
    stays, and the modelled bits and error. ``bits(step, prune)`` is remembered per step and
    computes both prune settings at once (they share everything up to the atoms' choice): the
    budget's log-bisection starts every search from the same interval, so the rate search's
    trials, and the prefixes' two settings, ask for many of the same steps. The arithmetic is
    the float64 twin's (:func:`slfcl.baselines.reference.ksvd_plan`) operation for operation."""

    def __init__(self, R, order, A, D, kappa=0.0, step_noise=None):
        self.R, self.order, self.A, self.D = R, order, int(A), int(D)
        n, T1 = R.shape
        self.T = T1 - 1
        self.g = np.maximum(R[:, :-1] - R[:, 1:], 0.0)                 # (n, T) gains along the path
        self.sg = np.sqrt(self.g)
        self.idx_bits = float(np.log2(max(A, 2)))
        valid = order >= 0
        self.support = step_noise is not None and kappa > 0
        if self.support:
            valid &= np.cumprod(self.g > kappa * step_noise, axis=1).astype(bool)
            self.kappa, self.step_noise = kappa, step_noise
        self.valid = valid
        self.vorder = np.where(valid, order, 0)
        self.steps = np.arange(self.T)[None, :]
        self.memo: dict = {}

    def _core(self, step):
        """Everything the prune setting does not change."""
        g, T, A, D = self.g, self.T, self.A, self.D
        lam = LAMBDA_PER_BIT * step * step
        r = self.sg / step
        gb, gn = gauss_bits_noise(r)
        b = np.where(self.valid, self.idx_bits + gb, np.inf)
        e = g * gn
        J = np.concatenate([self.R[:, :1], self.R[:, 1:] + np.cumsum(e + lam * b, axis=1)], axis=1)
        stop = np.argmin(J, axis=1)                                     # steps kept per HRDF
        take = self.steps < stop[:, None]
        a = self.order[take]
        gt, et = g[take], e[take]
        U = np.bincount(a, weights=gt, minlength=A)
        bt = b[take]
        cgain = np.bincount(a, weights=gt - et - lam * np.where(self.valid[take], bt, 0), minlength=A)
        ra = np.sqrt(U / D) / step
        rb, rn = gauss_bits_noise(ra)
        abits = D * rb + 32.0
        anoise = U * rn
        pays = cgain - anoise > lam * abits
        base = U > 0
        if self.support:
            base &= U > self.kappa * np.bincount(a, weights=self.step_noise[take], minlength=A)
        return lam, b, e, stop, take, abits, anoise, pays, base

    def _keep(self, core, prune):
        lam, b, e, stop, take, abits, anoise, pays, base = core
        keep = base & pays if prune else base.copy()
        kt = take & keep[self.vorder]
        counts = kt.sum(axis=1)
        bits = float(np.sum(np.where(kt, b, 0.0)) + np.sum(abits[keep]) + label_bits(counts, self.T + 1))
        return bits, kt, keep

    def bits(self, step, prune) -> float:
        key = (bool(prune), float(step))
        if key not in self.memo:
            core = self._core(step)
            for p in (True, False):
                self.memo[(p, float(step))] = self._keep(core, p)[0]
        return self.memo[key]

    def plan(self, step, prune):
        """(bits, err, kept steps (n, T), kept atoms (A,)) at ``step``."""
        core = self._core(step)
        lam, b, e, stop, take, abits, anoise, pays, base = core
        bits, kt, keep = self._keep(core, prune)
        n = len(self.R)
        err = float(np.sum(self.R[np.arange(n), stop]) + np.sum(np.where(take & ~kt, self.g, 0.0))
                    + np.sum(np.where(kt, e, 0.0)) + np.sum(anoise[keep]))
        return bits, err, kt, keep


@register_codec
class KSVDCodec(Codec):
    """Learned sparse dictionary (see the module).

    n_atoms       dictionary size, 1 .. 65535 (may exceed m1*m2*C: overcomplete); "rd": an upper
                  bound, or "auto" (n_valid / 4, at most 256)
    sparsity      atoms per HRDF during training, >= 1
    tolerance     coding threshold, >= 0 (|H - H^| <= tolerance |H| when relative)
    threshold     "rd" (rate-distortion, for the budget ``bits``; the default), "relative" or
                  "absolute" (these two write the v1 float16 layout)
    max_coefs     most atoms per coded HRDF (None: n_atoms; "rd": 64)
    ksvd_iter     K-SVD sweeps after the mini-batch initialisation, >= 0
    alpha         L1 penalty of the mini-batch initialisation (unit-norm HRDFs), > 0
    random_state  seed
    bits          "rd": the file's budget in bits per valid HRDF value (32: float32), >= 0
    prune         "rd": choose the dictionary's size for the budget and drop atoms that do not
                  pay for themselves (False: every trained atom may be used)
    gamma         "rd": the transfer coded in (1: linear radiance; 1/3: EOB's default)
    noise         "rd": "variance" (the SLF's recorded variance; none recorded: as "off") or "off"
    noise_kappa   the support's factor (0: no support)
    """

    codec_id = "ksvd"
    _params = ("n_atoms", "sparsity", "tolerance", "threshold", "max_coefs", "ksvd_iter", "alpha", "random_state",
               "bits", "prune", "gamma", "noise", "noise_kappa")
    # Parameters added after format v1: left out of a v1 mode's config at their default, so the
    # config stored in an older file reads back equal to itself.
    _added = {"bits": BITS_DEFAULT, "prune": True, "gamma": 1.0, "noise": "off", "noise_kappa": NOISE_KAPPA}
    rate_knob = ("bits", 0.0, 16.0, "linear", False)       # "rd"; v1 thresholds: see __init__

    def __init__(self, n_atoms="auto", sparsity=8, tolerance=0.05, threshold="rd", max_coefs=None,
                 ksvd_iter=2, alpha=0.05, random_state=0, bits=BITS_DEFAULT, prune=True, gamma=1.0, noise="off",
                 noise_kappa=NOISE_KAPPA):
        check_choice("threshold", threshold, THRESHOLDS)
        self.gamma = transfer.check_gamma(gamma)
        check_choice("noise", noise, noise_mod.BASELINE_NOISE)
        check_number("noise_kappa", noise_kappa, 0.0, 1e6)
        if threshold != "rd" and (self.gamma != 1.0 or noise != "off"):
            raise ValueError(f"gamma and noise need threshold='rd', got threshold={threshold!r}")
        self.noise, self.noise_kappa = noise, float(noise_kappa)
        if not (n_atoms == "auto" and threshold == "rd"):
            check_number("n_atoms", n_atoms, 1, 65535, integer=True)
        check_number("sparsity", sparsity, 1, 65535, integer=True)
        check_number("tolerance", tolerance, 0.0)
        if max_coefs is not None:
            check_number("max_coefs", max_coefs, 1, 65535, integer=True)
        check_number("ksvd_iter", ksvd_iter, 0, 1000, integer=True)
        check_number("alpha", alpha, 0.0, lo_open=True)
        check_number("random_state", random_state, 0, 2 ** 32 - 1, integer=True)
        check_number("bits", bits, 0.0, 32.0)
        if not isinstance(prune, bool):
            raise TypeError(f"prune must be True or False, got {prune!r}")
        self.n_atoms = n_atoms if n_atoms == "auto" else int(n_atoms)
        self.sparsity, self.tolerance = int(sparsity), float(tolerance)
        self.threshold, self.max_coefs = threshold, None if max_coefs is None else int(max_coefs)
        self.ksvd_iter, self.alpha, self.random_state = int(ksvd_iter), float(alpha), int(random_state)
        self.bits, self.prune = float(bits), prune
        if threshold != "rd":         # the v1 knob: the OMP tolerance
            self.rate_knob = ("tolerance", 1e-4, 1.0, "log", True)

    def get_config(self) -> dict:
        cfg = super().get_config()
        return cfg if self.threshold == "rd" else v1_config(cfg, self._added)

    def rate_bounds(self, slf) -> tuple[float, float]:
        """The knob's range; "rd": ``bits`` up to where the plan stops changing (every prefix's
        step at the finest its budget search can reach, float32's precision): above it every
        file is that one (but for the bits in its header), so a rate search for a larger file
        ends there at once instead of trying values that all give the same bytes."""
        lo, hi = self.rate_knob[1:3]
        if self.threshold != "rd" or slf is None:
            return lo, hi
        return lo, min(hi, max(self._saturation_bits(as_slf(slf)), lo + 1e-6))

    def _planners(self, X, V, Dict, paths, planners):
        """(A, (R, order), Planner) per dictionary prefix, the planners kept in ``planners`` (the
        dictionary's cache entry) per noise support: the next trial's search asks the same steps."""
        D = X.shape[1]
        # The noise energy each atom's coefficient would hold in each HRDF (independent cells).
        atom_noise = None if V is None else V @ (Dict.T ** 2)                  # (nv, atoms)
        support = atom_noise is not None and self.noise_kappa > 0
        vkey = (self.noise_kappa, data_key(np.ascontiguousarray(V))) if support else None
        for A, (R, order) in paths.items():
            pl = planners.get((A, vkey))
            if pl is None:
                sn = None if not support else \
                    np.take_along_axis(atom_noise, np.maximum(order, 0), axis=1) * (order >= 0)
                pl = planners[(A, vkey)] = Planner(R, order, A, D, self.noise_kappa, sn)
            yield A, (R, order), pl

    def _saturation_bits(self, slf) -> float:
        """The bits per value from which every prefix's budget search ends on its finest step
        (the modelled bits there, the file's fixed cost added, with a margin for the header's
        own length): the most the knob can buy. Learns the dictionary (cached, as an encode)."""
        Hv, X, V, header, sections, _, _ = rd_start(self, slf)
        nv, D = X.shape
        if nv == 0 or not np.any(X):
            return self.rate_knob[2]
        Dict, paths, planners = self._dictionary(X, data_key(Hv))
        peak = float(np.max(np.abs(X)))
        most = 0.0
        for A, (R, order), pl in self._planners(X, V, Dict, paths, planners):
            scale = float(np.sqrt(max(np.sum(R[:, 0]), 1e-300)))
            fine = max(peak * 2.0 ** -24, scale * 1e-15)      # as _plan
            # the step a budget no plan exceeds ends on (every bisection step goes down)
            last = solve_budget(lambda s: -1.0, 0.0, lo=fine, hi=max(scale * 10.0, 2 * fine))
            for pa in ((True, False) if self.prune else (False,)):
                most = max(most, pl.bits(last, pa), pl.bits(fine, pa))
        overhead = len(container.pack(header, sections)) + 8 * 80 + 64   # as rd_start, + the header's bits
        return (most + 8.0 * overhead) / (nv * D)

    def encode(self, slf, device=None, progress=None) -> bytes:
        return self._encode_rd(as_slf(slf)) if self.threshold == "rd" else self._encode_v1(slf)

    # ---------------------------------------------------------------------------- "rd"

    def _dictionary(self, X, Hkey):
        """Trained atoms ordered by the energy their training codes carry, and per candidate
        prefix size the OMP path of every HRDF: (Dict, {A: (R (n, T+1), order (n, T))}, {} for
        the prefixes' planners), learnt once per input (the rate search only changes ``bits``)."""
        nv, D = X.shape
        top = min(AUTO_MAX_ATOMS, max(MIN_PREFIX, nv // 4)) if self.n_atoms == "auto" else self.n_atoms
        T = min(self.max_coefs or RD_MAX_COEFS, D)

        def learn():
            norms = np.linalg.norm(X, axis=1)
            lit = np.flatnonzero(norms > 0)
            Xn = X[lit] / norms[lit, None]
            Dict = learn_dictionary(Xn, top, self.sparsity, self.ksvd_iter, self.alpha, self.random_state)
            use = np.sum(omp(Dict, Xn, n_nonzero=min(self.sparsity, len(Dict))) ** 2, axis=0)
            Dict = Dict[np.argsort(-use, kind="stable")]
            A = len(Dict)
            sizes = [A]
            while self.prune and sizes[-1] // 2 >= MIN_PREFIX:
                sizes.append(sizes[-1] // 2)
            return Dict, {a: omp_path(Dict[:a], X, min(T, a)) for a in sizes}, {}
        return cached(("ksvd-rd", Hkey, top, T, self.sparsity, self.ksvd_iter, self.alpha, self.random_state,
                       self.prune), learn)[0]

    def _planner(self, R, order, A, D, prune_atoms=None, step_noise=None):
        """plan(step) -> (modelled bits, modelled error, kept path steps (n, T), kept atoms (A,));
        ``prune_atoms`` (default: ``prune``) drops the atoms that do not pay for themselves;
        ``step_noise`` (n, T): the noise energy of each path step's coefficient (the support).
        ``plan.bits(step)``: the bits alone, remembered per step (what the budget's search asks)."""
        pl = Planner(R, order, A, D, self.noise_kappa, step_noise)
        prune_atoms = self.prune if prune_atoms is None else prune_atoms

        def plan(step):
            return pl.plan(step, prune_atoms)
        plan.bits = lambda step: pl.bits(step, prune_atoms)
        return plan

    def _plan(self, R, order, A, D, budget_bits, peak, prune_atoms=None, step_noise=None, planner=None):
        """The step whose plan meets the budget: (step, modelled error, kept steps, kept atoms).
        ``planner``: a :class:`Planner` of these paths kept from an earlier encode (its bits per
        step remembered: the rate search's trials ask for many of the same steps)."""
        pl = planner or Planner(R, order, A, D, self.noise_kappa, step_noise)
        pa = self.prune if prune_atoms is None else prune_atoms
        scale = float(np.sqrt(max(np.sum(R[:, 0]), 1e-300)))
        fine = max(peak * 2.0 ** -24, scale * 1e-15)      # as CPCA: float32's precision
        step = solve_budget(lambda s: pl.bits(s, pa), budget_bits, lo=fine, hi=max(scale * 10.0, 2 * fine))
        bits, err, kt, keep = pl.plan(step, pa)
        return step, err, kt, keep

    def _encode_rd(self, slf) -> bytes:
        n, m1, m2, nc = slf.radiance.shape
        D = m1 * m2 * nc
        Hv, X, V, header, sections, budget, timer = rd_start(self, slf)
        nv = len(X)
        lit = np.linalg.norm(X, axis=1) > 0
        if lit.any():
            Dict, paths, planners = self._dictionary(X, data_key(Hv))
            timer.lap("train")
            best = None
            # Per prefix, with and without dropping atoms one by one (the model's per-atom price
            # ignores that users would recode: at high rates keeping them all can model better).
            for A, (R, order), pl in self._planners(X, V, Dict, paths, planners):
                for pa in ((True, False) if self.prune else (False,)):
                    step, err, kt, keep = self._plan(R, order, A, D, budget, float(np.max(np.abs(X))), pa,
                                                     planner=pl)
                    if best is None or err < best[0]:
                        best = (err, A, step, kt, keep, order, R)
            _, A, step, kt, keep, order, R = best
        else:
            Dict, A, step = np.zeros((0, D)), 0, 1.0
            kt, keep, order = np.zeros((nv, 0), bool), np.zeros(0, bool), np.zeros((nv, 0), np.int64)
        timer.lap("plan")
        # Atoms kept (in dictionary order), each at the step its use earns (water-filling).
        kept = np.flatnonzero(keep)
        # The energy each atom's coefficients carry, from the path gains (as the plan priced it).
        atom_step = np.zeros(0, np.float32)
        if kept.size:
            g = np.maximum(R[:, :-1] - R[:, 1:], 0.0)
            U = np.bincount(order[kt], weights=g[kt], minlength=A)[kept]
            atom_step = (step / np.sqrt(np.maximum(U, 1e-300))).astype(np.float32)
        atom_i = np.round(Dict[kept] / atom_step[:, None].astype(np.float64)) if kept.size else np.zeros((0, D))
        Dq = atom_i * atom_step[:, None]
        remap = np.full(max(A, 1), -1, np.int64)
        remap[kept] = np.arange(kept.size)
        # Per HRDF: least squares on the stored atoms of its kept path steps, then quantised.
        count = kt.sum(axis=1)
        support = [remap[order[i, kt[i]]] for i in range(nv)]
        vals = [np.zeros(0)] * nv
        for t in np.unique(count[count > 0]):
            rows = np.flatnonzero(count == t)
            S = np.stack([support[i] for i in rows])                    # (r, t)
            B = Dq[S]                                                  # (r, t, D)
            G = np.einsum("rtd,rsd->rts", B, B) + 1e-12 * np.eye(t)[None] * np.max(np.abs(B)) ** 2
            y = np.einsum("rtd,rd->rt", B, X[rows])
            sol = solve_codes(G, y)
            for j, i in enumerate(rows):
                vals[i] = sol[j]
        vq = [np.round(v / np.float64(np.float32(step))) for v in vals]
        atom_col = [s_[v != 0] for s_, v in zip(support, vq)]            # a value rounding to 0 stores nothing
        vq = [v[v != 0] for v in vq]
        order_cols = [np.argsort(c, kind="stable") for c in atom_col]    # atoms increasing within a texel
        atom_col = [c[o] for c, o in zip(atom_col, order_cols)]
        vq = [v[o] for v, o in zip(vq, order_cols)]
        count = np.array([len(c) for c in atom_col], np.int64)
        cols = np.concatenate(atom_col or [np.zeros(0, np.int64)]).astype(np.int64)
        qv = np.concatenate(vq or [np.zeros(0)])
        timer.lap("code")
        sections.update({"atoms": zigzag(atom_i), "atom_step": atom_step, "count": count.astype(np.uint16),
                         "atom": cols.astype(np.uint16), "value": zigzag(qv),
                         "value_step": np.array([step], np.float32)})
        data = container.pack(header, sections)
        timer.lap("pack")
        self.stats_ = {"seconds": timer.seconds, "bytes": len(data), "raw_bytes": slf.nbytes,
                       "mean_count": float(count.mean()) if nv else 0.0, "atoms": int(kept.size),
                       "atoms_trained": int(len(Dict)), "prefix": int(A), "step": float(step)}
        return data

    def _encode_v1(self, slf) -> bytes:
        slf = as_slf(slf)
        Hv, X, timer = valid_rows(slf)
        D = X.shape[1]
        norms = np.linalg.norm(X, axis=1)
        lit = np.flatnonzero(norms > 0)
        Xn = X[lit] / norms[lit, None]
        if lit.size:
            key = ("ksvd-dict", data_key(Hv), self.n_atoms, self.sparsity, self.ksvd_iter, self.alpha, self.random_state)
            Dict, _ = cached(key, lambda: learn_dictionary(Xn, self.n_atoms, self.sparsity, self.ksvd_iter, self.alpha,
                                                           self.random_state))
        else:
            Dict = np.zeros((0, D))
        timer.lap("train")
        atoms = Dict.astype(np.float16)
        Dq = atoms.astype(np.float64)
        cap = min(self.max_coefs or len(Dq), len(Dq))
        if self.threshold == "relative":
            A = omp(Dq, Xn, tol2=self.tolerance ** 2, norms2=np.ones(len(Xn))) * norms[lit, None]
        else:
            A = omp(Dq, X[lit], tol2=self.tolerance ** 2, norms2=norms[lit] ** 2)
        over = np.flatnonzero(np.count_nonzero(A, axis=1) > cap)
        if over.size:   # OMP is greedy: its first `cap` atoms are the path the tolerance run took
            A[over] = omp(Dq, X[lit[over]], n_nonzero=cap)
        timer.lap("code")
        count = np.zeros(len(X), np.int64)
        count[lit] = np.count_nonzero(A, axis=1)
        offset = np.concatenate([[0], np.cumsum(count)])
        rows, cols = np.nonzero(A)                          # row-major: per texel, atoms increasing
        vals = A[rows, cols]
        mant, expo = quantise16(vals[:, None], offset)
        header, sections = geometry_parts(slf)
        header["codec"] = self.get_config()
        sections.update({"atoms": atoms, "count": count.astype(np.uint16), "exponent": expo,
                         "atom": cols.astype(np.uint16), "value": mant[:, 0]})
        data = container.pack(header, sections)
        timer.lap("pack")
        self.stats_ = {"seconds": timer.seconds, "bytes": len(data), "raw_bytes": slf.nbytes,
                       "mean_count": float(count.mean()) if len(X) else 0.0, "atoms": len(atoms)}
        return data

    @classmethod
    def _read_rd(cls, sections, D, nv):
        """The "rd" layout -> the v1 tables the decode kernel reads (float16 atoms; per texel
        float16 value mantissas under a power-of-two exponent)."""
        az = sections.get("atoms", np.zeros(0, np.uint8))
        atoms_i = unzigzag(section(sections, "atoms", az.dtype, (-1, D)), "atoms")
        A = len(atoms_i)
        astep = steps_section(sections.get("atom_step"), "atom_step", A)
        vstep = steps_section(sections.get("value_step"), "value_step", 1)
        count = section(sections, "count", np.uint16, (nv,))
        offset = np.concatenate([[0], np.cumsum(count, dtype=np.int64)])
        atom = section(sections, "atom", np.uint16, (int(offset[-1]),))
        vz = sections.get("value", np.zeros(0, np.uint8))
        value = unzigzag(section(sections, "value", vz.dtype, (int(offset[-1]),)), "value") * vstep[0]
        with np.errstate(over="ignore", invalid="ignore"):
            atoms = (atoms_i * astep[:, None]).astype(np.float16)
            mant, expo = quantise16(value[:, None], offset)
        return atoms, count, expo, offset, atom, mant[:, 0]

    @classmethod
    def decode_parts(cls, header, sections, device=None):
        geo = geometry_from(header, sections, per_texel="count")
        n, m1, m2, c = geo["shape"]
        D = m1 * m2 * c
        nv = int(geo["mask"].sum())
        if "value_step" in sections:
            atoms, count, expo, offset, atom, value = cls._read_rd(sections, D, nv)
            if atom.size and int(atom.max()) >= len(atoms):
                raise FormatError(f"a code names atom {int(atom.max())} of {len(atoms)}")
            if not (np.all(np.isfinite(atoms)) and np.all(np.isfinite(value))):
                raise FormatError("atoms or values hold non-finite values")
            return noise_mod.decoded_back(
                assemble(geo, kernels.ksvd_decode(atoms, offset, atom, value, expo, m1, m2, c, runtime=device)),
                header, FormatError)
        atoms = section(sections, "atoms", np.float16, (-1, D))
        count = section(sections, "count", np.uint16, (nv,))
        expo = section(sections, "exponent", np.int8, (nv,))
        offset = np.concatenate([[0], np.cumsum(count, dtype=np.int64)])
        atom = section(sections, "atom", np.uint16, (int(offset[-1]),))
        value = section(sections, "value", np.float16, (int(offset[-1]),))
        if atom.size and int(atom.max()) >= len(atoms):
            raise FormatError(f"a code names atom {int(atom.max())} of {len(atoms)}")
        if not (np.all(np.isfinite(atoms)) and np.all(np.isfinite(value))):
            raise FormatError("atoms or values hold non-finite values")
        return assemble(geo, kernels.ksvd_decode(atoms, offset, atom, value, expo, m1, m2, c, runtime=device))
