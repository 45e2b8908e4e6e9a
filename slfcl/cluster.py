"""K-means pre-clustering of HRDFs and the training sample drawn from each cluster.

Feature space (compared with tools/bench_codec.py --feature): by default the HRDF's
*shape*, H / |H| summed over channels and square-rooted. Exemplar bases are blind to brightness
(U S V^T fits a * H as well as H), so clusters should group lobe shapes, not intensities; the
square root tames the HDR peaks that would otherwise decide every distance. ``"log"``
(log1p(H / median)) and ``"raw"`` are there for comparison.
"""
from __future__ import annotations

import warnings

import numpy as np

FEATURES = ("shape", "log", "raw")


def features(hrdf: np.ndarray, kind: str = "shape") -> np.ndarray:
    """(n, m1*m2) float32 clustering features of (n, m1, m2, C) HRDFs."""
    h = np.asarray(hrdf, np.float64).sum(axis=3).reshape(len(hrdf), -1)
    if kind == "shape":
        f = np.sign(h) * np.sqrt(np.abs(h))      # signed: slfcl.eob.blocks' bands
        n = np.linalg.norm(f, axis=1, keepdims=True)
        return np.divide(f, n, out=np.zeros_like(f), where=n > 0).astype(np.float32)
    if kind == "log":
        pos = h[h > 0]
        s = float(np.median(pos)) if pos.size else 1.0
        return np.log1p(h / s).astype(np.float32)
    if kind == "raw":
        return h.astype(np.float32)
    raise ValueError(f"feature must be one of {FEATURES}, got {kind!r}")


def kmeans(feats: np.ndarray, n_clusters: int, random_state: int, max_minibatch_n: int = 20000) -> np.ndarray:
    """Cluster labels (n,) int; fewer distinct labels than n_clusters when the data has fewer
    distinct points. MiniBatchKMeans above ``max_minibatch_n`` HRDFs."""
    from sklearn.cluster import KMeans, MiniBatchKMeans
    from sklearn.exceptions import ConvergenceWarning

    n = len(feats)
    k = min(n_clusters, n)
    if k <= 1:
        return np.zeros(n, np.int64)
    if n > max_minibatch_n:
        km = MiniBatchKMeans(n_clusters=k, random_state=random_state, n_init=3, batch_size=4096)
    else:
        km = KMeans(n_clusters=k, random_state=random_state, n_init=2)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)  # duplicate points: fewer clusters, by design
        labels = km.fit_predict(feats)
    # Renumber densely in order of first appearance so empty clusters leave no holes.
    _, first, inv = np.unique(labels, return_index=True, return_inverse=True)
    order = np.argsort(np.argsort(first))
    return order[inv].astype(np.int64)


def training_sample(norms: np.ndarray, labels: np.ndarray, fraction: float, rng, cap: int | None = None) -> np.ndarray:
    """Indices (sorted) of a sample of each cluster: round(fraction * size) HRDFs (at least one
    where the cluster has light, at most ``cap``) drawn without replacement with probability
    proportional to |H_i|; zero-norm HRDFs are never drawn. ``rng``: a Generator, or a function
    of the cluster giving each its own (a cluster's sample then depends on no other)."""
    picks = []
    for c in range(int(labels.max()) + 1 if labels.size else 0):
        members = np.flatnonzero(labels == c)
        w = norms[members]
        lit = members[w > 0]
        if lit.size == 0:
            continue
        k = min(lit.size, max(1, int(round(fraction * members.size))), lit.size if cap is None else cap)
        p = w[w > 0] / w[w > 0].sum()
        picks.append((rng(c) if callable(rng) else rng).choice(lit, size=k, replace=False, p=p))
    return np.sort(np.concatenate(picks)) if picks else np.zeros(0, np.int64)
