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
|H| (relative) or absolute, at most ``max_coefs`` atoms per HRDF: like CEOB's greedy coding,
the count varies per texel, and ``tolerance`` is the continuous rate knob.

Storage: atoms float16 (unit norm); per texel a count (uint16) and exponent (int8); the codes
as (atom uint16, value float16 mantissa) pairs.
"""
from __future__ import annotations

import warnings

import numpy as np

from .. import container
from ..cache import cached, data_key
from ..codecs import Codec, register_codec
from ..coding import THRESHOLDS
from ..container import FormatError
from ..layout import Timer, as_slf, assemble, check_choice, check_number, geometry_from, geometry_parts, section
from . import kernels
from .float16 import quantise16

MAX_TRAIN = 20000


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


@register_codec
class KSVDCodec(Codec):
    """Learned sparse dictionary (see the module).

    n_atoms       dictionary size, 1 .. 65535 (may exceed m1*m2*C: overcomplete)
    sparsity      atoms per HRDF during training, >= 1
    tolerance     coding threshold, >= 0 (|H - H^| <= tolerance |H| when relative)
    threshold     "relative" or "absolute"
    max_coefs     most atoms per coded HRDF (None: n_atoms)
    ksvd_iter     K-SVD sweeps after the mini-batch initialisation, >= 0
    alpha         L1 penalty of the mini-batch initialisation (unit-norm HRDFs), > 0
    random_state  seed
    """

    codec_id = "ksvd"
    _params = ("n_atoms", "sparsity", "tolerance", "threshold", "max_coefs", "ksvd_iter", "alpha", "random_state")
    rate_knob = ("tolerance", 1e-4, 1.0, "log", True)

    def __init__(self, n_atoms=256, sparsity=8, tolerance=0.05, threshold="relative", max_coefs=None,
                 ksvd_iter=2, alpha=0.05, random_state=0):
        check_number("n_atoms", n_atoms, 1, 65535, integer=True)
        check_number("sparsity", sparsity, 1, 65535, integer=True)
        check_number("tolerance", tolerance, 0.0)
        check_choice("threshold", threshold, THRESHOLDS)
        if max_coefs is not None:
            check_number("max_coefs", max_coefs, 1, 65535, integer=True)
        check_number("ksvd_iter", ksvd_iter, 0, 1000, integer=True)
        check_number("alpha", alpha, 0.0, lo_open=True)
        check_number("random_state", random_state, 0, 2 ** 32 - 1, integer=True)
        self.n_atoms, self.sparsity, self.tolerance = int(n_atoms), int(sparsity), float(tolerance)
        self.threshold, self.max_coefs = threshold, None if max_coefs is None else int(max_coefs)
        self.ksvd_iter, self.alpha, self.random_state = int(ksvd_iter), float(alpha), int(random_state)

    def encode(self, slf, device=None, progress=None) -> bytes:
        slf = as_slf(slf)
        n, m1, m2, nc = slf.radiance.shape
        D = m1 * m2 * nc
        timer = Timer()
        Hv = slf.radiance[slf.mask]
        X = Hv.reshape(len(Hv), D).astype(np.float64)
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
    def decode_parts(cls, header, sections, device=None):
        geo = geometry_from(header, sections, per_texel="count")
        n, m1, m2, c = geo["shape"]
        D = m1 * m2 * c
        nv = int(geo["mask"].sum())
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
