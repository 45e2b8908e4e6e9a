"""Training of exemplar orthonormal bases (EOB, Gurumoorthy et al. 2010) for one cluster.

Minimise  E = sum_i |H_i - U_a S_i V_a^T|^2  with |S_i|_0 <= T, over K exemplar pairs (U_a, V_a)
(orthonormal m1 x m1 and m2 x m2) and the assignment a(i). Each iteration:

1. assignment: project every training HRDF on every exemplar, keep its T largest coefficients
   (project.cl), assign it to the exemplar with the least residual; E = sum of those residuals;
2. per exemplar, with its members and their top-T codes S_i:
   U_a <- polar factor of sum_i H_i V_a S_i^T   (orthogonal Procrustes, SVD in float64),
   re-threshold S_i with the new U_a (project.cl),
   V_a <- polar factor of sum_i H_i^T U_a S_i;
   the update is kept only if the members' residual did not rise (float32 rounding could
   otherwise undo the monotone descent each exact step guarantees);
3. an exemplar left without members is re-seeded from the worst-fit HRDFs.

Stops when the relative drop of E is below ``tol`` or after ``max_iter`` iterations. Sums of
residuals use math.fsum (exact, order-independent), so "E never rises" holds to the last bit.
Several clusters train in lockstep (:func:`train_clusters`, what :func:`train_cluster` runs on
one): each step's projections are one launch for all of them, each cluster's result its own.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from .. import kernels


def polar(Z: np.ndarray, prev: np.ndarray | None = None, eps: float = 1e-9) -> np.ndarray:
    """The orthonormal polar factor of Z (nearest orthonormal matrix): Z = P diag(s) Q^T -> P Q^T.

    Where Z leaves directions undetermined (rank deficiency; Z = 0 for an exemplar without
    signal), ``Z + eps |Z| prev`` keeps them as in ``prev`` instead of an arbitrary SVD basis.
    """
    Z = np.asarray(Z, np.float64)
    return polars(Z[None], None if prev is None else np.asarray(prev, np.float64)[None], eps)[0]


def polars(Z: np.ndarray, prev: np.ndarray | None = None, eps: float = 1e-9) -> np.ndarray:
    """:func:`polar` of each matrix of a stack Z (k, m, m) (``prev`` (k, m, m) or None), in one
    batched SVD: each result bit for bit the matrix's alone."""
    Z = np.asarray(Z, np.float64)
    # The polar factor of c Z (c > 0) is that of Z: scale to max |z| = 1 first, so |Z|^2 can
    # neither overflow (HDR sums of 1e300) nor lose the eps |Z| prev term to underflow (1e-300).
    peak = np.max(np.abs(Z), axis=(1, 2)) if Z.size else np.zeros(len(Z))
    if not np.all(np.isfinite(peak)):
        raise ValueError("polar: Z holds non-finite values")
    Z = Z / np.where(peak > 0, peak, 1.0)[:, None, None]
    if prev is not None:
        size = np.array([np.linalg.norm(z) if p > 0 else 1.0 for z, p in zip(Z, peak)])
        Z = Z + (eps * size)[:, None, None] * np.asarray(prev, np.float64)
    P, _, Qt = np.linalg.svd(Z)
    return P @ Qt


def bases_of(H: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(U, V) that diagonalise a set of HRDFs (n, m1, m2, C) jointly: eigenvectors of
    sum H H^T and sum H^T H over HRDFs and channels (one HRDF: its own SVD bases)."""
    Hd = np.asarray(H, np.float64)
    Gu = np.einsum("nijc,nkjc->ik", Hd, Hd)
    Gv = np.einsum("nijc,nikc->jk", Hd, Hd)
    _, U = np.linalg.eigh(Gu)
    _, V = np.linalg.eigh(Gv)
    return U[:, ::-1].copy(), V[:, ::-1].copy()


def dct_basis(m: int) -> np.ndarray:
    """(m, m) orthonormal DCT-II basis as columns; column 0 is the constant 1/sqrt(m)."""
    i = np.arange(m) + 0.5
    C = np.cos(np.pi * np.outer(i, np.arange(m)) / m) * np.sqrt(2.0 / m)
    C[:, 0] = np.sqrt(1.0 / m)
    return C


def dense_codes(idx, val, count, m1, m2):
    """(P, m1, m2, C) dense S from the (P, kmax) sparse output of kernels.project."""
    P, kmax, nc = val.shape
    S = np.zeros((P, m1 * m2, nc))
    live = np.arange(kmax)[None, :] < count[:, None]
    rows = np.repeat(np.arange(P), kmax).reshape(P, kmax)
    S[rows[live], idx[live].astype(np.int64)] = val[live]
    return S.reshape(P, m1, m2, nc)


def procrustes_u(H, V, S) -> np.ndarray:
    """sum_i H_i V S_i^T over HRDFs and channels (H, S: (n, m1, m2, C); V: (m2, m2)), whose polar
    factor is the best U for fixed V and codes S; in two matrix products (BLAS), not an einsum's
    loops (which took a third of the training's time)."""
    n, m1, m2, nc = H.shape
    HV = (H.transpose(0, 1, 3, 2).reshape(-1, m2) @ V).reshape(n, m1, nc, m2)       # (n, i, c, q)
    return np.tensordot(HV, S, axes=([0, 2, 3], [0, 3, 2]))


def procrustes_v(H, U, S) -> np.ndarray:
    """sum_i H_i^T U S_i over HRDFs and channels: the polar factor's argument for V given U, S."""
    UH = np.tensordot(U, H, axes=([0], [1]))                                           # (p, n, j, c)
    return np.tensordot(UH, S, axes=([0, 1, 3], [1, 0, 3]))


@dataclass
class TrainResult:
    U: np.ndarray                    # (K, m1, m1) float64, orthonormal
    V: np.ndarray                    # (K, m2, m2)
    energy: list = field(default_factory=list)   # E after each assignment
    seconds: list = field(default_factory=list)  # wall time at each energy
    reseeded: int = 0
    reverted: int = 0


def train_cluster(H: np.ndarray, n_exemplars: int, sparsity: int, max_iter: int = 20, tol: float = 1e-3,
                  rng: np.random.Generator | None = None, runtime=None, on_iteration=None) -> TrainResult:
    """Train min(n_exemplars, len(H)) exemplar pairs on HRDFs H (n, m1, m2, C) float32."""
    cb = None if on_iteration is None else (lambda c, it, E: on_iteration(it, E))    # noqa: E731
    return train_clusters([H], n_exemplars, sparsity, max_iter, tol, [rng], runtime, cb)[0]


class _Cluster:
    """One cluster's state while :func:`train_clusters` trains it."""

    def __init__(self, H, n_exemplars, rng):
        self.H = np.ascontiguousarray(H, np.float32)
        self.n, m1, m2, _ = self.H.shape
        self.rng = np.random.default_rng(0) if rng is None else rng
        self.live = self.n > 0 and bool(np.any(self.H))
        self.K = max(1, min(int(n_exemplars), self.n)) if self.live else 0
        self.Hd = self.H.astype(np.float64)
        self.out = TrainResult(np.zeros((self.K, m1, m1)), np.zeros((self.K, m2, m2)))


def _project(clusters, U, V, pairs, T, runtime, coeffs=False):
    """kernels.project over every cluster's pairs at once: ``U``, ``V`` and ``pairs`` are per
    cluster (its bases (K, m, m); its (HRDF, exemplar) pairs, numbered within it) -> the outputs
    split back per cluster. One launch for all: each pair's result is its own (bit for bit as
    alone), and a launch costs more than the small clusters' work."""
    h_off = np.cumsum([0] + [c.n for c in clusters])
    e_off = np.cumsum([0] + [len(u) for u in U])
    ph = np.concatenate([h + o for (h, _), o in zip(pairs, h_off)])
    pe = np.concatenate([a + o for (_, a), o in zip(pairs, e_off)])
    got = kernels.project(np.concatenate([c.H for c in clusters]), np.concatenate(U), np.concatenate(V), ph, pe,
                          kmax=T, coeffs=coeffs, runtime=runtime)
    ends = np.cumsum([len(h) for h, _ in pairs])[:-1]
    return list(zip(*(np.split(x, ends) for x in got)))


def train_clusters(Hs, n_exemplars: int, sparsity: int, max_iter: int = 20, tol: float = 1e-3, rngs=None,
                   runtime=None, on_iteration=None) -> list:
    """:func:`train_cluster` for each cluster of HRDFs in ``Hs`` (each (n, m1, m2, C) float32,
    with its own generator of ``rngs``), the clusters in lockstep: each step's projections run
    once for all clusters still iterating (the results are each cluster's alone, bit for bit;
    the launches are fewer by the number of clusters). ``on_iteration(cluster, it, E)``."""
    rngs = [None] * len(Hs) if rngs is None else rngs
    todo = [_Cluster(H, n_exemplars, r) for H, r in zip(Hs, rngs)]
    live = [c for c in todo if c.live]
    if not live:
        return [c.out for c in todo]
    m1, m2 = live[0].H.shape[1:3]
    T = min(int(sparsity), m1 * m2)
    t0 = time.perf_counter()
    # Initialisation, k-means++ style: each new exemplar is the SVD basis of one HRDF drawn with
    # probability proportional to its residual under the exemplars chosen so far.
    best = {id(c): np.sum(c.Hd ** 2, axis=(1, 2, 3)) for c in live}
    for a in range(max(c.K for c in live)):
        now = [c for c in live if a < c.K]
        for c in now:
            b = best[id(c)]
            seed = int(c.rng.choice(c.n, p=b / b.sum() if b.sum() > 0 else None))
            c.out.U[a], c.out.V[a] = bases_of(c.H[seed:seed + 1])
        got = _project(now, [c.out.U for c in now], [c.out.V for c in now],
                       [(np.arange(c.n), np.full(c.n, a)) for c in now], T, runtime)
        for c, (r, _) in zip(now, got):
            best[id(c)] = np.minimum(best[id(c)], r)
    for it in range(max_iter + 1):
        pairs = [(np.repeat(np.arange(c.n), c.K), np.tile(np.arange(c.K), c.n)) for c in live]
        got = _project(live, [c.out.U for c in live], [c.out.V for c in live], pairs, T, runtime, coeffs=True)
        going = []
        for c, (res, cnt, idx, val) in zip(live, got):
            n, K, out = c.n, c.K, c.out
            res = res.reshape(n, K)
            c.assign = np.argmin(res, axis=1)
            c.res, c.codes = res, (cnt, idx, val)
            c.pick = np.arange(n) * K + c.assign
            E = math.fsum(res[np.arange(n), c.assign])
            out.energy.append(E)
            out.seconds.append(time.perf_counter() - t0)
            if on_iteration is not None:
                on_iteration(todo.index(c), it, E)
            if it == max_iter or E == 0.0:
                continue
            if it > 0 and (out.energy[-2] - E) <= tol * out.energy[-2]:
                continue
            going.append(c)
        live = going
        if not live:
            break
        _update(live, T, runtime)
    return [c.out for c in todo]


def _update(clusters, T, runtime):
    """One iteration's exemplar updates (step 2 and 3 of the module) of every cluster, from its
    assignment. The exemplars' updates are independent of each other (each reads its own members
    and pair only), so each of the two projections runs once for all of them: the members grouped
    by exemplar, every pair with its own exemplar's new bases."""
    for c in clusters:
        n, K, U, V = c.n, c.K, c.out.U, c.out.V
        m1, m2 = c.H.shape[1:3]
        cnt, idx, val = c.codes
        worst = np.argsort(-c.res[np.arange(n), c.assign], kind="stable")
        c.order = np.argsort(c.assign, kind="stable")          # the members of exemplar a: order[start[a]:end[a]]
        sizes = np.bincount(c.assign, minlength=K)
        c.end = np.cumsum(sizes)
        c.start = c.end - sizes
        c.ids = np.flatnonzero(sizes)                          # the exemplars with members
        c.groups = {a: c.order[c.start[a]:c.end[a]] for a in c.ids}
        c.Un, c.Vn = U.copy(), V.copy()
        for a in range(K):
            if a not in c.groups:
                # Re-seed from the worst-fit HRDFs: the next assignment takes it only if it helps.
                U[a], V[a] = bases_of(c.H[worst[:max(1, n // K)]])
                c.out.reseeded += 1
        S = dense_codes(idx[c.pick], val[c.pick], cnt[c.pick], m1, m2)          # every member's codes
        if c.ids.size:
            Z = np.stack([procrustes_u(c.Hd[c.groups[a]], V[a], S[c.groups[a]]) for a in c.ids])
            c.Un[c.ids] = polars(Z, U[c.ids])
    pairs = [(c.order, c.assign[c.order]) for c in clusters]
    got = _project(clusters, [c.Un for c in clusters], [c.out.V for c in clusters], pairs, T, runtime, coeffs=True)
    for c, (_, c1, i1, v1) in zip(clusters, got):
        m1, m2 = c.H.shape[1:3]
        S = dense_codes(i1, v1, c1, m1, m2)                                  # in the members' order
        if c.ids.size:
            Z = np.stack([procrustes_v(c.Hd[c.groups[a]], c.Un[a], S[c.start[a]:c.end[a]]) for a in c.ids])
            c.Vn[c.ids] = polars(Z, c.out.V[c.ids])
    got = _project(clusters, [c.Un for c in clusters], [c.Vn for c in clusters], pairs, T, runtime)
    for c, (r2, _) in zip(clusters, got):
        for a, members in c.groups.items():
            # kept only if the members' residual did not rise (float32 rounding, see the module)
            if math.fsum(r2[c.start[a]:c.end[a]]) <= math.fsum(c.res[members, a]):
                c.out.U[a], c.out.V[a] = c.Un[a], c.Vn[a]
            else:
                c.out.reverted += 1
