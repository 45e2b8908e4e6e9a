"""EOBCodec: clustered exemplar orthonormal bases (CEOB), the flagship codec.

Encoding (:mod:`slfcl.eob.encoder`, the one pipeline, here on one in-memory chunk): the radiance
through a transfer (:mod:`slfcl.transfer`, y = (H + e)^(1/3) - e^(1/3) by default, so errors go
where a tone-mapped image shows them); K-means clusters, per cluster trained exemplar bases
(:mod:`slfcl.eob.train`) plus one shared DCT exemplar; the bases quantised (:mod:`slfcl.eob.quant`),
each (cluster, exemplar) restricted to its noise support when the noise is known
(:mod:`slfcl.eob.rd`: what the members hold less of than their noise is left out), coefficients
allocated (one rate-distortion criterion for the object, or a threshold per HRDF), exemplars that
do not pay for their bytes pruned, the values quantised; the training is cached
(:mod:`slfcl.cache`) so the rate search reuses it. The file: :mod:`slfcl.eob.format`. Decoding:
:func:`slfcl.kernels.reconstruct`, then the transfer back.
"""
from __future__ import annotations

import numpy as np

from .. import cluster, kernels, reference, transfer
from .. import noise as noise_mod
from ..codecs import CellCache, Codec, Shader, register_codec
from ..chunked import CHUNK_TEXELS, ChunkedSLF
from ..layout import as_slf, assemble, check_choice, check_number, check_shadeable
from ..slf import SurfaceLightField
from ..tasks import Runner, check_target, open_client
from . import blocks, encoder, rd
from . import format as fmt


def _int_or_auto(text):
    return text if text == "auto" else int(text)


_int_or_auto.__name__ = "int"      # argparse: "invalid int value" ("auto" is the one word taken)

AUTO_CLUSTERS, AUTO_EXEMPLARS = 16, 8    # upper bounds of "auto": pruning keeps what pays
# "auto" clusters: the counts coded at the tolerance from the fewest clusters up, until two in a
# row make no smaller file than the best before them; the smallest file kept. Not always 16: a cluster
# restricts its members to its own exemplars, and on a small object their bytes do not pay
# (docs/eob.md). The counts: slfcl.eob.encoder.AUTO_CLUSTER_STEPS.


@register_codec
class EOBCodec(Codec):
    """Clustered exemplar orthonormal bases (CEOB; Miandji, Kronander and Unger).

    n_clusters      K-means clusters, each with its own exemplar set: a number (an upper bound), or
                    "auto": 1, 2, 4, 8 and 16 clusters coded at the tolerance in turn, each trained
                    when reached, until two counts in a row make no smaller file than the best;
                    the smallest file kept (a small object cannot pay for many dictionaries)
    n_exemplars     exemplar pairs (U_a, V_a) per cluster, an upper bound (fewer where a cluster
                    has fewer HRDFs, or where an exemplar does not pay for its bytes), or "auto"
    train_sparsity  T, coefficients per HRDF during training
    tolerance       the rate knob: "rd": |y - y^| <= tolerance |y| over the whole object; per HRDF
                    |y_i - y^_i| <= tolerance |y_i| ("relative") or <= tolerance ("absolute"), y the
                    coded values (radiance through the transfer); default 0.017, about 5 % of the
                    radiance at gamma 1/3 (a cube root divides relative errors by 3)
    threshold       "rd" (one rate-distortion criterion for all HRDFs, see slfcl.eob.rd), "relative"
                    or "absolute" (one threshold per HRDF)
    noise           where the Monte-Carlo noise comes from: "variance" (the SLF's per-cell
                    variance, recorded at capture), "estimate" (estimated from the data, white,
                    slfcl.noise), "auto" (the variance if present, else the estimate), or "off".
                    With noise, each (cluster, exemplar) codes only the coefficient positions its
                    members hold more than noise_kappa times their noise in (slfcl.eob.rd: the noise
                    support), so the coder leaves out what is noise. Default "variance": a
                    capture's own variance is used, an SLF without one is coded as it is
    noise_kappa     the noise support's factor (2: break-even; larger leaves out more; 0: no support)
    noise_floor     also never code an HRDF below its own noise energy (the discrepancy principle),
                    off by default: a floor per HRDF removes signal too (docs/eob.md)
    noise_scale     multiplies the noise energy
    gamma           the transfer coded in (slfcl.transfer): y = (H + e)^gamma - e^gamma, so errors go
                    where a tone-mapped image shows them; 1: linear radiance. The tolerance and the
                    absolute threshold are in coded units
    weight          "rd" only: "tonemap" weighs each HRDF's error by how much it shows after the
                    sRGB tone map (dark texels more), "none" by radiance alone
    prune           drop exemplars whose bytes exceed the coefficient bytes they save
    train_fraction  share of each cluster drawn (proportional to |H|) to train on, in (0, 1]
    max_iter, tol   training stops after max_iter iterations or a relative energy drop below tol
    feature         K-means feature space ("shape", "log", "raw"; see slfcl.cluster)
    basis_dtype     storage of the bases: "auto" (integers at the step the tolerance needs,
                    entropy-coded), "float16" or "float32"; coding uses the stored values
    random_state    seed: the same input and seed give identical bytes
    block           b: code b x b blocks of neighbouring texels through a spatial basis
                    (slfcl.eob.blocks), 1 (default): every texel alone; "auto": 1, 2 and 4 coded
                    at the tolerance, the smallest file kept. b > 1 needs the SLF in memory and
                    threshold "rd"; the renderer shades such files from their codes too
                    (:class:`EOBSegments`: a texel is a weighted sum of its block's bands)
    """

    codec_id = "eob"
    shader = Shader(files=("footprint.cl", "eob_shade.cl", "shade.cl"), kernel="shade",
                    tables=("records", "coefs", "U", "V", "transfer"),
                    refs=("U", "coefs", None, None), bound="MAXK", twin=reference.shade_eob,
                    cells=CellCache("eob_cells.cl", "eob_decode_cells"))
    rate_knob = ("tolerance", 1e-4, 2.0, "log", True)   # slfcl.rate: (name, lo, hi, scale, size falls as it grows)
    _params = ("n_clusters", "n_exemplars", "train_sparsity", "tolerance", "threshold", "noise", "noise_kappa",
               "noise_floor", "noise_scale", "gamma", "weight", "prune", "train_fraction", "max_iter", "tol", "feature", "basis_dtype", "random_state", "block")
    choices = {"threshold": rd.ALLOCATIONS, "noise": noise_mod.NOISE_MODES, "weight": rd.WEIGHTS, "feature": cluster.FEATURES,
               "basis_dtype": ("auto", "float16", "float32")}
    option_types = {"n_clusters": _int_or_auto, "n_exemplars": _int_or_auto, "block": _int_or_auto}   # for slfcl.cli.options

    def __init__(self, n_clusters="auto", n_exemplars="auto", train_sparsity=16, tolerance=0.017, threshold="rd",
                 noise="variance", noise_kappa=rd.SUPPORT_KAPPA, noise_floor=False, noise_scale=1.0, gamma=1 / 3,
                 weight="none", prune=True, train_fraction=0.3, max_iter=20, tol=1e-3,
                 feature="shape", basis_dtype="auto", random_state=0, block=1):
        # "auto" or a number (the command line gives numbers as text)
        n_clusters, n_exemplars = (int(v) if isinstance(v, str) and v.isdigit() else v for v in (n_clusters, n_exemplars))
        if n_clusters != "auto":
            check_number("n_clusters", n_clusters, 1, 65535, integer=True)
        if n_exemplars != "auto":
            check_number("n_exemplars", n_exemplars, 1, 65535, integer=True)
        k = AUTO_CLUSTERS if n_clusters == "auto" else n_clusters
        x = AUTO_EXEMPLARS if n_exemplars == "auto" else n_exemplars
        if k * x > 65535:
            raise ValueError(f"n_clusters * n_exemplars = {k * x} exceeds 65535")
        check_number("train_sparsity", train_sparsity, 1, integer=True)
        check_number("tolerance", tolerance, 0.0)
        check_choice("threshold", threshold, self.choices["threshold"])
        check_choice("noise", noise, self.choices["noise"])
        check_number("noise_kappa", noise_kappa, 0.0)
        if not isinstance(noise_floor, bool):
            raise TypeError(f"noise_floor must be True or False, got {noise_floor!r}")
        check_number("noise_scale", noise_scale, 0.0)
        self.gamma = transfer.check_gamma(gamma)
        check_choice("weight", weight, self.choices["weight"])
        if not isinstance(prune, bool):
            raise TypeError(f"prune must be True or False, got {prune!r}")
        check_number("train_fraction", train_fraction, 0.0, 1.0, lo_open=True)
        check_number("max_iter", max_iter, 0, integer=True)
        check_number("tol", tol, 0.0)
        check_choice("feature", feature, self.choices["feature"])
        check_choice("basis_dtype", basis_dtype, self.choices["basis_dtype"])
        check_number("random_state", random_state, 0, 2 ** 32 - 1, integer=True)
        block = int(block) if isinstance(block, str) and block.isdigit() else block
        if block != "auto":
            check_number("block", block, 1, blocks.MAX_BLOCK, integer=True)
        self.n_clusters = n_clusters if n_clusters == "auto" else int(n_clusters)
        self.n_exemplars = n_exemplars if n_exemplars == "auto" else int(n_exemplars)
        self.train_sparsity = int(train_sparsity)
        self.tolerance, self.threshold, self.train_fraction = float(tolerance), threshold, float(train_fraction)
        self.noise, self.noise_scale, self.weight, self.prune = noise, float(noise_scale), weight, prune
        self.noise_kappa, self.noise_floor = float(noise_kappa), noise_floor
        self.max_iter, self.tol, self.feature = int(max_iter), float(tol), feature
        self.basis_dtype, self.random_state, self.block = basis_dtype, int(random_state), \
            block if block == "auto" else int(block)
        blocks.check(self)

    def _sizes(self):
        return (AUTO_CLUSTERS if self.n_clusters == "auto" else self.n_clusters,
                AUTO_EXEMPLARS if self.n_exemplars == "auto" else self.n_exemplars)

    def rate_bounds(self, slf) -> tuple[float, float]:
        """The tolerance range slfcl.rate searches: rd and relative, 1e-4 .. 2 (2: nothing is
        stored); absolute (radiance units), up to the largest HRDF norm, where nothing is stored."""
        if self.threshold != "absolute":
            return 1e-4, 2.0
        slf = as_slf(slf)
        H = slf.radiance[slf.mask].astype(np.float64)
        top = float(np.sqrt(np.max(np.sum(H * H, axis=(1, 2, 3))))) if H.size else 1.0
        top = top if top > 0 else 1.0
        return 1e-7 * top, 1.01 * top

    def rate_knob2(self, slf=None):
        """slfcl.rate's second stage of the rate knob, where the tolerance's largest file (its
        least tolerance) is still under a budget: the noise support's kappa, from this codec's
        down to 0 (a linear scale; smaller: fewer positions left out, a larger file), so the
        support's ceiling moves with the budget. None where no support is made."""
        if self.noise_kappa <= 0 or self.noise == "off" or \
                (slf is not None and self.noise == "variance" and as_slf(slf).variance is None):
            return None
        return ("noise_kappa", 0.0, self.noise_kappa, "linear", True)

    def rate_trials(self, slf, device=None):
        """slfcl.rate's trial runner: a context manager whose ``encode(codec)`` gives
        ``codec.encode(slf)``'s bytes, the trials sharing each cluster count's prepared bases,
        noise support and projections (:class:`slfcl.eob.encoder.Trials`)."""
        return encoder.Trials(as_slf(slf), device) if self.block == 1 else blocks.Trials(slf, device)

    def rate_distortion(self) -> float | None:
        """slfcl.rate's measure of a trial, after an encode (``stats_`` set): the file's error
        against the input, in the domain coded (channel-summed squared error), so that among the
        files a rate search made the one with fewer bytes and less error wins where the sizes are
        not monotone in the tolerance (docs/eob.md)."""
        value = getattr(self, "stats_", {}).get("residual2")
        return None if value is None else float(value)

    @property
    def rate_pin(self):
        """slfcl.rate's pin, None where an encode makes no choice of its own (a fixed cluster
        count and block size): a function giving, after an encode (``stats_`` set), this codec
        with the choices it made, the cluster count its walk chose ("auto") and the block size
        it kept (block="auto"), so a rate search's later trials code one block size and one
        count, not three sizes of the walk's three to five counts (the learned state and each
        count's training shared: the same clusters and exemplars)."""
        if self.n_clusters != "auto" and self.block != "auto":
            return None

        def pin():
            stats = getattr(self, "stats_", {})
            made = {"block": stats.get("block") if self.block == "auto" else None,
                    "n_clusters": stats.get("count") if self.n_clusters == "auto" else None}
            made = {k: int(v) for k, v in made.items() if v is not None}
            return type(self).from_config({**self.get_config(), **made}) if made else None
        return pin

    def _cluster_choices(self, n_lit: int) -> tuple[int, ...]:
        """The cluster counts :meth:`encode` tries, in order."""
        return encoder.walk_counts(n_lit) if self.n_clusters == "auto" else (self.n_clusters,)

    def _unit_training(self):
        return self.threshold != "absolute"

    def encode(self, slf, device=None, progress=None) -> bytes:
        """The file of an SLF (the pipeline of :mod:`slfcl.eob.encoder` on one in-memory chunk;
        ``device`` trains the exemplars)."""
        if self.block != 1:
            return blocks.encode(slf, self, device, progress)
        return encoder.encode_memory(slf, self, device, progress)

    @classmethod
    def read_codes(cls, header, sections) -> dict:
        """The checked tables of an EOB file: geometry, bases U, V (float32), and per valid texel
        its exemplar, coefficient offsets, packed indices and dequantised values (float32).
        Shared by :meth:`decode_parts` and the renderer (slfcl.render)."""
        return fmt.read_codes(header, sections)

    @classmethod
    def shading_class(cls, header):
        """Files coded in blocks are shaded by :class:`EOBSegments` (a texel sums its block's bands)."""
        return EOBSegments if header.get("blocks") is not None else cls

    @classmethod
    def _check_bound(cls, t, layout=None) -> None:
        """Refuse codes whose radiance could leave float32 (the decoder and the renderer alike):
        |y(x, y)| <= sum_t |U[x, r_t]| |v_t| |V[y, c_t]| <= max|U_e| max|V_e| sum_t |v_t| per
        channel, taken back through the transfer."""
        nc = t["geometry"]["shape"][3]
        count = np.diff(t["offset"])
        nv = len(t["exemplar"])
        owner = np.repeat(np.arange(nv), count)
        absval = np.abs(t["val"].astype(np.float64)).reshape(len(owner), nc)
        total = np.stack([np.bincount(owner, absval[:, k], minlength=nv) for k in range(absval.shape[1])], axis=1) \
            if nv else np.zeros((0, 1))
        peak_u = np.abs(t["U"].astype(np.float64)).max(axis=(1, 2), initial=0.0)   # (E,), E may be 0
        peak_v = np.abs(t["V"].astype(np.float64)).max(axis=(1, 2), initial=0.0)
        live = count > 0
        bound = np.zeros(nv)
        bound[live] = peak_u[t["exemplar"][live]] * peak_v[t["exemplar"][live]] * total[live].max(axis=1)
        if layout is not None:          # bounds on the bands: a texel's is sum_q |P[p, q]| band q's
            bound = blocks.bound(bound, *layout)
        gamma, offset = t["transfer"]
        with np.errstate(over="ignore"):
            check_shadeable(t["geometry"], transfer.inverse(bound, gamma, offset))

    @staticmethod
    def significance_order(val, offset) -> np.ndarray:
        """The permutation that sorts each texel's coefficients (rows offset[h]:offset[h + 1] of val)
        by channel-summed energy, largest first, ties by position (stable)."""
        val = np.asarray(val, np.float64)
        e = np.sum(val * val, axis=1) if val.ndim == 2 else val * val
        owner = np.repeat(np.arange(len(offset) - 1), np.diff(offset))
        return np.lexsort((np.arange(len(e)), -e, owner))

    @classmethod
    def shading_tables(cls, header, sections) -> dict:
        """What shade_eob reads of one file: per valid texel an int4 record (exemplar, first
        coefficient, count, 0); per coefficient one float4 (its values, the packed index
        r | c << 16 in the last lane: one load per coefficient); the bases U, V; per object its
        transfer back (1/g, e^g, e, g)."""
        return cls._row_tables(header, sections)[0]

    @classmethod
    def _row_tables(cls, header, sections) -> tuple[dict, tuple | None]:
        """(:meth:`shading_tables` of the file's coded rows, its blocks' layout or None): a file
        coded in blocks has one row per band, :class:`EOBSegments` makes them its texels' segments."""
        t = cls.read_codes(header, sections)
        m2, nc = t["geometry"]["shape"][2:]
        count = np.diff(t["offset"])
        layout = blocks.from_file(header, sections, t["geometry"])
        cls._check_bound(t, layout)
        gamma, offset = t["transfer"]
        records = np.stack([t["exemplar"], t["offset"][:-1], count, np.zeros_like(count)], axis=1)
        # Each texel's coefficients in order of significance (stored energy, largest first; ties
        # by index): a prefix is the best coarser code of that length (the level of detail).
        order = cls.significance_order(t["val"], t["offset"])
        coefs = np.zeros((len(t["idx"]), 4), np.float32)
        coefs[:, :nc] = t["val"][order]
        r, c = np.divmod(t["idx"][order].astype(np.int64), m2)
        coefs[:, 3] = (r | (c << 16)).astype(np.uint32).view(np.float32)
        # What the kernel takes the pixel back with: 1/g, e^g, e, g (g = 1: nothing to do).
        back = np.array([[1.0 / gamma, offset ** gamma, offset, gamma]], np.float32)
        return {"geometry": t["geometry"], "records": records, "coefs": coefs, "U": t["U"], "V": t["V"],
                "transfer": back}, layout

    @staticmethod
    def cell_tables(tables: dict, texel_object: np.ndarray) -> list:
        """eob_decode_cells's tables after the cache records (a name: the renderer's table of that
        name): each texel's object (its transfer), V transposed (a run of a column's values is one
        vector load) with 16 values of padding after the last row."""
        vt = np.ascontiguousarray(tables["V"].transpose(0, 2, 1), np.float32).ravel()
        return [texel_object, "records", "coefs", "U", np.concatenate([vt, np.zeros(16, np.float32)]), "transfer"]

    @classmethod
    def lod_error_bound(cls, tables: dict, cap: int, channels: int) -> np.ndarray:
        """(n_texels,) bound on what capping each texel at ``cap`` coefficients (the scene's
        shading tables: each texel's in order of significance) changes in its coded HRDF
        Y = U S V^T (the transfer's domain; radiance for linear files), in Frobenius norm over its
        directions and channels: ||Y - Y_cap|| <= ||U||_2 ||V||_2 sqrt(sum of the dropped
        coefficients' energies), from the stored values alone (||U||_2 = 1 for an orthonormal
        exemplar; a rounded one is measured). Every direction cell, and so every pixel's coded
        value, moves by at most that much."""
        rec = tables["records"].astype(np.int64)
        vals = tables["coefs"][:, :channels].astype(np.float64)
        e = np.sum(vals * vals, axis=1)
        owner = np.repeat(np.arange(len(rec)), rec[:, 2])
        rank = np.arange(len(e)) - np.repeat(rec[:, 1], rec[:, 2])
        dropped = np.bincount(owner, np.where(rank >= cap, e, 0.0), minlength=len(rec))
        norm_u = np.array([np.linalg.norm(u.astype(np.float64), 2) for u in tables["U"]] or [0.0])
        norm_v = np.array([np.linalg.norm(v.astype(np.float64), 2) for v in tables["V"]] or [0.0])
        return norm_u[rec[:, 0]] * norm_v[rec[:, 0]] * np.sqrt(dropped) if len(rec) else np.zeros(0)

    @classmethod
    def decode_parts(cls, header, sections, device=None) -> SurfaceLightField:
        t = cls.read_codes(header, sections)
        m1, m2 = t["geometry"]["shape"][1:3]
        gamma, offset = t["transfer"]
        layout = blocks.from_file(header, sections, t["geometry"])
        if gamma < 1 or layout is not None:
            cls._check_bound(t, layout)
        H = kernels.reconstruct(t["U"], t["V"], t["exemplar"], t["offset"], t["idx"], t["val"], m1, m2,
                                runtime=device)
        if layout is not None:
            H = blocks.unblock(H, *layout, runtime=device)
        if gamma < 1:
            H = transfer.inverse(H, gamma, offset).astype(np.float32)
        return assemble(t["geometry"], H)


class EOBSegments(EOBCodec):
    """EOB's shader for a scene that holds files coded in blocks (slfcl.eob.blocks; eob_shade.cl's
    SEGMENTS): a texel's coded HRDF is the weighted sum of coded rows, y = sum_q P[p, q] y_q over
    its block's bands, each row coded as a texel is; a texel coded alone, and every texel of a file
    without blocks in the same scene, is its own row at weight 1. The transfer back is of the
    texel's y, so a pixel is the decoded light field's (up to float rounding)."""
    shader = Shader(files=("footprint.cl", "eob_shade.cl", "shade.cl"), kernel="shade",
                    tables=("records", "segments", "coefs", "U", "V", "transfer"),
                    refs={"records": ("segments", None, None, None), "segments": ("U", "coefs", None, None)},
                    bound="MAXK", defines={"SEGMENTS": 1}, twin=reference.shade_eob,
                    cells=CellCache("eob_cells.cl", "eob_decode_cells"))

    @classmethod
    def shading_tables(cls, header, sections) -> dict:
        """EOBCodec's tables of the coded rows, the rows' records made segments (exemplar, first
        coefficient, count, weight as float bits; rows that keep nothing left out), and per valid
        texel one int4 record (first segment, segments, their largest count, 0)."""
        t, layout = EOBCodec._row_tables(header, sections)
        rows = t["records"]
        nv = len(rows)
        members, alone, P = layout if layout is not None else \
            (np.zeros((0, 1), np.int64), np.arange(nv, dtype=np.int64), np.ones((1, 1), np.float32))
        nb, bb = members.shape
        # (texel, row, weight) of every band q of every block texel p (row k bb + q, weight P[p, q]),
        # then of every lone texel (its row, weight 1)
        texel = np.concatenate([np.repeat(members.ravel(), bb), alone])
        bands = np.broadcast_to(np.arange(nb * bb).reshape(nb, 1, bb), (nb, bb, bb))
        row = np.concatenate([bands.ravel(), nb * bb + np.arange(len(alone))])
        weight = np.concatenate([np.tile(np.asarray(P, np.float32), (nb, 1)).ravel(), np.ones(len(alone), np.float32)])
        keep = rows[row, 2] > 0
        order = np.argsort(texel[keep], kind="stable")
        texel, row, weight = texel[keep][order], row[keep][order], weight[keep][order]
        segments = np.stack([rows[row, 0], rows[row, 1], rows[row, 2],
                             weight.astype(np.float32).view(np.int32)], axis=1).astype(np.int32)
        n = np.bincount(texel, minlength=nv)
        largest = np.zeros(nv, np.int64)
        np.maximum.at(largest, texel, rows[row, 2])
        records = np.stack([np.cumsum(n) - n, n, largest, np.zeros(nv, np.int64)], axis=1)
        return {**t, "records": records, "segments": segments}

    @staticmethod
    def cell_tables(tables: dict, texel_object: np.ndarray) -> list:
        out = EOBCodec.cell_tables(tables, texel_object)
        return out[:2] + ["segments"] + out[2:]

    @classmethod
    def lod_error_bound(cls, tables: dict, cap: int, channels: int) -> np.ndarray:
        """EOBCodec's bound per coded row (the segments' distinct rows, which cover the
        coefficients in order), a texel's the sum over its segments of their row's times |weight|
        (the triangle inequality over y = sum_q w_q y_q)."""
        seg = tables["segments"].astype(np.int64)
        firsts, at = np.unique(seg[:, 1], return_index=True)
        rows = np.stack([seg[at, 0], firsts, seg[at, 2], np.zeros_like(firsts)], axis=1)
        per_row = EOBCodec.lod_error_bound({**tables, "records": rows}, cap, channels)
        weight = np.abs(tables["segments"][:, 3].view(np.float32).astype(np.float64))
        per = per_row[np.searchsorted(firsts, seg[:, 1])] * weight if len(seg) else np.zeros(0)
        rec = tables["records"].astype(np.int64)
        owner = np.repeat(np.arange(len(rec)), rec[:, 1])
        index = np.repeat(rec[:, 0], rec[:, 1]) + np.arange(len(owner)) - np.repeat(np.cumsum(rec[:, 1]) - rec[:, 1], rec[:, 1])
        return np.bincount(owner, per[index], minlength=len(rec))


# The streaming driver (the in-memory one is EOBCodec.encode): the same pipeline over a chunked SLF.

def _check(codec, chunk_texels, kmeans_sample, max_train, rounds):
    if not isinstance(codec, EOBCodec):
        raise TypeError(f"codec must be an EOBCodec, got {type(codec).__name__}")
    check_number("chunk_texels", chunk_texels, 1, integer=True)
    check_number("kmeans_sample", kmeans_sample, 1, integer=True)
    check_number("max_train", max_train, 1, integer=True)
    check_number("rd_rounds", rounds, 1, 16, integer=True)


def encode_chunked(source, codec=None, chunk_texels: int = CHUNK_TEXELS, workers=None, scheduler=None,
                   client=None, progress=None, kmeans_sample: int = encoder.KMEANS_SAMPLE, max_train: int = encoder.MAX_TRAIN,
                   rd_rounds: int = encoder.RD_ROUNDS) -> bytes:
    """EOB file bytes of a chunked SLF (:class:`slfcl.chunked.ChunkedSLF` or its folder), read
    ``chunk_texels`` texels at a time. ``workers`` (a new LocalCluster), ``scheduler`` (an
    address) or ``client`` run the tasks on Dask; none: in this process. The workers must read
    the source at the same path. ``codec.stats_`` gets the encode's figures."""
    codec = EOBCodec() if codec is None else codec
    _check(codec, chunk_texels, kmeans_sample, max_train, rd_rounds)
    blocks.check(codec, streaming=True)
    src = source if isinstance(source, ChunkedSLF) else ChunkedSLF(source)
    if not check_target(workers, scheduler, client):
        return encoder.encode_source(src, codec, Runner(None, progress), chunk_texels, kmeans_sample, max_train,
                                     rd_rounds)
    with open_client(workers, scheduler, client) as (c, _):
        return encoder.encode_source(src, codec, Runner(c, progress, "slfcl-encode"), chunk_texels, kmeans_sample,
                                     max_train, rd_rounds)
