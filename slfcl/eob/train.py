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
    # The polar factor of c Z (c > 0) is that of Z: scale to max |z| = 1 first, so |Z|^2 can
    # neither overflow (HDR sums of 1e300) nor lose the eps |Z| prev term to underflow (1e-300).
    peak = float(np.max(np.abs(Z))) if Z.size else 0.0
    if peak > 0 and np.isfinite(peak):
        Z = Z / peak
    elif not np.isfinite(peak):
        raise ValueError("polar: Z holds non-finite values")
    if prev is not None:
        Z = Z + eps * (np.linalg.norm(Z) if peak > 0 else 1.0) * np.asarray(prev, np.float64)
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
    rng = np.random.default_rng(0) if rng is None else rng
    H = np.ascontiguousarray(H, np.float32)
    n, m1, m2, nc = H.shape
    if n == 0 or not np.any(H):
        return TrainResult(np.zeros((0, m1, m1)), np.zeros((0, m2, m2)))  # nothing to fit
    T = min(int(sparsity), m1 * m2)
    K = max(1, min(int(n_exemplars), n))
    Hd = H.astype(np.float64)
    t0 = time.perf_counter()

    def residuals(U, V, members, exemplar, coeffs=False):
        return kernels.project(H, U, V, members, exemplar, kmax=T, coeffs=coeffs, runtime=runtime)

    # Initialisation, k-means++ style: each new exemplar is the SVD basis of one HRDF drawn with
    # probability proportional to its residual under the exemplars chosen so far.
    U = np.zeros((K, m1, m1))
    V = np.zeros((K, m2, m2))
    best = np.sum(Hd ** 2, axis=(1, 2, 3))
    for a in range(K):
        w = best / best.sum() if best.sum() > 0 else None
        seed = int(rng.choice(n, p=w))
        U[a], V[a] = bases_of(H[seed:seed + 1])
        r, _ = residuals(U, V, np.arange(n), np.full(n, a))
        best = np.minimum(best, r)

    out = TrainResult(U, V)
    all_h = np.repeat(np.arange(n), K)
    all_a = np.tile(np.arange(K), n)
    for it in range(max_iter + 1):
        res, cnt, idx, val = residuals(U, V, all_h, all_a, coeffs=True)
        res = res.reshape(n, K)
        assign = np.argmin(res, axis=1)
        pick = np.arange(n) * K + assign
        E = math.fsum(res[np.arange(n), assign])
        out.energy.append(E)
        out.seconds.append(time.perf_counter() - t0)
        if on_iteration is not None:
            on_iteration(it, E)
        if it == max_iter or E == 0.0:
            break
        if it > 0 and (out.energy[-2] - E) <= tol * out.energy[-2]:
            break
        worst = np.argsort(-res[np.arange(n), assign], kind="stable")
        # The exemplars' updates are independent of each other (each reads its own members and
        # pair only), so each of the two projections runs once for all of them: the members
        # grouped by exemplar, every pair with its own exemplar's new bases.
        order = np.argsort(assign, kind="stable")          # the members of exemplar a: order[start[a]:end[a]]
        sizes = np.bincount(assign, minlength=K)
        end = np.cumsum(sizes)
        start = end - sizes
        groups = {a: order[start[a]:end[a]] for a in range(K) if sizes[a]}
        Un, Vn = U.copy(), V.copy()
        for a in range(K):
            if a not in groups:
                # Re-seed from the worst-fit HRDFs: the next assignment takes it only if it helps.
                U[a], V[a] = bases_of(H[worst[:max(1, n // K)]])
                out.reseeded += 1
                continue
            members = groups[a]
            p = pick[members]
            S = dense_codes(idx[p], val[p], cnt[p], m1, m2)
            Un[a] = polar(procrustes_u(Hd[members], V[a], S), U[a])
        _, c1, i1, v1 = kernels.project(H, Un, V, order, assign[order], kmax=T, coeffs=True, runtime=runtime)
        for a, members in groups.items():
            at = slice(start[a], end[a])
            S = dense_codes(i1[at], v1[at], c1[at], m1, m2)
            Vn[a] = polar(procrustes_v(Hd[members], Un[a], S), V[a])
        r2, _ = kernels.project(H, Un, Vn, order, assign[order], kmax=T, runtime=runtime)
        for a, members in groups.items():
            # kept only if the members' residual did not rise (float32 rounding, see the module)
            if math.fsum(r2[start[a]:end[a]]) <= math.fsum(res[members, a]):
                U[a], V[a] = Un[a], Vn[a]
            else:
                out.reverted += 1
    return out
