"""CPCACodec: clustered principal component analysis (CPCA; Sloan et al. 2003, as used for SLFs
by Miandji et al. 2011).

Encoding:
 1. K-means (:func:`slfcl.cluster.kmeans`) of the vectorised HRDFs x_i (m1*m2*C values) into ``n_clusters``;
 2. per cluster the mean mu_k and the principal components (SVD of the centred members, float64);
 3. allocation of components to clusters: ``"uniform"`` gives every cluster ``n_components``
    (classic CPCA); ``"greedy"`` spends round(n_components * K) components on the
    clusters where each buys the most squared error per stored byte (eigenvalue / (D + n_k)
    float16 values), so ``n_components`` is a near-continuous rate knob and the bytes go where
    the error is;
 4. ``iterations`` rounds of reassignment of every HRDF to the cluster that reconstructs it with
    the least error, then steps 2-3 again (stops early when no HRDF moves);
 5. weights w_i = least squares on the *stored* (float16) components and mean, so quantisation of
    the bases is not compounded by projecting on bases the decoder does not have.

Allocation ``"rd"`` (the default) chooses the dictionary for the data and the budget instead:
``bits`` (bits per stored HRDF value of the whole file, the continuous rate knob) sets a byte
budget; for every number of clusters K up to ``n_clusters`` (1, 2, 4, ... and the bound; "auto":
up to n_valid / 16, at most 64) the uniform quantisation step s that meets the budget is solved
for with the Gaussian rate model of :mod:`slfcl.baselines.quant`, where a component stays only
while the error it removes exceeds its own bytes (weights and entries) at the exchange rate of
that step, and the K with the least modelled error wins (a cluster pays for its mean and labels
the same way). Every value is stored at the precision the step implies, water-filled: weights at
s, component k of eigenvalue l at s / sqrt(l) (its error reaches every member through its
weights), a cluster mean of n members at s / sqrt(n); integers zigzag-coded, entropy-coded by
the container's zstd. ``n_components`` is then an upper bound per cluster ("auto": none).

Knowledge ("rd" only; the same as EOB's, :mod:`slfcl.noise`): ``gamma`` < 1 codes the transfer's
domain (:mod:`slfcl.transfer`, recorded in the header; decoding takes it back, and such a file is
shaded from its decoded SLF: the CPCA shader sums codes linearly). ``noise = "variance"`` uses the
capture's per-cell variance (through the transfer's derivative): component j of cluster k holds
the members' noise energy N_j = sum_d P_jd^2 sum_i var_id; rule ``"support"`` keeps it only where
its eigenvalue (the members' energy in it) exceeds ``noise_kappa`` N_j (EOB's noise-support
principle), rule ``"wiener"`` keeps it where the eigenvalue exceeds N_j and shrinks its weights by
1 - N_j / eigenvalue ("wiener" measured above "support" on builtin:spheres: docs/baselines.md).

Storage of "greedy" / "uniform" (the v1 layout: float16 everywhere, with power-of-two scales
where values are HDR): components float16 as they are (orthonormal rows, |entries| <= 1); means as float16 mantissas
under a per-cluster exponent; per texel its cluster (uint16), an exponent (int8) and q_k float16
weight mantissas. The container's zstd (byte-shuffled) squeezes what float16 leaves.
Storage of "rd": the same sections but ``mean``, ``components`` and ``weight`` hold zigzag-coded
integers (uint8/16/32) and ``mean_step`` (K,), ``component_step`` (R,), ``weight_step`` (1,)
float32 their steps, no exponents (docs/FORMAT.md).
"""
from __future__ import annotations

import numpy as np

from .. import cluster, container
from .. import noise as noise_mod
from .. import transfer
from ..cache import cached, data_key
from ..codecs import CellCache, Codec, Shader, register_codec
from ..container import FormatError
from ..layout import (as_slf, assemble, check_choice, check_number, check_shadeable, geometry_from,
                      geometry_parts, section)
from . import kernels
from .float16 import quantise16
from .quant import (LAMBDA_PER_BIT, gauss_bits, gauss_noise, label_bits, rd_start, solve_budget, steps_section,
                    unzigzag, v1_config, valid_rows, zigzag)
from .reference import shade_cpca

ALLOCATIONS = ("rd", "greedy", "uniform")
AUTO_MAX_CLUSTERS = 64
BITS_DEFAULT = 1.6          # 20:1 for float32 radiance
NOISE_KAPPA = 4.0           # as EOB's noise support
NOISE_RULES = ("support", "wiener")


def cluster_pca(X: np.ndarray, labels: np.ndarray, max_q: int):
    """Per cluster (mean, components (r, D), eigenvalues (r,)) with r <= max_q, r < members."""
    out = []
    for k in range(int(labels.max()) + 1):
        Y = X[labels == k]
        mu = Y.mean(axis=0)
        r = min(max_q, len(Y) - 1, X.shape[1])
        if r <= 0:
            out.append((mu, np.zeros((0, X.shape[1])), np.zeros(0)))
            continue
        _, s, Vt = np.linalg.svd(Y - mu, full_matrices=False)
        out.append((mu, Vt[:r], s[:r] ** 2))
    return out


def cluster_pca_gram(X: np.ndarray, labels: np.ndarray):
    """As :func:`cluster_pca` with every component, from the eigenvectors of the smaller Gram
    matrix (members x members or D x D; float64): cheaper than an SVD, and the "rd" allocation
    needs the whole spectrum of every candidate clustering."""
    out = []
    D = X.shape[1]
    for k in range(int(labels.max()) + 1):
        Y = X[labels == k]
        mu = Y.mean(axis=0)
        Y = Y - mu
        r = min(len(Y) - 1, D)
        if r <= 0:
            out.append((mu, np.zeros((0, D)), np.zeros(0)))
            continue
        if len(Y) <= D:
            w, U = np.linalg.eigh(Y @ Y.T)
            w, U = w[::-1][:r], U[:, ::-1][:, :r]
            ok = w > w[0] * 1e-24 if w.size and w[0] > 0 else np.zeros(r, bool)
            w, U = w[ok], U[:, ok]
            P = (U.T @ Y) / np.sqrt(w)[:, None]
        else:
            w, V = np.linalg.eigh(Y.T @ Y)
            w, P = w[::-1][:r], V[:, ::-1][:, :r].T
            ok = w > (w[0] * 1e-24 if w.size and w[0] > 0 else np.inf)
            w, P = w[ok], P[ok]
        out.append((mu, P, np.maximum(w, 0.0)))
    return out


def allocate(pcas, sizes, n_components, allocation, D) -> np.ndarray:
    """Components per cluster: uniform, or the round(n_components * K) (cluster, component)
    pairs of largest eigenvalue per stored value (D + cluster size)."""
    K = len(pcas)
    avail = np.array([len(p[2]) for p in pcas])
    if allocation == "uniform":
        return np.minimum(int(n_components), avail)
    total = int(round(n_components * K))
    gain = np.concatenate([p[2] / (D + s) for p, s in zip(pcas, sizes)])
    owner = np.concatenate([np.full(len(p[2]), k) for k, p in enumerate(pcas)])
    rank = np.concatenate([np.arange(len(p[2])) for p in pcas])
    # Eigenvalues fall within a cluster, so the best `total` pairs are prefixes of each cluster.
    pick = np.lexsort((rank, owner, -gain))[:total]
    return np.bincount(owner[pick], minlength=K)


def nearest_cluster(X, pcas, q) -> np.ndarray:
    """Per row of X the cluster whose mean and first q[k] components reconstruct it best:
    |x - mu|^2 - |P^T (x - mu)|^2 (float64)."""
    err = np.empty((len(X), len(pcas)))
    for k, (mu, P, _) in enumerate(pcas):
        Y = X - mu
        err[:, k] = np.sum(Y * Y, axis=1) - np.sum((Y @ P[:q[k]].T) ** 2, axis=1)
    return np.argmin(err, axis=1)


@register_codec
class CPCACodec(Codec):
    """Clustered PCA (see the module for the algorithm and storage).

    n_clusters    K-means clusters, 1 .. 65535 ("rd": an upper bound, or "auto")
    n_components  components per cluster (mean, when allocation is "greedy": may be fractional;
                  "rd": an upper bound per cluster, or "auto")
    allocation    "rd" (dictionary and precision chosen for the budget ``bits``, the default),
                  "greedy" (error per byte across clusters) or "uniform" (classic CPCA); the
                  last two write the v1 float16 layout
    iterations    rounds of reassignment by reconstruction error after K-means, >= 0
    random_state  seed of K-means
    bits          "rd" only: the file's budget in bits per valid HRDF value (32: float32), >= 0
    prune         "rd" only: choose the number of clusters for the budget and keep a component
                  only while it pays for itself (False: n_clusters clusters, every component up
                  to n_components; only the step is chosen for the budget)
    gamma         "rd" only: the transfer coded in (1: linear radiance; 1/3: EOB's default)
    noise         "rd" only: "variance" (the SLF's recorded variance; none recorded: as "off") or "off"
    noise_kappa   the support's factor (rule "support"; 0: keep every component)
    noise_rule    "support" or "wiener" (see the module)
    """

    codec_id = "cpca"
    shader = Shader(files=("footprint.cl", "cpca_shade.cl", "shade.cl"), kernel="shade",
                    tables=("records", "weights", "means", "comps"), refs=("means", "weights", None, "comps"),
                    bound="MAXQ", twin=shade_cpca, cells=CellCache("cpca_cells.cl", "cpca_decode_cells"))
    _params = ("n_clusters", "n_components", "allocation", "iterations", "random_state", "bits", "prune",
               "gamma", "noise", "noise_kappa", "noise_rule")
    # Parameters added after format v1: left out of a v1 mode's config at their default, so the
    # config stored in an older file reads back equal to itself.
    _added = {"bits": BITS_DEFAULT, "prune": True, "gamma": 1.0, "noise": "off", "noise_kappa": NOISE_KAPPA,
              "noise_rule": "support"}
    rate_knob = ("bits", 0.0, 16.0, "linear", False)       # "rd"; v1 allocations: see __init__

    def __init__(self, n_clusters="auto", n_components="auto", allocation="rd", iterations=2, random_state=0,
                 bits=BITS_DEFAULT, prune=True, gamma=1.0, noise="off", noise_kappa=NOISE_KAPPA,
                 noise_rule="support"):
        check_choice("allocation", allocation, ALLOCATIONS)
        self.gamma = transfer.check_gamma(gamma)
        check_choice("noise", noise, noise_mod.BASELINE_NOISE)
        check_number("noise_kappa", noise_kappa, 0.0, 1e6)
        check_choice("noise_rule", noise_rule, NOISE_RULES)
        if allocation != "rd" and (self.gamma != 1.0 or noise != "off"):
            raise ValueError(f"gamma and noise need allocation='rd', got allocation={allocation!r}")
        self.noise, self.noise_kappa, self.noise_rule = noise, float(noise_kappa), noise_rule
        if allocation == "uniform" and isinstance(n_components, (int, float)) and not float(n_components).is_integer():
            raise ValueError(f"n_components must be an integer with allocation='uniform', got {n_components!r}")
        if n_clusters == "auto" and allocation == "rd":
            pass
        else:
            check_number("n_clusters", n_clusters, 1, 65535, integer=True)
        if n_components == "auto" and allocation == "rd":
            pass
        else:
            check_number("n_components", n_components, 0, 65535)
        if allocation == "uniform" and not float(n_components).is_integer():
            raise ValueError(f"n_components must be an integer with allocation='uniform', got {n_components!r}")
        check_number("iterations", iterations, 0, 1000, integer=True)
        check_number("random_state", random_state, 0, 2 ** 32 - 1, integer=True)
        check_number("bits", bits, 0.0, 32.0)
        self.allocation = allocation
        self.n_clusters = n_clusters if n_clusters == "auto" else int(n_clusters)
        self.n_components = n_components if n_components == "auto" else \
            int(n_components) if float(n_components).is_integer() else float(n_components)
        self.iterations, self.random_state = int(iterations), int(random_state)
        if not isinstance(prune, bool):
            raise TypeError(f"prune must be True or False, got {prune!r}")
        self.bits, self.prune = float(bits), prune
        if allocation != "rd":        # the v1 knob: (mean) components per cluster
            self.rate_knob = ("n_components", 0.0, 64.0, "linear", False)

    def get_config(self) -> dict:
        cfg = super().get_config()
        return cfg if self.allocation == "rd" else v1_config(cfg, self._added)

    def rate_bounds(self, slf) -> tuple[float, float]:
        slf = as_slf(slf)
        if self.allocation == "rd":
            return 0.0, 16.0
        return 0.0, float(min(slf.n_valid, int(np.prod(slf.radiance.shape[1:]))))

    def encode(self, slf, device=None, progress=None) -> bytes:
        return self._encode_rd(as_slf(slf)) if self.allocation == "rd" else self._encode_v1(slf)

    def _encode_v1(self, slf) -> bytes:
        slf = as_slf(slf)
        Hv, X, timer = valid_rows(slf)
        D = X.shape[1]
        nv = len(X)
        labels = cached(("cpca-kmeans", data_key(Hv), self.n_clusters, self.random_state),
                        lambda: cluster.kmeans(X.astype(np.float32), self.n_clusters, self.random_state))[0] if nv else np.zeros(0, np.int64)
        timer.lap("cluster")
        max_q = int(np.ceil(self.n_components)) if self.allocation == "uniform" else \
            int(min(D, np.ceil(self.n_components * max(int(labels.max()) + 1 if nv else 1, 1))))
        moved = []
        for it in range(self.iterations + 1):
            pcas = cluster_pca(X, labels, max_q) if nv else []
            sizes = np.bincount(labels, minlength=len(pcas))
            q = allocate(pcas, sizes, self.n_components, self.allocation, D) if nv else np.zeros(0, np.int64)
            if it == self.iterations:
                break
            # Reassign every HRDF to the cluster that reconstructs it best.
            new = nearest_cluster(X, pcas, q)
            moved.append(int(np.count_nonzero(new != labels)))
            if moved[-1] == 0:
                break
            labels = np.unique(new, return_inverse=True)[1].astype(np.int64)
        timer.lap("pca")
        K = len(pcas)
        comp_off = np.concatenate([[0], np.cumsum(q)]).astype(np.int64)
        comp = np.concatenate([p[1][:qk] for p, qk in zip(pcas, q)] or [np.zeros((0, D))]).astype(np.float16)
        means = np.array([p[0] for p in pcas]).reshape(K, D)
        mean_m, mean_e = quantise16(means.reshape(-1, 1), np.arange(K + 1) * D)
        mean_m = mean_m.reshape(K, D)
        mean_q = np.ldexp(mean_m.astype(np.float64), mean_e.astype(np.int64)[:, None])
        # Weights: least squares on the stored components (nearly, not exactly, orthonormal).
        w_cnt = q[labels] if nv else np.zeros(0, np.int64)
        w_off = np.concatenate([[0], np.cumsum(w_cnt)]).astype(np.int64)
        weights = np.zeros(int(w_off[-1]))
        for k in range(K):
            members = np.flatnonzero(labels == k)
            if q[k] == 0 or members.size == 0:
                continue
            P = comp[comp_off[k]:comp_off[k + 1]].astype(np.float64)
            W = np.linalg.solve(P @ P.T, P @ (X[members] - mean_q[k]).T).T
            weights[(w_off[members][:, None] + np.arange(q[k])[None, :]).ravel()] = W.ravel()
        w_m, w_e = quantise16(weights[:, None], w_off)
        timer.lap("weights")
        header, sections = geometry_parts(slf)
        header["codec"] = self.get_config()
        sections.update({"mean": mean_m, "mean_exponent": mean_e, "components": comp,
                         "n_components": q.astype(np.uint16), "cluster": labels.astype(np.uint16),
                         "weight": w_m[:, 0], "weight_exponent": w_e})
        data = container.pack(header, sections)
        timer.lap("pack")
        self.stats_ = {"seconds": timer.seconds, "bytes": len(data), "raw_bytes": slf.nbytes, "clusters": K,
                       "components": [int(v) for v in q], "moved": moved}
        return data

    # -------------------------------------------------------------------- "rd" allocation

    def _structures(self, X, key):
        """{K: (labels, per-cluster (mean, components, eigenvalues))} for the candidate cluster
        counts, learnt once per input (the rate search only changes ``bits``)."""
        nv, D = X.shape
        top = min(AUTO_MAX_CLUSTERS, max(1, nv // 16)) if self.n_clusters == "auto" else self.n_clusters
        top = max(1, min(top, nv))
        cands = sorted({k for k in (1, 2, 4, 8, 16, 32, 64, 128, 256, 512) if k < top and self.prune} | {top})

        def learn():
            out = {}
            for k in cands:
                lab = cluster.kmeans(X.astype(np.float32), k, self.random_state)
                out[k] = (lab, cluster_pca_gram(X, lab))
            return out
        return cached(("cpca-rd", key, top, self.random_state, self.prune), learn)[0]

    def _component_noise(self, pcas, labels, V):
        """Per cluster the noise energy (r,) each component holds over its members (None: no noise)."""
        if V is None:
            return None
        return [noise_mod.projected_noise(P, V[labels == k].sum(axis=0)) for k, (_, P, _) in enumerate(pcas)]

    def _plan(self, pcas, sizes, labels, D, budget_bits, peak, V=None):
        """Step, components per cluster and modelled error for this clustering at the budget;
        ``V`` (nv, D): the per-value noise variance (the noise rule restricts the components)."""
        K = len(pcas)
        cap = D if self.n_components == "auto" else int(np.floor(self.n_components))
        lam = np.concatenate([p[2] for p in pcas]) if K else np.zeros(0)
        own = np.concatenate([np.full(len(p[2]), k) for k, p in enumerate(pcas)]).astype(np.int64)
        rank = np.concatenate([np.arange(len(p[2])) for p in pcas]).astype(np.int64)
        nk = sizes[own].astype(np.float64)
        mu_rms = np.array([np.sqrt(np.mean(p[0] ** 2)) for p in pcas])
        fixed = label_bits(labels, K) + 48.0 * K          # labels; per cluster its q and step
        allowed = rank < cap
        noise = self._component_noise(pcas, labels, V)
        if noise is not None and K:
            N = np.concatenate(noise)
            ok = lam > (self.noise_kappa if self.noise_rule == "support" else 1.0) * N
            for k in range(K):          # a prefix per cluster: the file stores its first q components
                sl = own == k
                allowed[sl] &= np.cumprod(ok[sl]).astype(bool)

        def plan(step):
            rw = np.sqrt(lam / np.maximum(nk, 1)) / step
            rc = np.sqrt(lam / D) / step
            cbits = nk * gauss_bits(rw) + D * gauss_bits(rc) + 32.0
            kept_err = lam * (gauss_noise(rw) + gauss_noise(rc))
            keep = allowed & ((lam - kept_err > LAMBDA_PER_BIT * step * step * cbits) | (not self.prune))
            rm = mu_rms * np.sqrt(sizes) / step
            bits = fixed + np.sum(D * gauss_bits(rm)) + np.sum(cbits[keep])
            err = np.sum(sizes * D * mu_rms ** 2 * gauss_noise(rm)) + np.sum(kept_err[keep]) + np.sum(lam[~keep])
            return bits, err, keep

        scale = float(np.sqrt(max(np.sum(lam) + np.sum(sizes * D * mu_rms ** 2), 1e-300)))
        # The finest step: 2^-24 of the largest value (float32's precision; the integers stay
        # far below 2^53, exact in float64).
        fine = max(peak * 2.0 ** -24, scale * 1e-15)
        step = solve_budget(lambda s: plan(s)[0], budget_bits, lo=fine, hi=max(scale * 10.0, 2 * fine))
        bits, err, keep = plan(step)
        q = np.bincount(own[keep], minlength=K) if K else np.zeros(0, np.int64)
        return step, q, err

    def _encode_rd(self, slf) -> bytes:
        n, m1, m2, nc = slf.radiance.shape
        D = m1 * m2 * nc
        Hv, X, V, header, sections, budget, timer = rd_start(self, slf)
        nv = len(X)
        peak = float(np.max(np.abs(X))) if X.size else 0.0
        if nv:
            structures = self._structures(X, data_key(Hv))
            timer.lap("cluster")
            best = None
            for K, (lab, pcas) in structures.items():
                sizes = np.bincount(lab, minlength=len(pcas))
                step, q, err = self._plan(pcas, sizes, lab, D, budget, peak, V)
                if best is None or err < best[0]:
                    best = (err, lab, pcas, sizes, step, q)
            _, labels, pcas, sizes, step, q = best
            moved = []
            for _ in range(self.iterations):
                new = nearest_cluster(X, pcas, q)
                moved.append(int(np.count_nonzero(new != labels)))
                if moved[-1] == 0:
                    break
                labels = np.unique(new, return_inverse=True)[1].astype(np.int64)
                pcas = cluster_pca_gram(X, labels)
                sizes = np.bincount(labels, minlength=len(pcas))
                step, q, _ = self._plan(pcas, sizes, labels, D, budget, peak, V)
            timer.lap("pca")
        else:
            labels, pcas, sizes, step, q, moved = np.zeros(0, np.int64), [], np.zeros(0, np.int64), 1.0, \
                np.zeros(0, np.int64), []
        K = len(pcas)
        # Water-filled steps: an error in a mean reaches its n members, one in component j its
        # members through their weights (energy = eigenvalue): equal error per bit everywhere.
        mean_step = (step / np.sqrt(np.maximum(sizes, 1))).astype(np.float32)
        means = np.array([p[0] for p in pcas]).reshape(K, D)
        mean_i = np.round(means / mean_step[:, None].astype(np.float64))
        mean_q = mean_i * mean_step[:, None]
        comp_i, comp_step, qs = [], [], np.zeros(K, np.int64)
        for k, (mu, P, lam) in enumerate(pcas):
            cs = (step / np.sqrt(np.maximum(lam[:q[k]], 1e-300))).astype(np.float32)
            ci = np.round(P[:q[k]] / cs[:, None].astype(np.float64))
            live = np.any(ci != 0, axis=1)             # a component that rounds to zero stores nothing
            live = np.cumsum(~live) == 0                # keep the prefix (components by eigenvalue)
            qs[k] = int(live.sum())
            comp_i.append(ci[live])
            comp_step.append(cs[live])
        q = qs
        comp_i = np.concatenate(comp_i or [np.zeros((0, D))]).reshape(-1, D)
        comp_step = np.concatenate(comp_step or [np.zeros(0, np.float32)]).astype(np.float32)
        comp_off = np.concatenate([[0], np.cumsum(q)]).astype(np.int64)
        comp_q = comp_i * comp_step[:, None]
        w_cnt = q[labels] if nv else np.zeros(0, np.int64)
        w_off = np.concatenate([[0], np.cumsum(w_cnt)]).astype(np.int64)
        weights = np.zeros(int(w_off[-1]))
        wstep = np.float32(step)
        noise = self._component_noise(pcas, labels, V) if self.noise_rule == "wiener" else None
        for k in range(K):
            members = np.flatnonzero(labels == k)
            if q[k] == 0 or members.size == 0:
                continue
            P = comp_q[comp_off[k]:comp_off[k + 1]]
            W = np.linalg.lstsq(P.T, (X[members] - mean_q[k]).T, rcond=None)[0].T
            if noise is not None:          # the Wiener shrink of each component's weights
                W = W * noise_mod.wiener_gain(pcas[k][2][:q[k]], noise[k][:q[k]])[None, :]
            weights[(w_off[members][:, None] + np.arange(q[k])[None, :]).ravel()] = W.ravel()
        weight_i = np.round(weights / np.float64(wstep))
        timer.lap("quantise")
        sections.update({"mean": zigzag(mean_i), "mean_step": mean_step, "components": zigzag(comp_i),
                         "component_step": comp_step, "n_components": q.astype(np.uint16),
                         "cluster": labels.astype(np.uint16), "weight": zigzag(weight_i),
                         "weight_step": np.array([wstep], np.float32)})
        data = container.pack(header, sections)
        timer.lap("pack")
        self.stats_ = {"seconds": timer.seconds, "bytes": len(data), "raw_bytes": slf.nbytes, "clusters": K,
                       "components": [int(v) for v in q], "moved": moved, "step": float(step)}
        return data

    @classmethod
    def _read_rd(cls, sections, K, D, nv):
        """The "rd" layout's integers and steps -> the v1 tables (float16 mantissas under
        power-of-two exponents) the decode kernel and the renderer read."""
        q = section(sections, "n_components", np.uint16, (K,)).astype(np.int64)
        R = int(q.sum())
        mean = unzigzag(section(sections, "mean", sections.get("mean", np.zeros(0, np.uint8)).dtype, (K, D)), "mean")
        comp = unzigzag(section(sections, "components", sections.get("components", np.zeros(0, np.uint8)).dtype,
                                (R, D)), "components")
        ms = steps_section(sections.get("mean_step"), "mean_step", K)
        cs = steps_section(sections.get("component_step"), "component_step", R)
        ws = steps_section(sections.get("weight_step"), "weight_step", 1)
        cluster = section(sections, "cluster", np.uint16, (nv,)).astype(np.int64)
        if nv and (K == 0 or int(cluster.max()) >= K):
            raise FormatError(f"a texel names cluster {int(cluster.max())} of {K}")
        w_off = np.concatenate([[0], np.cumsum(q[cluster])]).astype(np.int64) if nv else np.zeros(1, np.int64)
        wz = sections.get("weight", np.zeros(0, np.uint8))
        weight = unzigzag(section(sections, "weight", wz.dtype, (int(w_off[-1]),)), "weight") * ws[0]
        with np.errstate(over="ignore", invalid="ignore"):
            mean_m, mean_e = quantise16((mean * ms[:, None]).reshape(-1, 1), np.arange(K + 1) * D)
            comp_v = comp * cs[:, None]
            w_m, w_e = quantise16(weight[:, None], w_off)
        if np.any(np.abs(comp_v) > 60000) or not (np.all(np.isfinite(mean_m)) and np.all(np.isfinite(w_m))):
            raise FormatError("means, components or weights are out of range")
        return {"q": q, "mean": mean_m.reshape(K, D), "mean_exponent": mean_e, "components": comp_v.astype(np.float16),
                "comp_off": np.concatenate([[0], np.cumsum(q)]).astype(np.int64), "cluster": cluster,
                "weight": w_m[:, 0], "w_off": w_off, "weight_exponent": w_e}

    @classmethod
    def read_tables(cls, header, sections) -> dict:
        """The checked tables of a CPCA file, as stored (float16 mantissas, int8 exponents):
        shared by :meth:`decode_parts` and the CPCA renderer (slfcl.baselines.render)."""
        geo = geometry_from(header, sections, per_texel="cluster")
        n, m1, m2, c = geo["shape"]
        D = m1 * m2 * c
        nv = int(geo["mask"].sum())
        if "weight_step" in sections:
            K = section(sections, "n_components", np.uint16, (-1,)).size
            return {"geometry": geo, **cls._read_rd(sections, K, D, nv)}
        q = section(sections, "n_components", np.uint16, (-1,)).astype(np.int64)
        K = q.size
        mean = section(sections, "mean", np.float16, (K, D))
        mean_e = section(sections, "mean_exponent", np.int8, (K,))
        comp_off = np.concatenate([[0], np.cumsum(q)]).astype(np.int64)
        comp = section(sections, "components", np.float16, (int(comp_off[-1]), D))
        cluster = section(sections, "cluster", np.uint16, (nv,)).astype(np.int64)
        if nv and (K == 0 or int(cluster.max()) >= K):
            raise FormatError(f"a texel names cluster {int(cluster.max())} of {K}")
        w_off = np.concatenate([[0], np.cumsum(q[cluster])]).astype(np.int64) if nv else np.zeros(1, np.int64)
        weight = section(sections, "weight", np.float16, (int(w_off[-1]),))
        w_e = section(sections, "weight_exponent", np.int8, (nv,))
        if not (np.all(np.isfinite(mean)) and np.all(np.isfinite(comp)) and np.all(np.isfinite(weight))):
            raise FormatError("means, components or weights hold non-finite values")
        return {"geometry": geo, "q": q, "mean": mean, "mean_exponent": mean_e, "components": comp,
                "comp_off": comp_off, "cluster": cluster, "weight": weight, "w_off": w_off, "weight_exponent": w_e}

    @classmethod
    def shades_codes(cls, header) -> bool:
        """Linear files only: the shader sums mean and weighted components, which a file coded in
        a transfer (gamma < 1) would have to take back per cell."""
        return transfer.from_header(header, FormatError)[0] == 1.0

    @classmethod
    def shading_tables(cls, header, sections) -> dict:
        """What shade_cpca reads of one file, in real units (float32, decoded once from the
        float16 mantissas and exponents): per valid texel an int4 record (cluster, first weight,
        q, first component row), the weights, the means (K, D) and the components (R, D)."""
        if not cls.shades_codes(header):
            raise ValueError("this CPCA file codes a transfer (gamma < 1): its codes do not shade linearly; decode "
                             "the file (slfcl.decode) and shade the SurfaceLightField")
        t = cls.read_tables(header, sections)
        geo, q, cluster = t["geometry"], t["q"], t["cluster"]
        nv = cluster.size
        w_cnt = q[cluster] if nv else np.zeros(0, np.int64)
        with np.errstate(over="ignore", invalid="ignore"):
            means = np.ldexp(t["mean"].astype(np.float64), t["mean_exponent"].astype(np.int64)[:, None]).astype(np.float32)
            w = np.ldexp(t["weight"].astype(np.float64),
                         np.repeat(t["weight_exponent"].astype(np.int64), w_cnt)).astype(np.float32)
        comps = t["components"].astype(np.float32)
        if not (np.all(np.isfinite(means)) and np.all(np.isfinite(comps)) and np.all(np.isfinite(w))):
            raise FormatError("means, components or weights are not finite (in float32)")
        first_comp = t["comp_off"][:-1][cluster] if nv else np.zeros(0, np.int64)
        # |H| <= max|mean_k| + sum_j |w_j| max|component_j| per texel: the renderer refuses what the
        # decoder would (a decode that is not finite), before anything is shaded.
        comp_peak = np.abs(comps.astype(np.float64)).max(axis=1, initial=0.0)
        mean_peak = np.abs(means.astype(np.float64)).max(axis=1, initial=0.0)
        owner = np.repeat(np.arange(nv), w_cnt)
        j = np.arange(owner.size) - t["w_off"][:-1][owner]
        bound = mean_peak[cluster] + np.bincount(owner, np.abs(w.astype(np.float64)) * comp_peak[first_comp[owner] + j],
                                                 minlength=nv)
        check_shadeable(geo, bound)
        records = np.stack([cluster, t["w_off"][:-1], w_cnt, first_comp], axis=1).astype(np.int64)
        return {"geometry": geo, "records": records, "weights": w, "means": means, "comps": comps}

    @staticmethod
    def cell_tables(tables: dict, texel_object: np.ndarray) -> list:
        """cpca_decode_cells's tables after the cache records (a name: the renderer's table of
        that name): the means and components each with 16 values of padding (vector loads)."""
        pad = np.zeros(16, np.float32)
        return ["records", "weights", np.concatenate([tables["means"].ravel(), pad]),
                np.concatenate([tables["comps"].ravel(), pad])]

    @classmethod
    def decode_parts(cls, header, sections, device=None):
        t = cls.read_tables(header, sections)
        geo = t["geometry"]
        n, m1, m2, c = geo["shape"]
        H = kernels.cpca_decode(t["mean"], t["mean_exponent"], t["components"], t["comp_off"], t["cluster"],
                                t["weight"], t["w_off"], t["weight_exponent"], m1, m2, c, runtime=device)
        return noise_mod.decoded_back(assemble(geo, H), header, FormatError)
