"""The object coder, one chunk at a time: a chunk's HRDFs projected on their cluster's exemplars
(:func:`slfcl.eob.rd.candidates`), and that chunk's share of every decision the encoder
(:mod:`slfcl.eob.encoder`) takes for the whole object: the noise support's sums, the noise
estimate, the rd threshold's histogram, the pruning savings, and finally the chunk's codes and
quantised values. Every share is a plain value the encoder sums over the chunks in chunk order,
so the file is the same whichever process ran which chunk.

The tasks (:func:`chunk_task` and the others) are plain functions of picklable arguments that
read their chunk from the source themselves, so they run in this process or on Dask workers.
A process keeps the last chunk coders of an encode, at most ``source.cached_chunks`` of them and
``CACHE_BYTES`` together (the last one always), so a pass that comes back to a chunk need not
project it again; memory stays bounded whatever the number of chunks.
"""
from __future__ import annotations

import math
from collections import OrderedDict

import numpy as np

from .. import noise as noise_mod
from .. import transfer
from . import format as fmt
from . import quant, rd
from . import neighbours as nbrs

_CODERS: OrderedDict = OrderedDict()
CACHE_BYTES = 512 << 20      # chunk coders a process keeps between passes (the last one always)


_CONTROLLER = []


def one_thread():
    """BLAS/OpenMP at one thread inside a task, so a task gives the same bits in this process as in
    a Dask worker (which runs its tasks with one BLAS thread). The libraries are looked up once per
    process (a lookup per task cost ~8 ms, a tenth of a small encode)."""
    from threadpoolctl import ThreadpoolController
    if not _CONTROLLER:
        import sklearn.cluster  # noqa: F401  (its OpenMP runtime loaded first, so it is limited too)
        _CONTROLLER.append(ThreadpoolController())
    return _CONTROLLER[0].limit(limits=1)


def coded(H_lin, tr):
    """HRDFs in the codec's transfer (slfcl.transfer), float32."""
    gamma, offset = tr
    return H_lin if gamma == 1.0 else np.ascontiguousarray(transfer.forward(H_lin, gamma, offset), np.float32)


def read_chunk(src, a, b, tr, variance=False):
    """(valid HRDFs of texels [a, b) linear, coded, their variance or None)."""
    mask = np.asarray(src.mask()[a:b])
    H_lin = src.read(a, b)[mask]
    var = src.read_variance(a, b) if variance else None
    return H_lin, coded(H_lin, tr), None if var is None else var[mask]


def chunk_noise(spec, H_lin, H, var, labels, tr):
    """(noise for the support: ("cells", variance) / ("white", energies) / None, noise energy per
    HRDF or None) of one chunk, as ``spec`` (the encoder's noise) says, noise_scale applied."""
    if spec is None:
        return None, None
    if spec["kind"] == "cells":
        v = spec["scale"] * transfer.variance(var, H_lin, tr[0], tr[1])
        return ("cells", v), noise_mod.from_variance(v)
    energy = np.sum(H.astype(np.float64) ** 2, axis=(1, 2, 3))
    n2 = np.asarray(spec["ratio"], np.float64)[labels] * energy if len(labels) else np.zeros(0)
    return ("white", n2), n2


WIENER = True      # with a noise support, the kept values shrunk by their Wiener gain (wiener)
WIENER_RADIUS = 1  # the gain's signal estimate pools the (2r + 1)^2 atlas neighbours of a texel (0: its own)
LOCAL_MEAN = True  # a kept value shrinks towards its neighbours' mean, not towards zero (local_wiener)


def wiener(c: fmt.Codes, U, V, noise, mm: int, pooled=None) -> fmt.Codes:
    """The kept values shrunk by their empirical Wiener gain, max(0, 1 - N / e) (N: a coefficient's
    noise energy, :func:`slfcl.eob.rd._noise_energy`; e: its channel-summed energy, one gain for its
    channels, so its colour stays): the expected error against the truth of a value holding
    e = s + N is least at that gain, where keeping it whole keeps all of N. With ``pooled`` ((n, mm)
    per HRDF, its pair's :attr:`slfcl.eob.rd.Candidates.pooled`) the signal s is the mean over the
    texel's atlas neighbours, each projected on the texel's exemplar: e = N + max(mean_j (e_j - N_j), 0),
    so one texel's noise does not decide its own gain (neighbouring texels see nearly the same
    light; docs/eob.md). The shrink's energy joins each HRDF's residual (its error against the input)."""
    count = c.count
    live = np.flatnonzero(count > 0)
    step = max(1, rd.CHUNK_BYTES // (mm * 8 * 4))
    val, residual = c.val.copy(), c.residual.copy()
    for s in range(0, live.size, step):
        hs = live[s:s + step]
        N = rd._noise_energy(noise, U, V, hs, c.exemplar[hs], mm)               # (len(hs), mm)
        owner = np.repeat(np.arange(len(hs)), count[hs])
        rows = slice(c.offset[hs[0]], c.offset[hs[-1] + 1])    # the HRDFs between keep nothing
        pos = c.idx[rows].astype(np.int64)
        n = N[owner, pos]
        e = np.sum(val[rows] ** 2, axis=1)
        e_hat = e if pooled is None else n + pooled[hs[owner], pos]
        g = np.where(e > 0, noise_mod.wiener_gain(e_hat, n), 1.0)
        val[rows] *= g[:, None]
        residual[hs] += np.bincount(owner, (1.0 - g) ** 2 * e, minlength=len(hs))
    return fmt.Codes(c.exemplar, c.offset, c.idx, val, residual)


def local_wiener(c: fmt.Codes, local) -> fmt.Codes:
    """The kept values as the linear least-squares estimate from the texel and its neighbourhood,
    x = mu + D / (D + N) (y - mu) (mu, D and N, the coefficient's own noise energy, one gain for
    its channels: :func:`slfcl.eob.neighbours.local_mean`): where the neighbours agree (D small)
    the value is their mean, which holds a fraction of the noise; where they differ, the texel's
    own; a texel whose own noise is large (a firefly) takes its neighbours'. :func:`wiener` shrinks
    towards zero instead, which keeps all the noise of a strong coefficient. A texel with no
    neighbour but itself keeps its own Wiener gain, max(0, 1 - N / e). The change joins each
    HRDF's residual."""
    mu, D, seen, N = local
    count = c.count
    live = np.flatnonzero(count > 0)
    if live.size == 0:
        return c
    owner = np.repeat(np.arange(len(live)), count[live])
    rows = slice(c.offset[live[0]], c.offset[live[-1] + 1])    # the HRDFs between keep nothing
    y = np.asarray(c.val[rows], np.float64)
    m, d, n = mu[rows], D[rows], N[rows]
    g = np.divide(d, d + n, out=np.ones_like(d), where=d + n > 0)
    e = np.sum(y * y, axis=1)
    alone = y * np.where(e > 0, noise_mod.wiener_gain(e, n), 1.0)[:, None]
    x = np.where((seen[rows] >= 2)[:, None], m + g[:, None] * (y - m), alone)
    val, residual = c.val.copy(), c.residual.copy()
    val[rows] = x
    residual[live] += np.bincount(owner, np.sum((x - y) ** 2, axis=1), minlength=len(live))
    return fmt.Codes(c.exemplar, c.offset, c.idx, val, residual)


class ChunkCoder:
    """One chunk's candidates under one configuration ``ctx`` of the encoder (bases, cluster
    exemplars, allocation, noise, support)."""

    def __init__(self, H, labels, noise, noise2, ctx, neighbours=None, halo=None):
        self.H, self.labels, self.ctx = H, np.asarray(labels), ctx
        n = len(H)
        self.n = n
        bases: fmt.Bases = ctx["bases"]
        self.weight = rd.tonemap_weight(H) if ctx["weight"] == "tonemap" else np.ones(n)
        support = ctx.get("support")
        self.shrink = noise if support is not None and WIENER else None      # wiener
        pool = self.shrink is not None and neighbours is not None
        local = pool and LOCAL_MEAN
        self.cand = rd.candidates(H, self.labels, bases.U, bases.V, ctx["cluster_exemplars"],
                                  noise if support is not None else None, ctx["kappa"], support, pool and not local)
        self.local = None
        if local:      # the neighbours' values for local_wiener, the halo's past the chunk's
            if halo is not None and len(halo[0]):
                Hh, _, (kind, vh) = halo
                self.local = (neighbours, np.concatenate([H, Hh]), (kind, np.concatenate([noise[1], vh])))
            else:
                self.local = (neighbours, H, noise)
            if nbrs.LOCAL_NEAR > 0:
                table, Hn, nz = self.local
                self.local = (nbrs.near(table, Hn, nz, nbrs.LOCAL_NEAR), Hn, nz)
        elif pool:     # the Wiener gain's signal from the texel's neighbours (slfcl.eob.neighbours)
            self.cand.pooled = nbrs.pooled(self.cand, neighbours, bases.U, bases.V, ctx["cluster_exemplars"], halo)
            self.cand.signal = None
        self.energy = self.cand.energy
        budget: quant.Budget = ctx["budget"]
        self.floor2 = noise2 if ctx["noise_floor"] else None
        self.drop_floor = None if self.floor2 is None else budget.floor_drop * self.floor2
        self.kcap, self.free = rd._kcap(self.cand, self.drop_floor), rd._kcap(self.cand, None)
        if ctx["allocation"] != "rd":
            self.thr2 = quant.thresholds2(H, ctx["tolerance"], ctx["allocation"])
            # An HRDF the empty code already fits stores nothing (an infinite drop budget).
            self.drop2 = np.where(self.energy <= self.thr2, np.inf, budget.drop * self.thr2)
        self._picks = ((None, None), ())
        self.nbytes = (H.nbytes + self.cand.rel.nbytes + self.cand.tail.nbytes + 8 * self.cand.pair_hrdf.size * 3
                       + (0 if self.cand.pooled is None else self.cand.pooled.nbytes)
                       + (0 if self.local is None or self.local[1] is H else self.local[1].nbytes))

    def picks(self, ts, live):
        """The rd rounds' picks for thresholds ``ts``; a round extends the previous round's picks
        (same live exemplars, ``ts`` one longer) instead of making them again."""
        ts, live_key = tuple(ts), None if live is None else live.tobytes()
        (done, done_live), made = self._picks
        if (done, done_live) != (ts, live_key):
            extends = done is not None and done_live == live_key and ts[:len(done)] == done
            made = rd.rd_picks(self.cand, ts, self.weight, self.kcap, rd.dead_pairs(self.cand, live), self.n,
                               made if extends else ())
            self._picks = ((ts, live_key), made)
        return made

    def weighted(self) -> float:
        return math.fsum(self.weight * self.energy)

    def floor(self, live=None) -> float:
        return rd.support_floor(self.cand, self.weight, live)

    def rd_pass(self, ts, live):
        """The chunk's share of one rd round: the histogram of what the round's picks may keep,
        what they force out, whether the picks repeat an earlier round's, and the floor."""
        picks = self.picks(ts, live)
        vals, forced = rd.eligible(self.cand, picks[-1], self.weight, self.free)
        return {"hist": rd.histogram(vals), "forced": forced, "floor": self.floor(live),
                "same": [bool(np.array_equal(picks[-1], p)) for p in picks[:-1]]}

    def rd_bin(self, ts, live, b):
        picks = self.picks(ts, live)
        return rd.in_bin(rd.eligible(self.cand, picks[-1], self.weight, self.free)[0], b)

    def allocate(self, p) -> rd.Allocation:
        live = p["live"]
        if self.ctx["allocation"] == "rd":
            k, _, _ = rd._rd_counts(self.cand, p["t"], self.weight, self.kcap)
            return rd._finish(self.cand, self.picks(p["ts"], live)[-1], k, p["t"], self.drop_floor, self.n)
        return rd.per_hrdf(self.cand, self.drop2, self.drop_floor, live)

    def costs(self, p):
        if self.ctx["allocation"] == "rd":
            return rd.pair_costs(self.cand, "rd", t=p["t"], weight=self.weight, floor2=self.drop_floor)
        return rd.pair_costs(self.cand, "per-hrdf", thr2=self.drop2, floor2=self.drop_floor)

    def prune_pass(self, p, live):
        return rd.prune_savings(self.cand, self.costs(p), live, len(self.ctx["bases"].U))

    def code(self, p):
        """Codes, quantised values and step exponents of the chunk under allocation ``p``."""
        ctx, alloc = self.ctx, self.allocate(p)
        bases, budget = ctx["bases"], ctx["budget"]
        c = rd.codes(self.H, bases.U, bases.V, self.cand, alloc)
        mm = self.H.shape[1] * self.H.shape[2]
        if self.local is not None:
            nb, Hall, noise_all = self.local
            c = local_wiener(c, nbrs.local_mean(c, bases.U, bases.V, Hall, noise_all, nb, mm))
        elif self.shrink is not None:
            pooled = None if self.cand.pooled is None else self.cand.pooled[np.maximum(alloc.pair, 0)]
            c = wiener(c, bases.U, bases.V, self.shrink, mm, pooled)
        if ctx["allocation"] == "rd":
            # The quantisation share of the object's target, spread evenly over its coefficients.
            with np.errstate(divide="ignore", invalid="ignore"):
                noise2 = np.where(self.weight > 0, budget.quant * p["target"] * c.count
                                  / (max(int(p["total"]), 1) * self.weight), np.inf)
        else:
            noise2 = (1.0 - budget.basis) * self.thr2 - c.residual
        if self.floor2 is not None:
            noise2 = np.maximum(noise2, self.floor2 - c.residual)
        # A budget beyond the HRDF's energy rounds every value to zero anyway.
        noise2 = np.minimum(np.where(np.isnan(noise2), np.inf, np.maximum(noise2, 0.0)), self.energy)
        qval, step = quant.quantise(c.val, c.offset, noise2)
        ok = (alloc.pair >= 0) & (alloc.count > 0)
        worth = (self.cand.rel[alloc.pair[ok], alloc.count[ok] - 1].astype(np.float64)
                 * (self.weight * self.energy)[ok])
        return c, qval, step, {"least_worth": float(worth.min()) if worth.size else math.inf,
                               "noise_limited": int(np.sum(alloc.noise_limited))}


def _coder(src, a, b, labels, ctx):
    key = (ctx["id"], a, b)
    if key in _CODERS:
        _CODERS.move_to_end(key)
        return _CODERS[key]
    spec = ctx.get("noise")
    H_lin, H, var = read_chunk(src, a, b, ctx["transfer"], spec is not None and spec["kind"] == "cells")
    noise, noise2 = chunk_noise(spec, H_lin, H, var, labels, ctx["transfer"])
    nb, halo = (None, None) if ctx.get("neighbours") is None else _halo(src, a, len(H), labels, ctx)
    coder = ChunkCoder(H, labels, noise, noise2, ctx, nb, halo)
    _CODERS[key] = coder
    while len(_CODERS) > 1 and (len(_CODERS) > int(getattr(src, "cached_chunks", 1))
                                or sum(c.nbytes for c in _CODERS.values()) > CACHE_BYTES):
        _CODERS.popitem(last=False)
    return coder


def _halo(src, a, n, labels, ctx):
    """The chunk's rows of the object's neighbour table (``ctx["neighbours"]``, over the valid
    texels), numbered within the chunk, past ``n`` the halo: the neighbours outside the chunk, read
    here (coded HRDFs, their cluster, their noise), so that every texel pools the same neighbours
    however the texels are chunked."""
    mask = np.asarray(src.mask())
    o = int(np.count_nonzero(mask[:a]))
    table = ctx["neighbours"][o:o + n]
    inside = (table >= o) & (table < o + n)
    outside = (table >= 0) & ~inside
    rows = np.unique(table[outside])
    nb = np.where(inside, table - o, -1)
    at = np.searchsorted(rows, table[outside])
    nb[outside] = n + at
    lab = np.empty(rows.size, np.int64)
    lab[at] = np.asarray(labels)[np.nonzero(outside)[0]]       # a neighbour is of its texel's cluster
    texel_rows = np.flatnonzero(mask)[rows]
    spec, tr = ctx["noise"], ctx["transfer"]
    H_lin = src.read_rows(texel_rows)
    var = src.read_rows(texel_rows, variance=True) if spec["kind"] == "cells" else None
    H = coded(H_lin, tr)
    return nb, (H, lab, chunk_noise(spec, H_lin, H, var, lab, tr)[0])


def forget() -> None:
    """Drop the chunk coders this process keeps."""
    _CODERS.clear()


def chunk_task(src, a, b, labels, ctx, method, *args):
    """``ChunkCoder.method(*args)`` of texels [a, b) under ``ctx``."""
    with one_thread():
        return getattr(_coder(src, a, b, labels, ctx), method)(*args)


def support_task(src, a, b, labels, ctx):
    """The chunk's share of the noise support (rd.support_sums): summed over the chunks in order,
    the support is where the sum is > 0."""
    with one_thread():
        spec = ctx["noise"]
        H_lin, H, var = read_chunk(src, a, b, ctx["transfer"], spec["kind"] == "cells")
        noise, _ = chunk_noise(spec, H_lin, H, var, labels, ctx["transfer"])
        bases = ctx["bases"]
        return rd.support_sums(H, labels, bases.U, bases.V, ctx["cluster_exemplars"], noise, ctx["kappa"])


def estimate_task(src, a, b, labels, ctx):
    """Per valid HRDF of the chunk, its estimated noise-to-signal ratio (slfcl.noise.estimate),
    from candidates without a support; the encoder pools them per cluster."""
    with one_thread():
        H = read_chunk(src, a, b, ctx["transfer"])[1]
        c = ChunkCoder(H, labels, None, None, {**ctx, "support": None}).cand
        N = noise_mod.estimate(c.rel, c.pair_hrdf, c.energy, H.shape[3])
        return np.divide(N, c.energy, out=np.zeros(len(H)), where=c.energy > 0)


def code_task(src, a, b, labels, ctx, p):
    """The chunk's codes as the file stores them: per texel exemplar, count, step; per coefficient
    the sections ordered for the file (position-major: by position, then exemplar, then texel;
    the encoder merges the chunks position by position)."""
    with one_thread():
        coder = _coder(src, a, b, labels, ctx)
        c, qval, step, extra = coder.code(p)
        bases, n, nc = ctx["bases"], coder.n, coder.H.shape[3]
        if bases.basis_exp is not None:
            owner = np.repeat(np.arange(n), c.count)
            order = np.lexsort((c.exemplar[owner], c.idx.astype(np.int64)))
            bounds = np.searchsorted(c.idx[order], np.arange(bases.U.shape[1] * bases.V.shape[1] + 1))
            coefs = {"pos_owner": owner[order].astype(np.int32),
                     "pos_val": np.ascontiguousarray(qval.reshape(owner.size, nc)[order].T),
                     "pos_bounds": bounds.astype(np.int64)}
        else:
            sec = fmt.file_sections(bases, c, qval, step)
            coefs = {k: sec[k] for k in ("coef_idx", "coef_val") if k in sec}
        out = {"exemplar": c.exemplar.astype(np.int32), "count": c.count.astype(np.uint32), "step": step,
               "coefs": coefs, "residual": math.fsum(c.residual), **extra}
        if bases.basis_exp is not None:     # the basis columns the chunk uses (only those are stored)
            out["columns"] = fmt.used_columns(c, len(bases.U), bases.U.shape[1], bases.V.shape[1])
        return out
