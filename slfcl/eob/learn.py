"""The encoder's learning (step 2 of :mod:`slfcl.eob.encoder`): K-means on a uniform sample of
valid texels for every cluster count at once, a scan giving each texel's energy and labels, and
per count, when the encoder first codes it, a training task per cluster. The tasks run in this
process or as Dask tasks (:mod:`slfcl.tasks`), at one BLAS thread either way."""
from __future__ import annotations

import math

import numpy as np

from .. import cluster
from . import coder as cc
from . import rd
from .train import train_cluster, train_clusters


def scan_task(src, a, b, tr, centres, kind, log_scale):
    """Energies, raw labels per cluster count (nearest centre) and weighted energies of [a, b)."""
    with cc.one_thread():
        Hv = cc.read_chunk(src, a, b, tr)[1]
        energy = np.sum(Hv.astype(np.float64) ** 2, axis=(1, 2, 3))
        F = features(Hv, kind, log_scale) if len(Hv) else None
        labels = {k: nearest(F, c).astype(np.int32) if F is not None else np.zeros(0, np.int32)
                  for k, c in centres.items()}
        return {"energy": energy, "labels": labels,
                "weighted": {"none": math.fsum(energy), "tonemap": math.fsum(rd.tonemap_weight(Hv) * energy)}}


def _training_hrdfs(src, rows, tr, unit):
    H = cc.coded(src.read_rows(rows), tr)
    if unit:
        # Unit-norm HRDFs: the energy then counts shape, not intensity, as the relative and rd
        # thresholds weigh a coefficient (docs/eob.md).
        norms = np.sqrt(np.sum(H.astype(np.float64) ** 2, axis=(1, 2, 3)))
        H = (H / norms[:, None, None, None]).astype(np.float32)
    return H


def _result(res, rows):
    return {"U": res.U, "V": res.V, "energy": res.energy, "seconds": res.seconds, "train_hrdfs": int(len(rows)),
            "reseeded": res.reseeded, "reverted": res.reverted}


def train_task(src, rows, tr, unit, n_exemplars, sparsity, max_iter, tol, seed, runtime=None):
    """Exemplars of one cluster from its training HRDFs (texel rows of the source)."""
    with cc.one_thread():
        res = train_cluster(_training_hrdfs(src, rows, tr, unit), n_exemplars, sparsity, max_iter, tol,
                            np.random.default_rng(seed), runtime)
        return _result(res, rows)


def train_tasks(calls) -> list:
    """[train_task(*call) for call in calls] (calls differing in rows and seed only), the clusters
    trained in lockstep (:func:`slfcl.eob.train.train_clusters`: fewer launches, the same exemplars)."""
    with cc.one_thread():
        src, _, tr, unit, n_exemplars, sparsity, max_iter, tol, _, runtime = calls[0]
        Hs = [_training_hrdfs(src, c[1], tr, unit) for c in calls]
        res = train_clusters(Hs, n_exemplars, sparsity, max_iter, tol, [np.random.default_rng(c[8]) for c in calls],
                             runtime)
        return [_result(r, c[1]) for r, c in zip(res, calls)]


def features(h, kind, log_scale):
    """K-means features; "log" with the scale of the K-means sample (not of the chunk)."""
    if kind == "log":
        s = np.asarray(h, np.float64).sum(axis=3).reshape(len(h), -1)
        return np.log1p(s / log_scale).astype(np.float32)
    return cluster.features(h, kind)


def nearest(F, centres):
    """Index of the nearest centre (first on ties), float64."""
    if len(centres) == 1:
        return np.zeros(len(F), np.int64)
    F = F.astype(np.float64)
    d = (centres * centres).sum(axis=1)[None, :] - 2.0 * F @ centres.T
    return np.argmin(d, axis=1)


def kmeans(src, valid_rows, codec, choices, kmeans_sample, chunk_texels, tr):
    """({count: centres (k, m1*m2) float64}, log feature scale) from one uniform sample of valid texels."""
    import warnings

    from sklearn.cluster import KMeans
    from sklearn.exceptions import ConvergenceWarning
    rng = np.random.default_rng([codec.random_state, 0x4B4D])
    nv = valid_rows.size
    rows = valid_rows[np.sort(rng.choice(nv, size=min(kmeans_sample, nv), replace=False))]
    parts = [cc.coded(src.read_rows(rows[s:s + chunk_texels]), tr) for s in range(0, rows.size, chunk_texels)]
    log_scale = 1.0
    if codec.feature == "log":
        pos = np.concatenate([p.sum(axis=3, dtype=np.float64).ravel() for p in parts])
        pos = pos[pos > 0]
        log_scale = float(np.median(pos)) if pos.size else 1.0
    F = np.concatenate([features(p, codec.feature, log_scale) for p in parts])
    del parts
    centres = {}
    for k in choices:
        if min(k, len(F)) <= 1:
            centres[k] = np.zeros((1, F.shape[1]))
            continue
        with cc.one_thread(), warnings.catch_warnings():
            warnings.simplefilter("ignore", ConvergenceWarning)  # duplicate points: fewer clusters, by design
            km = KMeans(n_clusters=min(k, len(F)), random_state=codec.random_state, n_init=2).fit(F)
        centres[k] = km.cluster_centers_.astype(np.float64)
    return centres, log_scale


def learn(run, src, chunks, valid_rows, codec, choices, tr, kmeans_sample, chunk_texels, timer):
    """Energies, weighted energies, and per cluster count its labels; the exemplars are trained
    per count when a count is first coded (:func:`trained`), into ``learned["trained"]``."""
    centres, log_scale = kmeans(src, valid_rows, codec, choices, kmeans_sample, chunk_texels, tr)
    timer.lap("cluster")
    scans = run.map(scan_task, [(src, a, b, tr, centres, codec.feature, log_scale) for a, b in chunks], "scan", "chunk")
    energy = np.concatenate([s["energy"] for s in scans])
    weighted = {w: math.fsum(s["weighted"][w] for s in scans) for w in rd.WEIGHTS}
    labels = {}
    for k in choices:
        raw = np.concatenate([s["labels"][k] for s in scans])
        # Dense labels in order of first appearance (as cluster.kmeans numbers them).
        _, first, inv = np.unique(raw, return_index=True, return_inverse=True)
        labels[k] = np.argsort(np.argsort(first))[inv].astype(np.int32).reshape(-1)
    return {"energy": energy, "weighted": weighted, "labels": labels, "trained": {}}


def trained(learned, k, run, src, valid_rows, codec, tr, max_train, device, timer):
    """Count ``k``'s trained exemplars (a training task per cluster), trained once per learned state."""
    if k not in learned["trained"]:
        lab = learned["labels"][k]
        sample = cluster.training_sample(np.sqrt(learned["energy"]), lab, codec.train_fraction,
                                         lambda c: np.random.default_rng([codec.random_state, 0x7A, k, c]), max_train)
        calls = [(src, valid_rows[sample[lab[sample] == c]], tr, codec._unit_training(), codec._sizes()[1],
                  codec.train_sparsity, codec.max_iter, codec.tol, [codec.random_state, 0xE0, k, c],
                  device if run.local else None) for c in range(int(lab.max()) + 1)]
        if run.local:       # in this process: all clusters in lockstep, one task
            learned["trained"][k] = run.map(train_tasks, [(calls,)], f"train EOB ({k} clusters)", "count")[0]
        else:
            learned["trained"][k] = run.map(train_task, calls, f"train EOB ({k} clusters)", "cluster")
        timer.lap("train")
    return learned["trained"][k]
