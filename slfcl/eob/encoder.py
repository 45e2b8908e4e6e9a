"""The EOB encoder: one pipeline of passes over chunks of texels, with two drivers:
:meth:`EOBCodec.encode <slfcl.eob.codec.EOBCodec.encode>` runs it on an in-memory SLF as one
chunk (:class:`slfcl.chunked.MemorySource`), :func:`slfcl.eob.codec.encode_chunked` on a chunked SLF read from
disk ``chunk_texels`` texels at a time, its tasks in this process or on Dask workers
(:class:`slfcl.tasks.Runner`). The same source, codec and chunk size give the same bytes on any
number of workers; an in-memory SLF and its chunked copy encoded as one chunk give the same bytes.

Passes (each a task per chunk, results combined in chunk order; :mod:`slfcl.eob.coder` holds the
per-chunk side):

1. check: values and atlas layout checked, the valid radiance summed (its mean sets the
   transfer's offset, :mod:`slfcl.transfer`), a digest of the data (the training cache's key);
2. learning (:mod:`slfcl.eob.learn`), per cluster count (``n_clusters="auto"``: 1, 2, 4, 8, 16): K-means on a uniform
   sample of at most ``kmeans_sample`` valid texels (this process, one thread), one scan giving
   every count's labels (nearest centre) and the energies; then, when a count is first coded, a
   training task per cluster on a sample of at most ``max_train`` of its HRDFs (proportional to
   |H|, slfcl.cluster). Cached (:mod:`slfcl.cache`): a rate search's trials learn once;
3. noise: the capture's variance, or the estimate (a pass; pooled per cluster here), then the
   noise support (a pass summing every (cluster, exemplar) position's energy less kappa x noise);
4. with several counts, each count's floor (what its support leaves out): the least is the base
   every count's target sits on, so the files compete at the same estimated error;
5. allocation: ``"rd"``: rounds of (the threshold for the picks, the picks at that threshold),
   each round a histogram pass plus one pass for the values of the bin where the target is
   crossed (the threshold is exact); per-HRDF thresholds need no pass;
6. coding: the chunks' codes spilled to a temporary folder as they arrive, the file packed from
   them piece by piece (:class:`slfcl.container.Pieces`);
7. pruning: rounds of a pass summing every exemplar's saving over the chunks; each round removes,
   per cluster, the exemplar whose saving falls shortest of its bytes (an HRDF's candidates are its
   own cluster's exemplars and the shared DCT pair, which stays: the clusters prune
   independently, so this is the greedy over the whole object); then 5 and 6 again with the live
   exemplars, the smaller file kept. "auto" codes the counts from the fewest clusters up and
   stops at the second in a row whose file is no smaller than the best before it (:func:`_counts`); of
   the counts coded, the smallest file meeting the target wins.

A rate search's trials share more through a :class:`Trials`: each count's prepared bases,
support and chunk coders (their projections), keyed by what they depend on, so a trial redoes
only passes 5 to 7 (and 3 where kappa or the bases' rounding step changed).

What stays proportional to N in this process: a few arrays of one value per texel (mask, energy,
labels per count, then exemplar, count and step) and the file itself.
"""
from __future__ import annotations

import hashlib
import math
import os
import tempfile
import time
import uuid

import numpy as np

from .. import container, transfer
from ..cache import cached, peek
from ..chunked import ChunkedSLF, MemorySource, unique_texels
from ..layout import Timer, geometry_of
from ..tasks import Runner
from . import coder as cc
from . import format as fmt
from . import neighbours as nbrs
from . import quant, rd
from .learn import learn, trained
from .train import dct_basis

KMEANS_SAMPLE = 16384
MAX_TRAIN = 4096
RD_ROUNDS = 4
IN_MEMORY_VALUES = 1 << 24   # coefficient sections of at most this many values are packed in memory, not in pieces
COEF_SECTIONS = ("coef_idx", "coef_val", "coef_zz", "coef_map", "coef_delta", "coef_dz", "step", "count")


def check_task(src, a, b):
    """Checks and layout facts of texels [a, b), the sum of their valid radiance, a digest."""
    with cc.one_thread():
        H = src.read(a, b)
        mask = np.asarray(src.mask()[a:b])
        texels = src.texels(a, b)
        rows, cols = src.atlas_shape
        out = (texels < 0) | (texels >= np.array([rows, cols]))
        if out.any():
            i, k = np.unravel_index(int(np.argmax(out)), out.shape)
            raise ValueError(f"texel {a + i} has {('row', 'col')[k]} {int(texels[i, k])} outside the atlas {(rows, cols)}")
        Hv = H[mask]
        index = np.flatnonzero(mask) + a
        signed = getattr(src, "signed", False)      # slfcl.eob.blocks' bands are differences
        for what, bad in (("NaN", np.isnan), ("infinite", np.isinf)) + (() if signed else (("negative", lambda x: x < 0),)):
            m = bad(Hv)
            if m.any():
                i, p, q, ch = np.unravel_index(int(np.argmax(m)), m.shape)
                raise ValueError(f"radiance is {what} at texel {int(index[i])} (atlas row/col {tuple(texels[index[i] - a])}), "
                                 f"direction ({p}, {q}), channel {ch}: {Hv[i, p, q, ch]!r}")
        var = src.read_variance(a, b)
        h = hashlib.blake2b(np.ascontiguousarray(Hv).view(np.uint8).reshape(-1).data, digest_size=16)
        h.update(np.packbits(mask).tobytes())
        if var is not None:
            v = var[mask]
            m = ~np.isfinite(v) | (v < 0)
            if m.any():
                i, p, q, ch = np.unravel_index(int(np.argmax(m)), m.shape)
                raise ValueError(f"variance is negative or not finite at texel {int(index[i])}, direction ({p}, {q}), "
                                 f"channel {ch}: {v[i, p, q, ch]!r}")
        # Per texel sums: their exact sum over every chunk does not depend on the chunking.
        return {"texels": texels, "sums": Hv.sum(axis=(1, 2, 3), dtype=np.float64), "values": int(Hv.size),
                "lit": int(np.count_nonzero(Hv.reshape(len(Hv), -1).any(axis=1))), "digest": h.hexdigest()}


def encode_memory(slf, codec, device=None, progress=None, state=None, src=None) -> bytes:
    """EOB file bytes of an in-memory SLF: the pipeline on one chunk, in this process. ``state``:
    a :class:`Trials` of the same SLF, whose trials reuse each other's bases and candidates;
    ``src``: a MemorySource given instead of the SLF (slfcl.eob.blocks' coded rows)."""
    src = state.src if state is not None else src if src is not None else MemorySource(slf)
    return encode_source(src, codec, Runner(None, progress), max(src.n_texels, 1), KMEANS_SAMPLE, MAX_TRAIN,
                         RD_ROUNDS, device, state)


class Trials:
    """What the trials of one rate search over one SLF share beyond the training cache: per
    cluster count, bases precision, noise support and kappa, the prepared configuration and its
    chunk coders (the projections), and the check pass's results (the SLF's checks, sums and
    digest), so a trial redoes only the allocation, the coding and the pruning. A trial's bytes
    are those of a plain encode at its settings (the same passes on the same values). Its codecs
    may differ in the rate knobs and in a cluster count of the walk's (the rate search pins the
    walk's choice: :meth:`slfcl.eob.EOBCodec.rate_pin`). Use as a context manager: leaving it lets
    the chunk coders go."""

    def __init__(self, slf, device=None):
        self.src, self.device = slf if isinstance(slf, MemorySource) else MemorySource(slf), device
        self.preps, self.same, self.checks = {}, None, None

    def encode(self, codec) -> bytes:
        """``codec.encode(slf)``'s bytes (``codec.stats_`` set), sharing this search's state."""
        return encode_memory(self.src.slf, codec, self.device, False, self)

    def key(self, codec):
        """The settings a prepared configuration does not depend on only through its key."""
        cfg = codec.get_config()
        for name in ("tolerance", "noise_kappa", "n_clusters"):
            cfg.pop(name)
        return repr(sorted(cfg.items()))

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.preps.clear()
        cc.forget()


def _noise_spec(codec, has_variance):
    """(the noise the passes use, where it comes from)."""
    mode = codec.noise
    if mode == "off" or (mode == "variance" and not has_variance):
        return None, "off" if mode == "off" else "off (no variance)"
    if has_variance and mode in ("variance", "auto"):
        return {"kind": "cells", "scale": codec.noise_scale}, "variance"
    return "estimate", "estimated"


def encode_source(src, codec, run, chunk_texels, kmeans_sample, max_train, rounds, device=None, state=None) -> bytes:
    """The pipeline (see the module) over ``src``, a ChunkedSLF or a MemorySource."""
    t0 = time.perf_counter()
    n, m1, m2, nc = src.shape
    if codec.train_sparsity > m1 * m2:
        raise ValueError(f"train_sparsity = {codec.train_sparsity} exceeds the m1*m2 = {m1 * m2} coefficients of an HRDF")
    timer = Timer()
    mask = np.asarray(src.mask())
    valid_rows = np.flatnonzero(mask)
    if valid_rows.size == 0:
        raise ValueError(f"{src.path} has no valid texel to encode")
    chunks = [(a, min(n, a + chunk_texels)) for a in range(0, n, chunk_texels)]
    # A rate search's trials read the same SLF: it is checked (and digested) once.
    checks = state.checks if state is not None and state.checks is not None else \
        run.map(check_task, [(src, a, b) for a, b in chunks], "check", "chunk")
    if state is not None:
        state.checks = checks
    texels = np.concatenate([c["texels"] for c in checks])
    unique_texels(src, texels[mask], valid_rows)
    header, geo = geometry_of(src.shape, mask, texels, src.atlas_shape, src.mapping, src.name)
    header["codec"] = codec.get_config()
    # The transfer's offset from the object's mean radiance.
    mean = math.fsum(np.concatenate([c["sums"] for c in checks])) / max(sum(c["values"] for c in checks), 1)
    tr = (codec.gamma, transfer.offset_for(np.array([mean])) if codec.gamma < 1 else 0.0)
    if codec.gamma < 1:
        header["transfer"] = transfer.to_header(*tr)
    n_lit = sum(c["lit"] for c in checks)
    choices = codec._cluster_choices(n_lit)
    digest = hashlib.blake2b("".join(c["digest"] for c in checks).encode(), digest_size=16).hexdigest()
    valid_texels = texels[mask]
    del checks, texels
    timer.lap("check")
    # Training depends on neither the tolerance nor the rate: the rate search reuses it. All
    # counts' learning is one cache entry (one per count would cycle through the cache); a
    # count's exemplars are trained when it is first coded.
    def learned_key(counts):
        return ("eob-train", digest, tr, counts, codec._sizes()[1], codec.train_sparsity, codec.train_fraction,
                codec.max_iter, codec.tol, codec.feature, codec._unit_training(), codec.random_state, kmeans_sample,
                max_train, chunk_texels)
    # A count of the walk's alone (a rate search pinned it: slfcl.rate) takes the walk's learned
    # state where it is cached: each count's K-means and training do not depend on the others.
    walk = walk_counts(n_lit)
    key = learned_key(walk) if choices[0] in walk and peek(learned_key(walk)) is not None else learned_key(choices)
    learned, warm = cached(key, lambda: learn(run, src, chunks, valid_rows, codec, choices, tr, kmeans_sample,
                                               chunk_texels, timer))
    trained_before = set(learned["trained"])
    train = lambda k: trained(learned, k, run, src, valid_rows, codec, tr, max_train, device, timer)  # noqa: E731
    enc = _Encoder(run, src, chunks, codec, learned, tr, rounds, header, geo, timer, valid_texels)
    spec, noise_from = _noise_spec(codec, src.has_variance)
    if state is not None and state.same not in (None, (state.key(codec), key)):
        raise ValueError("a Trials serves one SLF and one codec configuration (but its rate knobs and cluster count)")
    try:
        def prepared(k):
            if state is None:
                return enc.prepare(k, spec, train(k))
            pk = (k, enc.bases_key(), codec.noise_kappa, None if codec.threshold == "rd" else codec.tolerance)
            if pk not in state.preps:
                state.preps[pk] = enc.prepare(k, spec, train(k))
            return state.preps[pk]
        results = _counts(enc, choices, prepared)
    finally:
        if run.local and state is None:
            cc.forget()          # this process's chunk coders are this encode's: let them go
    if state is not None:
        state.same = (state.key(codec), key)
    met = {k: r for k, r in results.items() if r[1]["reached"]}
    # None meets a tolerance of 0 (all the worth kept): the file of the least floor.
    pool = met or results
    count = min(pool, key=lambda k: len(pool[k][0]) if met else pool[k][1]["floor"])
    data, stats = results[count]
    stats.update({"count": count, "seconds": timer.seconds, "total_s": time.perf_counter() - t0,
                  "cached_training": warm and set(results) <= trained_before,
                  "noise": noise_from, "clusters_tried": {k: len(r[0]) for k, r in results.items()},
                  "clusters_met": list(met), "floors": {k: r[1]["floor"] for k, r in results.items()},
                  "streaming": isinstance(src, ChunkedSLF), "chunks": len(chunks), "chunk_texels": chunk_texels,
                  "raw_bytes": int(valid_rows.size) * m1 * m2 * nc * 4 if isinstance(src, ChunkedSLF) else src.slf.nbytes})
    codec.stats_ = stats
    return data


AUTO_CLUSTER_STEPS = (1, 2, 4, 8, 16)


def walk_counts(n_lit: int) -> tuple[int, ...]:
    """The cluster counts "auto" walks for an object of ``n_lit`` lit texels, in order."""
    return tuple(k for k in AUTO_CLUSTER_STEPS if k <= max(n_lit, 1)) or (1,)


# "auto" clusters: the walk ends at the second count in a row whose file is no smaller than the
# best before it. Sizes over the counts are not unimodal: ending at the first rise kept 1
# cluster's 149 kB where 16 clusters made 132 kB (glossy_slf 32x32 8x8 at 5:1, docs/eob.md).
AUTO_PATIENCE = 2


def _counts(enc, choices, prepared) -> dict:
    """{count: (file, stats)} of the cluster counts coded, fewest clusters first: a count is
    trained and coded only until :data:`AUTO_PATIENCE` counts in a row made no smaller file than
    the best before them, or could not meet the target that one before them met ("auto": the next
    would pay for still more dictionaries; under noise, more clusters have fewer members to hold
    their noise support, so their floors rise: a demo-size teapot at 20:1 and 40:1 trained all
    five counts for the one count that met the target, 1). Every count
    codes to the same target, the tolerance on top of the least floor of the counts coded; when a
    new count lowers that floor, the best file so far is coded again on it, so the files compared
    always share one target."""
    preps, results, best, misses = {}, {}, None, 0
    for k in choices:
        preps[k] = prepared(k)
        if "floor0" not in preps[k]:
            preps[k]["floor0"] = enc.floor(preps[k])
        base = min(p["floor0"] for p in preps.values()) if len(choices) > 1 else None
        if best is not None and results[best][2] != base:
            results[best] = enc.encode_count(preps[best], base) + (base,)
        results[k] = enc.encode_count(preps[k], base) + (base,)
        r = results[k][1]
        if not r["reached"] and best is None:
            continue                    # nothing met yet: the walk looks for the least floor
        if best is not None and (not r["reached"] or len(results[k][0]) >= len(results[best][0])):
            misses += 1
            if misses == AUTO_PATIENCE:
                break
            continue
        best, misses = k, 0
    return {k: r[:2] for k, r in results.items()}


class _Encoder:
    """The passes of one encode after the learning (see the module)."""

    def __init__(self, run, src, chunks, codec, learned, tr, rounds, header, geo, timer, valid_texels):
        self.run, self.src, self.chunks, self.codec, self.learned = run, src, chunks, codec, learned
        self.valid_texels = valid_texels
        self.tr, self.rounds, self.header, self.geo, self.timer = tr, rounds, header, geo, timer
        self.m1, self.m2 = src.shape[1:3]
        self.offsets = np.concatenate([[0], np.cumsum([int(np.count_nonzero(src.mask()[a:b])) for a, b in chunks])])

    def _calls(self, p, *args):
        lab = self.learned["labels"][p["k"]]
        return [(self.src, a, b, lab[self.offsets[i]:self.offsets[i + 1]], p["ctx_f"]) + args
                for i, (a, b) in enumerate(self.chunks)]

    def _each(self, p, method, *args, desc=None):
        return self.run.map(cc.chunk_task, self._calls(p, method, *args), desc or method.replace("_", " "), "chunk")

    def bases_key(self):
        """What of the tolerance the prepared bases depend on: their rounding step (or nothing)."""
        return quant.basis_step_exponent(self.codec.basis_dtype, self.codec.tolerance, self.codec.threshold,
                                         float(self.learned["energy"].max(initial=0.0)), self.m1, self.m2)

    def prepare(self, k, spec, trained) -> dict:
        """One cluster count's bases, noise and support: its configuration of the chunk coders."""
        codec = self.codec
        Us, Vs, ce = [], [], []
        for res in trained:
            ce.append(list(range(len(Us), len(Us) + len(res["U"]))))
            Us += list(res["U"])
            Vs += list(res["V"])
        shared = len(Us)
        # One shared, untrained DCT exemplar joins every cluster's candidates: its first basis pair
        # is the constant, so a flat (diffuse) HRDF costs one coefficient whatever the clustering
        # made of it. The decoder computes it: the file only says whether some HRDF uses it.
        Us.append(dct_basis(self.m1))
        Vs.append(dct_basis(self.m2))
        U, V, basis_exp, budget = quant.prepare_bases(Us, Vs, shared, self.m1, self.m2, codec.basis_dtype,
                                                      codec.tolerance, codec.threshold,
                                                      float(self.learned["energy"].max(initial=0.0)))
        ctx = {"id": uuid.uuid4().hex, "bases": fmt.Bases(U, V, shared, basis_exp, codec.basis_dtype),
               "cluster_exemplars": [ex + [shared] for ex in ce], "allocation": codec.threshold,
               "tolerance": codec.tolerance, "weight": codec.weight, "kappa": codec.noise_kappa, "support": None,
               "budget": budget, "noise_floor": codec.noise_floor, "noise": None, "transfer": self.tr}
        p = {"k": k, "ctx": ctx, "ctx_f": ctx, "n_found": len(trained), "groups": ce, "trained": trained}
        if spec == "estimate":      # from the candidates' smallest coefficients, pooled per cluster
            p["ctx_f"] = self.run.scatter(ctx)
            ratio = np.concatenate(self.run.map(cc.estimate_task, [c[:5] for c in self._calls(p)], "noise estimate", "chunk"))
            spec = {"kind": "white", "ratio": codec.noise_scale * _pooled(ratio, self.learned, k, len(trained))}
        ctx["noise"] = spec
        if spec is not None and codec.noise_kappa > 0:
            # The Wiener gain pools each texel's atlas neighbours (of its cluster; slfcl.eob.neighbours).
            if cc.WIENER and cc.WIENER_RADIUS > 0 and getattr(self.src, "atlas", True):
                ctx["neighbours"] = nbrs.atlas_neighbours(self.valid_texels, self.learned["labels"][k], cc.WIENER_RADIUS)
            p["ctx_f"] = self.run.scatter(ctx)
            sums = self.run.map(cc.support_task, [c[:5] for c in self._calls(p)], "noise support", "chunk")
            acc = np.zeros_like(sums[0])
            for part in sums:                 # chunk order: the same sums on any workers
                acc += part
            ctx["support"] = acc > 0
        ctx["id"] = uuid.uuid4().hex
        p["ctx_f"] = self.run.scatter(ctx)
        self.timer.lap("noise")
        return p

    def floor(self, p, live=None) -> float:
        return math.fsum(self._each(p, "floor", live))

    def allocate(self, p, live, base) -> dict:
        """The allocation over every chunk: rd rounds with exact thresholds, or per HRDF."""
        codec = self.codec
        a = {"live": live, "t": math.inf, "ts": [], "total": 0, "target": 0.0, "floor": 0.0}
        if codec.threshold != "rd":
            return a
        budget = p["ctx"]["budget"]
        weighted = self.learned["weighted"][codec.weight]
        a["target"] = codec.tolerance ** 2 * weighted
        drop = budget.drop * a["target"]
        if drop >= weighted:
            a["live"] = live = None        # the empty code fits: nothing stored
        ts = []
        while True:
            res = self._each(p, "rd_pass", ts, live, desc=f"rd round {len(ts) + 1}")
            if not ts:
                a["floor"] = math.fsum(r["floor"] for r in res)
                # The tolerance on top of what the noise support leaves out (slfcl.eob.rd).
                goal = math.inf if drop >= weighted else drop + (a["floor"] if base is None else base)
            room = goal - math.fsum(r["forced"] for r in res)

            def values_in(b, ts=ts):
                parts = self._each(p, "rd_bin", ts, live, b, desc="rd bin")
                return np.sort(np.concatenate([v for v, _ in parts])), max(m for _, m in parts)
            t, total = rd.threshold([r["hist"] for r in res], room, values_in)
            same = [all(r["same"][i] for r in res) for i in range(len(ts))]
            if len(ts) == self.rounds or rd.converged(same):
                break
            ts = ts + [t]
        a.update(t=t, ts=ts, total=total)
        return a

    def code(self, p, alloc) -> tuple[bytes, dict]:
        """The file of one allocation, and what the stats and the pruning need of it."""
        ctx = p["ctx"]
        bases, nc = ctx["bases"], self.src.shape[3]
        with tempfile.TemporaryDirectory(prefix="slfcl-encode-") as spill:
            def keep(i, res):
                # Each chunk's coefficients go to disk as they arrive: the file is then packed from
                # them piece by piece, so they are never all in memory.
                for k, v in res.pop("coefs").items():
                    np.save(os.path.join(spill, f"{k}-{i}.npy"), v)
                    res[k] = v.shape
                return res
            coded = self.run.map(cc.code_task, self._calls(p, alloc), "code", "chunk", keep)
            count = np.concatenate([c["count"] for c in coded])
            offset = np.concatenate([[0], np.cumsum(count, dtype=np.int64)])
            codes = fmt.Codes(np.concatenate([c["exemplar"] for c in coded]).astype(np.int64), offset,
                              np.zeros(0, np.uint16), None, None)
            step = np.concatenate([c["step"] for c in coded])
            columns = None
            if bases.basis_exp is not None:
                columns = tuple(np.logical_or.reduce([c["columns"][k] for c in coded]) for k in (0, 1))
            sections = dict(self.geo)
            sections.update(fmt.file_sections(bases, codes, np.zeros((0, nc), np.int16), step, coefficients=False,
                                              columns=columns))
            _spilled_sections(sections, spill, coded, self.m1 * self.m2, nc)
            data = container.pack(self.header, sections)
            info = {"count": count, "residual2": math.fsum(c["residual"] for c in coded),
                    "least_worth": min(c["least_worth"] for c in coded),
                    "noise_limited": sum(c["noise_limited"] for c in coded) / max(count.size, 1),
                    "exemplars_stored": int(sections["U"].shape[0]), "dct_exemplar_used": "shared_dct" in sections,
                    "basis_bytes": sum(len(container.pack({}, {k: sections[k]})) for k in ("U", "V"))}
            if self.codec.prune:
                # What one coefficient costs in this file, measured: the price exemplars compete with.
                info["coef_bytes"] = len(container.pack({}, {k: sections[k] for k in COEF_SECTIONS if k in sections}))
        self.timer.lap("code")
        return data, info

    def prune(self, p, alloc, info) -> np.ndarray:
        """Live exemplars after pruning those whose bytes exceed the coefficient bytes they save."""
        bases = p["ctx"]["bases"]
        bytes_per_coef = max(info["coef_bytes"], 1) / max(int(info["count"].sum()), 1)
        price_bytes = exemplar_bytes(bases)
        if self.codec.threshold == "rd":
            t = alloc["t"]
            if t <= 0:
                # The target is out of reach (every coefficient of positive worth kept): lambda = 0
                # would make bytes free and keep every exemplar. Price them at the least worth a
                # kept coefficient has: an exemplar must save what its cheapest coefficient saves.
                t = info["least_worth"] if math.isfinite(info["least_worth"]) else 0.0
            price = t * price_bytes / bytes_per_coef if np.isfinite(t) else price_bytes
        else:
            price = price_bytes / bytes_per_coef
        live = np.ones(len(bases.U), bool)
        while True:
            res = self._each(p, "prune_pass", alloc, live.copy(), desc="prune")
            saving, used = np.zeros(len(live)), np.zeros(len(live), bool)
            for s, u in res:                  # chunk order: the same sums on any workers
                saving += s
                used |= u
            gone = rd.prune_step(saving, used, price, live, keep=(bases.shared,), groups=p["groups"])
            if not gone:
                return live
            live[gone] = False

    def encode_count(self, p, base) -> tuple[bytes, dict]:
        """(file, stats) of one cluster count."""
        alloc = self.allocate(p, None, base)
        # One target for the pruned allocation too: the tolerance on top of the unpruned floor.
        base = alloc["floor"] if base is None else base
        data, info = self.code(p, alloc)
        pruned = False
        if self.codec.prune:
            live = self.prune(p, alloc, info)
            if not live.all():
                alloc2 = self.allocate(p, live, base)
                data2, info2 = self.code(p, alloc2)
                # Pruning is a prediction from estimated bytes: never keep a larger file.
                if len(data2) < len(data):
                    data, info, alloc, pruned = data2, info2, alloc2, True
        count, ctx = info["count"], p["ctx"]
        support = ctx["support"]
        stats = {"clusters": p["n_found"], "exemplars_trained": len(ctx["bases"].U) - 1,
                 "dct_exemplar_used": info["dct_exemplar_used"], "exemplars_stored": info["exemplars_stored"],
                 "pruned": pruned, "mean_count": float(count.mean()) if count.size else 0.0,
                 "noise_limited": info["noise_limited"], "residual2": info["residual2"],
                 "noise_support": None if support is None else float(support.mean()),
                 "basis_bytes": info["basis_bytes"], "bytes": len(data), "rd_threshold": alloc["t"],
                 "training": [{k: t[k] for k in ("energy", "seconds", "train_hrdfs", "reseeded", "reverted")}
                              for t in p["trained"]],
                 "floor": alloc["floor"] if self.codec.threshold == "rd" else self.floor(p, alloc["live"]),
                 "reached": self.codec.threshold != "rd" or bool(alloc["t"] > 0)}
        return data, stats


def _pooled(ratio, learned, k, n_found):
    """Per cluster, the median noise-to-signal ratio of its lit members (slfcl.noise.estimate)."""
    from ..noise import pooled_ratio
    return pooled_ratio(ratio, learned["energy"], learned["labels"][k], n_found)


def exemplar_bytes(bases: fmt.Bases) -> np.ndarray:
    """Each exemplar's bytes as the file would hold it alone (zstd of its integers or floats,
    byte planes as the container's zstd-shuffle stores them); the shared DCT pair costs none."""
    import zstandard
    z = zstandard.ZstdCompressor(level=9)
    out = np.zeros(len(bases.U))
    for a in range(len(bases.U)):
        if a == bases.shared:
            continue
        if bases.basis_exp is not None:
            e = bases.basis_exp[a:a + 1]
            parts = [fmt.zigzag(quant.quantise_bases(B[a:a + 1].astype(np.float64), e)) for B in (bases.U, bases.V)]
        else:
            parts = [B[a].astype(np.float16 if bases.basis_dtype == "float16" else np.float32) for B in (bases.U, bases.V)]
        out[a] = sum(len(z.compress(np.ascontiguousarray(q).view(np.uint8).reshape(-1, q.itemsize).T.tobytes()))
                     for q in parts)
    return out


def _spilled_sections(sections, spill, coded, mm, nc):
    """The per-coefficient sections of ``sections`` (None or empty there) as pieces read back
    from the chunks' spilled files, in chunk order."""
    k_chunks = len(coded)
    if "coef_map" in sections:
        bounds = [np.load(os.path.join(spill, f"pos_bounds-{i}.npy")) for i in range(k_chunks)]
        lengths = [int(b[-1]) for b in bounds]
        base = np.concatenate([[0], np.cumsum([len(c["count"]) for c in coded])])
        if sum(lengths) * (nc + 2) <= IN_MEMORY_VALUES:   # small enough: packed at once, the same bytes
            pos = np.concatenate([np.repeat(np.arange(mm), np.diff(b)) for b in bounds])
            own = np.concatenate([np.load(os.path.join(spill, f"pos_owner-{i}.npy")).astype(np.int64) + base[i]
                                  for i in range(k_chunks)])
            q = np.concatenate([np.load(os.path.join(spill, f"pos_val-{i}.npy")) for i in range(k_chunks)], axis=1)
            sections["coef_map"], sections["coef_delta"], sections["coef_dz"] = \
                fmt.pack_positions(pos, own, q.T, sections["exemplar"], mm)
            return

        def read(name, i, start, stop, dtype, row=0):
            # Row ``row`` of a (rows, length) array saved with np.save: elements [start, stop).
            path = os.path.join(spill, f"{name}-{i}.npy")
            with open(path, "rb") as f:
                version = np.lib.format.read_magic(f)
                (np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0)(f)
                head = f.tell()
            item = np.dtype(dtype).itemsize
            return np.fromfile(path, dtype, stop - start, offset=head + item * (row * lengths[i] + start))

        sections.update(fmt.merged_position_major(
            lambda p: np.concatenate([read("pos_owner", i, int(b[p]), int(b[p + 1]), np.int32).astype(np.int64) + base[i]
                                      for i, b in enumerate(bounds)]),
            lambda ch, p: np.concatenate([read("pos_val", i, int(b[p]), int(b[p + 1]), np.int16, ch)
                                          for i, b in enumerate(bounds)]),
            sections["exemplar"], mm, nc, sum(lengths)))
        return
    for k, axis in (("coef_idx", 0), ("coef_val", 0)):
        shape = list(sections[k].shape)
        shape[axis] = sum(c[k][axis] for c in coded)
        files = [os.path.join(spill, f"{k}-{i}.npy") for i in range(k_chunks)]
        sections[k] = container.Pieces(sections[k].dtype, shape, [lambda f=f: np.load(f) for f in files])
