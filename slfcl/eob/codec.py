"""EOBCodec: clustered exemplar orthonormal bases (CEOB), the flagship codec.

Encoding: the radiance through a transfer (:mod:`slfcl.transfer`, y = (H + e)^(1/3) - e^(1/3) by
default, so errors go where a tone-mapped image shows them); K-means clusters
(:mod:`slfcl.cluster`), per cluster trained exemplar bases (:mod:`slfcl.eob`) plus one shared DCT
exemplar; then :class:`slfcl.rd.ObjectCoder` quantises the bases, restricts each (cluster,
exemplar) to its noise support when the SLF records its Monte-Carlo variance (:mod:`slfcl.rd`:
what the members hold less of than their noise is left out), allocates coefficients (one
rate-distortion criterion for the object, or a threshold per HRDF), prunes exemplars that do not
pay for their bytes and quantises the values; the training is cached (:mod:`slfcl.cache`) so the
rate search reuses it. Decoding: :func:`slfcl.kernels.reconstruct`, then the transfer back.
"""
from __future__ import annotations

import numpy as np

from .. import cluster, container, kernels, reference, transfer
from .. import noise as noise_mod
from ..cache import cached, data_key
from ..codecs import CellCache, Codec, Shader, register_codec
from ..container import FormatError
from ..layout import (Timer, as_slf, assemble, check_choice, check_number, check_shadeable, geometry_from,
                     geometry_parts, section)
from ..slf import SurfaceLightField
from . import coding, rd, train


def _int_or_auto(text):
    return text if text == "auto" else int(text)


_int_or_auto.__name__ = "int"      # argparse: "invalid int value" ("auto" is the one word taken)

AUTO_CLUSTERS, AUTO_EXEMPLARS = 16, 8    # upper bounds of "auto": pruning keeps what pays (tools/bench_codec.py)
# "auto" clusters: K-means with 16, 8, 4, 2 and 1 clusters, the smallest file at the tolerance
# (EOBCodec.encode). Why not always 16: a
# cluster restricts its members to its own exemplars, and on a small object their bytes do not
# pay (tools/bench_images.py, builtin:teapot-glossy's 256-texel floor at 50:1: 16 clusters
# 33.28 dB image PSNR against the converged SLF, 1 cluster 35.51, CPCA 34.30).
AUTO_CLUSTER_STEPS = (16, 8, 4, 2, 1)


@register_codec
class EOBCodec(Codec):
    """Clustered exemplar orthonormal bases (CEOB; Miandji, Kronander and Unger).

    n_clusters      K-means clusters, each with its own exemplar set: a number (an upper bound), or
                    "auto": 16, 8, 4, 2 and 1 clusters each coded at the tolerance, the smallest
                    file kept (a small object cannot pay for many dictionaries)
    n_exemplars     exemplar pairs (U_a, V_a) per cluster, an upper bound (fewer where a cluster
                    has fewer HRDFs, or where an exemplar does not pay for its bytes), or "auto"
    train_sparsity  T, coefficients per HRDF during training
    tolerance       the rate knob: "rd": |y - y^| <= tolerance |y| over the whole object; per HRDF
                    |y_i - y^_i| <= tolerance |y_i| ("relative") or <= tolerance ("absolute"), y the
                    coded values (radiance through the transfer); default 0.017, about 5 % of the
                    radiance at gamma 1/3 (a cube root divides relative errors by 3)
    threshold       "rd" (one rate-distortion criterion for all HRDFs, see slfcl.rd), "relative"
                    or "absolute" (one threshold per HRDF)
    noise           where the Monte-Carlo noise comes from: "variance" (the SLF's per-cell
                    variance, recorded at capture), "estimate" (estimated from the data, white,
                    slfcl.noise), "auto" (the variance if present, else the estimate), or "off".
                    With noise, each (cluster, exemplar) codes only the coefficient positions its
                    members hold more than noise_kappa times their noise in (slfcl.rd: the noise
                    support), so the coder leaves out what is noise. Default "variance": a
                    capture's own variance is used, an SLF without one is coded as it is
    noise_kappa     the noise support's factor (2: break-even; larger leaves out more; 0: no support)
    noise_floor     also never code an HRDF below its own noise energy (the discrepancy principle;
                    measured: -2.8 dB image PSNR at equal bytes on `slfcl demo --quick`, a floor per
                    HRDF removes signal too), off by default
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
    """

    codec_id = "eob"
    shader = Shader(files=("footprint.cl", "eob_shade.cl", "shade.cl"), kernel="shade",
                    tables=("records", "coefs", "U", "V", "transfer"),
                    refs=("U", "coefs", None, None), bound="MAXK", twin=reference.shade_eob,
                    cells=CellCache("eob_cells.cl", "eob_decode_cells"))
    rate_knob = ("tolerance", 1e-4, 2.0, "log", True)   # slfcl.rate: (name, lo, hi, scale, size falls as it grows)
    _params = ("n_clusters", "n_exemplars", "train_sparsity", "tolerance", "threshold", "noise", "noise_kappa",
               "noise_floor", "noise_scale", "gamma", "weight", "prune", "train_fraction", "max_iter", "tol", "feature", "basis_dtype", "random_state")
    choices = {"threshold": rd.ALLOCATIONS, "noise": noise_mod.NOISE_MODES, "weight": rd.WEIGHTS, "feature": cluster.FEATURES,
               "basis_dtype": ("auto", "float16", "float32")}
    option_types = {"n_clusters": _int_or_auto, "n_exemplars": _int_or_auto}   # for slfcl.cli.options

    def __init__(self, n_clusters="auto", n_exemplars="auto", train_sparsity=16, tolerance=0.017, threshold="rd",
                 noise="variance", noise_kappa=rd.SUPPORT_KAPPA, noise_floor=False, noise_scale=1.0, gamma=1 / 3,
                 weight="none", prune=True, train_fraction=0.3, max_iter=20, tol=1e-3,
                 feature="shape", basis_dtype="auto", random_state=0):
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
        self.n_clusters = n_clusters if n_clusters == "auto" else int(n_clusters)
        self.n_exemplars = n_exemplars if n_exemplars == "auto" else int(n_exemplars)
        self.train_sparsity = int(train_sparsity)
        self.tolerance, self.threshold, self.train_fraction = float(tolerance), threshold, float(train_fraction)
        self.noise, self.noise_scale, self.weight, self.prune = noise, float(noise_scale), weight, prune
        self.noise_kappa, self.noise_floor = float(noise_kappa), noise_floor
        self.max_iter, self.tol, self.feature = int(max_iter), float(tol), feature
        self.basis_dtype, self.random_state = basis_dtype, int(random_state)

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

    def _cluster_choices(self, n_lit: int) -> tuple[int, ...]:
        """The cluster counts :meth:`encode` tries, in order."""
        if self.n_clusters != "auto":
            return (self.n_clusters,)
        return tuple(k for k in AUTO_CLUSTER_STEPS if k <= max(n_lit, 1)) or (1,)

    def _train(self, H, energy, n_clusters, device, progress, timer):
        """K-means, training sample and per-cluster EOB training (cached by :meth:`encode`)."""
        from tqdm.auto import tqdm

        n_exemplars = self._sizes()[1]
        rng = np.random.default_rng(self.random_state)
        labels = cluster.kmeans(cluster.features(H, self.feature), n_clusters, self.random_state)
        timer.lap("cluster")
        norms = np.sqrt(energy)
        sample = cluster.training_sample(norms, labels, self.train_fraction, rng)
        Us, Vs, cluster_exemplars, energies = [], [], [], []
        n_found = int(labels.max()) + 1 if labels.size else 0
        bar = tqdm(range(n_found), desc="train EOB", unit="cluster", disable=None if progress is None else not progress)
        for c in bar:
            part = sample[labels[sample] == c]
            # With relative thresholds every HRDF's coefficient count weighs the same whatever its
            # brightness: train on unit-norm HRDFs so the energy counts shape, not intensity
            # (measured: 5 % fewer coefficients at equal SNR on the synthetic scene). Also for
            # "rd", though it weighs errors by energy: 2 % fewer bytes at 38 dB than training
            # on the raw HRDFs (glossy_slf 64x64, 16 x 8 exemplars).
            Ht = (H[part] / norms[part][:, None, None, None]).astype(np.float32) if self._unit_training() else H[part]
            res = train.train_cluster(Ht, n_exemplars, self.train_sparsity, self.max_iter, self.tol,
                                    rng, device, on_iteration=lambda it, E: bar.set_postfix(iter=it, energy=f"{E:.3g}"))
            cluster_exemplars.append(tuple(range(len(Us), len(Us) + len(res.U))))
            Us += list(res.U)
            Vs += list(res.V)
            energies.append({"energy": res.energy, "seconds": res.seconds, "train_hrdfs": int(part.size),
                             "reseeded": res.reseeded, "reverted": res.reverted})
        timer.lap("train")
        return labels, tuple(Us), tuple(Vs), tuple(cluster_exemplars), tuple(energies)

    def _unit_training(self):
        return self.threshold != "absolute"

    def _recorded_noise(self, slf, H_lin, offset):
        """(noise for the support: ("cells", variance) or None; noise energy per valid HRDF or
        None; where it came from: "variance", "off", "off (no variance)" or "to estimate"), all
        times noise_scale."""
        mode = self.noise
        have = slf.variance is not None
        if mode == "off" or (mode == "variance" and not have):
            return None, None, "off" if mode == "off" else "off (no variance)"
        if have and mode in ("variance", "auto"):
            var = self.noise_scale * transfer.variance(slf.variance[slf.mask], H_lin, self.gamma, offset)
            return ("cells", var), noise_mod.from_variance(var), "variance"
        return None, None, "to estimate"

    def encode(self, slf, device=None, progress=None) -> bytes:
        slf = as_slf(slf)
        n, m1, m2, nc = slf.radiance.shape
        if self.train_sparsity > m1 * m2:
            raise ValueError(f"train_sparsity = {self.train_sparsity} exceeds the m1*m2 = {m1 * m2} coefficients of an HRDF")
        timer = Timer()
        H_lin = slf.radiance[slf.mask]                            # a copy: the caller's array is never touched
        offset = transfer.offset_for(H_lin) if self.gamma < 1 else 0.0
        H = np.ascontiguousarray(transfer.forward(H_lin, self.gamma, offset), np.float32)
        energy = np.sum(H.astype(np.float64) ** 2, axis=(1, 2, 3))
        noise = self._recorded_noise(slf, H_lin, offset)
        header, geo = geometry_parts(slf)
        header["codec"] = self.get_config()
        if self.gamma < 1:
            header["transfer"] = transfer.to_header(self.gamma, offset)
        # Each count's coder first, then one target for all: the tolerance on top of the least of
        # their floors (what a noise support leaves out, slfcl.rd), so every file that meets it
        # has the same estimated error and the smallest wins (ties: more clusters); a count
        # whose own floor lies above the target cannot compete. Each count's size falls steadily
        # with the tolerance, and so does their least, which the rate search relies on (measured:
        # targets on each count's own floor favoured the counts that leave out most, -1.3 dB on
        # builtin:teapot-glossy at 100:1; stopping at the first rise let sizes jump).
        choices = self._cluster_choices(int(np.count_nonzero(energy)))
        # Training depends on neither the tolerance nor the rate: the rate search, and the other
        # budgets of a report, reuse it. All counts' training as one cache entry (one per count
        # would be five entries an encode cycles through, more than the cache holds).
        key = ("eob-train", data_key(H), choices, self._sizes()[1], self.train_sparsity, self.train_fraction,
               self.max_iter, self.tol, self.feature, self._unit_training(), self.random_state)
        trained, warm = cached(key, lambda: {k: self._train(H, energy, k, device, progress, timer) for k in choices})
        coders = [self._coder(k, trained[k], warm, H, noise, m1, m2, timer) for k in choices]
        base = min(rd.support_floor(c["oc"].cand, c["oc"].weight) for c in coders) if len(coders) > 1 else None
        results = []
        for coder in coders:
            coder["oc"].base_floor = base
            results.append(self._encode_with(coder, header, geo, timer))
        tried = {coder["k"]: len(data) for coder, (data, _) in zip(coders, results)}
        floors = {coder["k"]: st["floor"] for coder, (_, st) in zip(coders, results)}
        met_k = [coder["k"] for coder, (_, st) in zip(coders, results) if st["reached"]]
        met = [r for r in results if r[1]["reached"]]
        # None meets a tolerance of 0 (all the worth kept): the file of the least floor.
        best = min(met, key=lambda r: len(r[0])) if met else min(results, key=lambda r: r[1]["floor"])
        data, self.stats_ = best
        self.stats_.update({"seconds": timer.seconds, "clusters_tried": tried, "clusters_met": met_k,
                            "floors": floors, "raw_bytes": slf.nbytes})
        return data

    def _coder(self, n_clusters, trained, warm, H, recorded_noise, m1, m2, timer) -> dict:
        """The rd.ObjectCoder of this many K-means clusters at most, from their training."""
        labels, Us, Vs, cluster_exemplars, energies = trained
        Us, Vs, cluster_exemplars = list(Us), list(Vs), [list(e) for e in cluster_exemplars]
        n_found = len(cluster_exemplars)
        # One shared, untrained DCT exemplar joins every cluster's candidates: its first basis
        # pair is the constant, so a flat (diffuse) HRDF costs exactly one coefficient whatever
        # the clustering and training made of it, and smooth HRDFs get a good basis too. The
        # decoder computes it: the file only says whether some HRDF uses it.
        shared = len(Us)
        Us.append(train.dct_basis(m1))
        Vs.append(train.dct_basis(m2))
        cluster_exemplars = [ex + [shared] for ex in cluster_exemplars]
        timer.lap("train")

        support = self.noise_kappa > 0
        noise, noise2, noise_from = recorded_noise
        oc = rd.ObjectCoder(H, labels, Us, Vs, cluster_exemplars, shared, self.threshold, self.tolerance,
                            self.basis_dtype, weight=rd.tonemap_weight(H) if self.weight == "tonemap" else None,
                            noise=noise if support else None, kappa=self.noise_kappa)
        if noise_from == "to estimate":        # from the candidates' smallest coefficients, then the support
            c = oc.cand
            noise2 = self.noise_scale * noise_mod.estimate(c.rel, c.pair_hrdf, c.energy, oc.H.shape[3], oc.labels)
            noise, noise_from = ("white", noise2), "estimated"
            if support:
                oc.restrict(noise, self.noise_kappa)
        oc.set_floor(noise2 if self.noise_floor else None)
        timer.lap("project")
        return {"k": n_clusters, "oc": oc, "n_found": n_found, "trained": len(Us) - 1, "energies": energies,
                "warm": warm, "noise_from": noise_from, "noise2": noise2}

    def _encode_with(self, coder, header, geo, timer):
        """(file, stats) of one coder (see :meth:`_coder`)."""
        oc, n_found = coder["oc"], coder["n_found"]

        def pack(alloc):
            c, qval, step = oc.finish(alloc)
            sections = dict(geo)
            sections.update(rd.file_sections(oc, c, qval, step, n_found))
            return container.pack(header, sections), c, sections

        alloc = oc.allocate()
        data, codes, sections = pack(alloc)
        pruned, used = False, None
        if self.prune:
            # What one coefficient costs in this file, measured: the price exemplars compete with.
            coef = container.pack({}, {k: sections[k] for k in ("coef_idx", "coef_val", "coef_zz", "coef_map",
                                                                "coef_delta", "coef_dz", "step", "count") if k in sections})
            live = oc.prune(alloc, max(len(coef), 1) / max(int(codes.count.sum()), 1))
            if not live.all():
                alloc2 = oc.allocate(live)
                data2, codes2, sections2 = pack(alloc2)
                # Pruning is a prediction from estimated bytes: never keep a larger file.
                if len(data2) < len(data):
                    data, codes, sections, alloc, pruned, used = data2, codes2, sections2, alloc2, True, live
        timer.lap("code")
        count = codes.count
        noise_from, noise2 = coder["noise_from"], coder["noise2"]
        stats = {"cached_training": coder["warm"], "clusters": n_found, "exemplars_trained": coder["trained"],
                 "dct_exemplar_used": "shared_dct" in sections,
                 "exemplars_stored": int(sections["U"].shape[0]), "pruned": pruned,
                 "mean_count": float(count.mean()) if count.size else 0.0,
                 "noise": noise_from, "noise_limited": float(np.mean(alloc.noise_limited)) if count.size else 0.0,
                 "residual2": codes.residual, "noise2": noise2,
                 "noise_support": None if oc.cand.support is None else float(oc.cand.support.mean()),
                 "basis_bytes": sum(len(container.pack({}, {k: sections[k]})) for k in ("U", "V")),
                 "training": list(coder["energies"]), "bytes": len(data),
                 "floor": rd.support_floor(oc.cand, oc.weight, used),
                 "reached": self.threshold != "rd" or bool(alloc.threshold > 0)}
        return data, stats

    @classmethod
    def read_codes(cls, header, sections) -> dict:
        """The checked tables of an EOB file: geometry, bases U, V (float32), and per valid texel
        its exemplar, coefficient offsets, packed indices and dequantised values (float32).
        Shared by :meth:`decode_parts` and the renderer (slfcl.render)."""
        geo = geometry_from(header, sections, per_texel="count")
        n, m1, m2, c = geo["shape"]
        nv = int(geo["mask"].sum())
        U, V = rd.read_bases(sections, m1, m2, section, FormatError)
        E = U.shape[0]
        exemplar = section(sections, "exemplar", np.uint16, (nv,))
        count = section(sections, "count", np.uint32, (nv,))
        step = section(sections, "step", np.int16, (nv,))
        if np.any(count > m1 * m2):
            raise FormatError(f"a texel claims more than m1*m2 = {m1 * m2} coefficients")
        live = count > 0
        if np.any(exemplar[live] >= E):
            raise FormatError(f"a texel names exemplar {int(exemplar[live].max())} of {E}")
        offset = np.concatenate([[0], np.cumsum(count, dtype=np.int64)])
        total = int(offset[-1])
        idx, qval = rd.read_coefficients(sections, count, exemplar, m1 * m2, c, section, FormatError)
        if total and int(idx.max()) >= m1 * m2:
            raise FormatError(f"a coefficient index {int(idx.max())} is out of range for {m1}x{m2} directions")
        if not np.all(np.isfinite(U)) or not np.all(np.isfinite(V)):
            raise FormatError("bases hold non-finite values")
        # A step exponent is bounded so that every int16 value times its step, taken back from
        # the opponent colour space, is a finite float32 (above: inf pixels; below 2^-160 every
        # value underflows to 0 anyway). The decoder and the renderer both read through here.
        e = step.astype(np.int64)
        lo, hi = -coding.STEP_DENOM * 160, coding.step_exponent_max(c)
        if e.size and (int(e.max()) > hi or int(e.min()) < lo):
            i = int(np.argmax((e > hi) | (e < lo)))
            raise FormatError(f"section 'step': exponent {int(e[i])} of valid texel {i} is outside "
                              f"[{lo}, {hi}] (float32's range)")
        return {"geometry": geo, "U": U.astype(np.float32), "V": V.astype(np.float32),
                "transfer": transfer.from_header(header, FormatError),
                "exemplar": np.where(live, exemplar, 0).astype(np.int64), "offset": offset, "idx": idx,
                "val": coding.dequantise(qval, step, offset)}

    @classmethod
    def _check_bound(cls, t) -> None:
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
        t = cls.read_codes(header, sections)
        m2, nc = t["geometry"]["shape"][2:]
        count = np.diff(t["offset"])
        cls._check_bound(t)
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
                "transfer": back}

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
        if gamma < 1:
            cls._check_bound(t)
        H = kernels.reconstruct(t["U"], t["V"], t["exemplar"], t["offset"], t["idx"], t["val"], m1, m2,
                                runtime=device)
        if gamma < 1:
            H = transfer.inverse(H, gamma, offset).astype(np.float32)
        return assemble(t["geometry"], H)
