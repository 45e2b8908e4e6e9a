"""CPCACodec: clustered principal component analysis (CPCA; Sloan et al. 2003, as used for SLFs
by Miandji et al. 2011).

Encoding:
 1. K-means (:func:`slfcl.cluster.kmeans`) of the vectorised HRDFs x_i (m1*m2*C values) into ``n_clusters``;
 2. per cluster the mean mu_k and the principal components (SVD of the centred members, float64);
 3. allocation of components to clusters: ``"uniform"`` gives every cluster ``n_components``
    (classic CPCA); ``"greedy"`` (default) spends round(n_components * K) components on the
    clusters where each buys the most squared error per stored byte (eigenvalue / (D + n_k)
    float16 values), so ``n_components`` is a near-continuous rate knob and the bytes go where
    the error is;
 4. ``iterations`` rounds of reassignment of every HRDF to the cluster that reconstructs it with
    the least error, then steps 2-3 again (stops early when no HRDF moves);
 5. weights w_i = least squares on the *stored* (float16) components and mean, so quantisation of
    the bases is not compounded by projecting on bases the decoder does not have.

Storage (the choice: float16 everywhere with power-of-two scales where values are HDR):
components float16 as they are (orthonormal rows, |entries| <= 1); means as float16 mantissas
under a per-cluster exponent; per texel its cluster (uint16), an exponent (int8) and q_k float16
weight mantissas. The container's zstd (byte-shuffled) squeezes what float16 leaves.
"""
from __future__ import annotations

import numpy as np

from .. import cluster, container
from ..cache import cached, data_key
from ..codecs import Codec, Shader, register_codec
from ..container import FormatError
from ..layout import (Timer, as_slf, assemble, check_choice, check_number, check_shadeable, geometry_from,
                      geometry_parts, section)
from . import kernels
from .float16 import quantise16
from .reference import shade_cpca

ALLOCATIONS = ("greedy", "uniform")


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


@register_codec
class CPCACodec(Codec):
    """Clustered PCA (see the module for the algorithm and storage).

    n_clusters    K-means clusters, 1 .. 65535
    n_components  components per cluster (mean, when allocation is "greedy": may be fractional)
    allocation    "greedy" (error per byte across clusters) or "uniform" (classic CPCA)
    iterations    rounds of reassignment by reconstruction error after K-means, >= 0
    random_state  seed of K-means
    """

    codec_id = "cpca"
    shader = Shader(files=("footprint.cl", "cpca_shade.cl", "shade.cl"), kernel="shade",
                    tables=("records", "weights", "means", "comps"), refs=("means", "weights", None, "comps"),
                    bound="MAXQ", twin=shade_cpca)
    _params = ("n_clusters", "n_components", "allocation", "iterations", "random_state")
    rate_knob = ("n_components", 0.0, 64.0, "linear", False)

    def __init__(self, n_clusters=16, n_components=8, allocation="greedy", iterations=2, random_state=0):
        check_number("n_clusters", n_clusters, 1, 65535, integer=True)
        check_number("n_components", n_components, 0, 65535)
        check_choice("allocation", allocation, ALLOCATIONS)
        if allocation == "uniform" and not float(n_components).is_integer():
            raise ValueError(f"n_components must be an integer with allocation='uniform', got {n_components!r}")
        check_number("iterations", iterations, 0, 1000, integer=True)
        check_number("random_state", random_state, 0, 2 ** 32 - 1, integer=True)
        self.n_clusters, self.allocation = int(n_clusters), allocation
        self.n_components = int(n_components) if float(n_components).is_integer() else float(n_components)
        self.iterations, self.random_state = int(iterations), int(random_state)

    def rate_bounds(self, slf) -> tuple[float, float]:
        slf = as_slf(slf)
        return 0.0, float(min(slf.n_valid, int(np.prod(slf.radiance.shape[1:]))))

    def encode(self, slf, device=None, progress=None) -> bytes:
        slf = as_slf(slf)
        n, m1, m2, nc = slf.radiance.shape
        D = m1 * m2 * nc
        timer = Timer()
        Hv = slf.radiance[slf.mask]
        X = Hv.reshape(len(Hv), D).astype(np.float64)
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
            # Reconstruction error of every HRDF by every cluster: |x - mu|^2 - |P^T (x - mu)|^2 (float64).
            err = np.empty((nv, len(pcas)))
            for k, (mu, P, _) in enumerate(pcas):
                Y = X - mu
                err[:, k] = np.sum(Y * Y, axis=1) - np.sum((Y @ P[:q[k]].T) ** 2, axis=1)
            new = np.argmin(err, axis=1)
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

    @classmethod
    def read_tables(cls, header, sections) -> dict:
        """The checked tables of a CPCA file, as stored (float16 mantissas, int8 exponents):
        shared by :meth:`decode_parts` and the CPCA renderer (slfcl.baselines.render)."""
        geo = geometry_from(header, sections, per_texel="cluster")
        n, m1, m2, c = geo["shape"]
        D = m1 * m2 * c
        nv = int(geo["mask"].sum())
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
    def shading_tables(cls, header, sections) -> dict:
        """What shade_cpca reads of one file, in real units (float32, decoded once from the
        float16 mantissas and exponents): per valid texel an int4 record (cluster, first weight,
        q, first component row), the weights, the means (K, D) and the components (R, D)."""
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

    @classmethod
    def decode_parts(cls, header, sections, device=None):
        t = cls.read_tables(header, sections)
        geo = t["geometry"]
        n, m1, m2, c = geo["shape"]
        H = kernels.cpca_decode(t["mean"], t["mean_exponent"], t["components"], t["comp_off"], t["cluster"],
                                t["weight"], t["w_off"], t["weight_exponent"], m1, m2, c, runtime=device)
        return assemble(geo, H)
