"""SHCodec: per-texel real spherical harmonics over the hemisphere, the directional-lightmap
practice of game engines.

Encoding, per texel and channel: least squares on the m1*m2 cell-centre directions
(:func:`slfcl.hemisphere.directions`) with Tikhonov damping ``lam * diag(1 + l(l+1))``,
``lam = regularization * trace(B^T B) / n_basis``. On the hemisphere alone the SH are far from
orthogonal (functions even and odd in z nearly coincide), so B^T B is ill-conditioned long
before (L+1)^2 reaches m1*m2; the damping keeps coefficients bounded (and float16-safe) and
prefers smooth fits. Default 1e-6: at L = 8 on glossy_slf the best of 0 to 1e-2, where 0 lets
the float16 coefficients cancel (docs/baselines.md).

Rate: ``order`` may be fractional. With L = floor(order) and f = order - L, every texel gets
order L and the round(f * n) texels whose squared error falls most from L to L+1 get order L+1,
so the file size moves almost continuously with ``order`` (what :mod:`slfcl.rate` needs) and the
extra bytes go where they buy the most error.

Knowledge (the same as EOB's, see :mod:`slfcl.noise`): ``gamma`` < 1 fits the coefficients in
the transfer's domain (:mod:`slfcl.transfer`, recorded in the header as EOB's files do; decoding
takes the result back); ``noise = "variance"`` shrinks each texel's samples, per channel, in an
orthonormal basis Q of the span of its SH (the left singular vectors of the sampled basis): each
coordinate z = Q_b . x by the empirical Wiener gain max(0, 1 - s2 / z^2), s2 = sum_m Q[m, b]^2
var_m its noise variance (var: the capture's per-cell variance through the transfer's
derivative), then fits the SH as usual. Shrinking the SH coefficients themselves would break the
cancellations of nearly dependent functions on the hemisphere (docs/baselines.md).

Storage: per texel its order (uint8) and a power-of-two exponent (int8), then its (L+1)^2 x C
coefficients as float16 mantissas (the largest of the texel in [0.5, 1)).
"""
from __future__ import annotations

import math

import numpy as np

from .. import container
from .. import noise as noise_mod
from .. import transfer
from ..codecs import Codec, register_codec
from ..container import FormatError
from ..layout import Timer, as_slf, assemble, check_choice, check_number, geometry_from, geometry_parts, section
from ..hemisphere import directions
from . import kernels
from .float16 import quantise16


def sh_basis(w: np.ndarray, L: int) -> np.ndarray:
    """(..., (L+1)^2) real SH (no Condon-Shortley phase, index l*l + l + m) of unit directions
    (..., 3), float64, by the same recurrence as sh.cl."""
    w = np.asarray(w, np.float64)
    ct = np.clip(w[..., 2], -1.0, 1.0)
    st = np.sqrt(np.maximum(1.0 - ct * ct, 0.0))
    rxy = np.hypot(w[..., 0], w[..., 1])
    safe = np.where(rxy > 0, rxy, 1.0)
    cp, sp = np.where(rxy > 0, w[..., 0] / safe, 1.0), np.where(rxy > 0, w[..., 1] / safe, 0.0)
    out = np.zeros(w.shape[:-1] + ((L + 1) ** 2,))
    pmm = np.full(ct.shape, 0.5 / np.sqrt(np.pi))
    cm, sm = np.ones_like(ct), np.zeros_like(ct)
    for m in range(L + 1):
        if m:
            pmm = pmm * np.sqrt((2 * m + 1) / (2 * m)) * st
            cm, sm = cm * cp - sm * sp, sm * cp + cm * sp
        p1, p = np.zeros_like(ct), pmm
        for l in range(m, L + 1):
            if l > m:
                a = np.sqrt((4 * l * l - 1) / (l * l - m * m))
                b = np.sqrt(((l - 1) ** 2 - m * m) / (4 * (l - 1) ** 2 - 1)) if l - 1 > m else 0.0
                p1, p = p, a * (ct * p - b * p1)
            j = l * l + l
            if m == 0:
                out[..., j] = p
            else:
                out[..., j + m] = np.sqrt(2.0) * p * cm
                out[..., j - m] = np.sqrt(2.0) * p * sm
    return out


def fit_matrix(m1: int, m2: int, L: int, regularization: float) -> np.ndarray:
    """((L+1)^2, m1*m2) damped least-squares operator: coefficients = A @ samples."""
    B = sh_basis(directions(m1, m2).reshape(-1, 3), L)
    G = B.T @ B
    l = np.floor(np.sqrt(np.arange(B.shape[1]))).astype(np.float64)
    lam = regularization * np.trace(G) / B.shape[1]
    return np.linalg.solve(G + lam * np.diag(1.0 + l * (l + 1.0)), B.T)


def span_basis(m1: int, m2: int, L: int) -> np.ndarray:
    """(M, r) orthonormal basis of the span of the SH up to L sampled at the cell centres (the
    left singular vectors of singular value above 1e-10 of the largest)."""
    U, s, _ = np.linalg.svd(sh_basis(directions(m1, m2).reshape(-1, 3), L), full_matrices=False)
    return U[:, s > 1e-10 * s[0]]


def shrink(H: np.ndarray, var: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """(n, M, C) samples with each coordinate z = Q_b . x shrunk by its Wiener gain
    max(0, 1 - s2 / z^2), s2 = sum_m Q[m, b]^2 var[n, m, c] (independent samples)."""
    H = np.asarray(H, np.float64)
    z = np.einsum("mb,nmc->nbc", Q, H)
    s2 = np.einsum("mb,nmc->nbc", Q * Q, np.asarray(var, np.float64))
    return H - np.einsum("mb,nbc->nmc", Q, (1.0 - noise_mod.wiener_gain(z * z, s2)) * z)


@register_codec
class SHCodec(Codec):
    """Real spherical harmonics up to ``order`` per texel (fractional orders: see the module).

    order           L >= 0, (ceil(L)+1)^2 <= m1*m2; fractional parts upgrade the best texels
    regularization  Tikhonov damping relative to the mean eigenvalue of B^T B, >= 0
    gamma           the transfer fitted in (1: linear radiance; 1/3: EOB's default)
    noise           "variance": shrink each coefficient by its noise (the SLF's recorded variance;
                    none recorded: no shrink); "off": code the input as it is
    """

    codec_id = "sh"
    _params = ("order", "regularization", "gamma", "noise")
    rate_knob = ("order", 0.0, 15.0, "linear", False)

    def __init__(self, order=2, regularization=1e-6, gamma=1.0, noise="off"):
        check_number("order", order, 0, 254)
        check_number("regularization", regularization, 0.0, 1e6)
        self.gamma = transfer.check_gamma(gamma)
        check_choice("noise", noise, noise_mod.BASELINE_NOISE)
        self.noise = noise
        self.order = int(order) if float(order).is_integer() else float(order)
        self.regularization = float(regularization)

    def rate_bounds(self, slf) -> tuple[float, float]:
        m1, m2 = as_slf(slf).angular_shape
        return 0.0, float(min(254, math.isqrt(m1 * m2) - 1))

    def encode(self, slf, device=None, progress=None) -> bytes:
        slf = as_slf(slf)
        n, m1, m2, nc = slf.radiance.shape
        M = m1 * m2
        L0 = int(math.floor(self.order))
        frac = float(self.order) - L0
        L1 = L0 + (frac > 0)
        if (L1 + 1) ** 2 > M:
            raise ValueError(f"order = {self.order} needs {(L1 + 1) ** 2} basis functions per texel, more than the "
                             f"m1*m2 = {M} directions of an HRDF")
        timer = Timer()
        Y, transfer_header, var = noise_mod.coded_input(slf, self.gamma, self.noise)
        H = Y.astype(np.float64).reshape(-1, M, nc)
        var = None if var is None else var.reshape(-1, M, nc)
        nv = len(H)

        def fit(L):
            A = fit_matrix(m1, m2, L, self.regularization)
            C = np.einsum("bm,nmc->nbc", A, (H if var is None else shrink(H, var, span_basis(m1, m2, L))))
            B = sh_basis(directions(m1, m2).reshape(-1, 3), L)
            err = np.sum((np.einsum("mb,nbc->nmc", B, C) - H) ** 2, axis=(1, 2))
            return C, err

        C0, e0 = fit(L0)
        order = np.full(nv, L0, np.uint8)
        if L1 > L0:
            C1, e1 = fit(L1)
            up = np.argsort(-(e0 - e1), kind="stable")[:int(round(frac * nv))]
            order[up] = L1
        timer.lap("fit")
        nb = (order.astype(np.int64) + 1) ** 2
        offset = np.concatenate([[0], np.cumsum(nb)])
        vals = np.zeros((int(offset[-1]), nc))
        for L, C in ((L0, C0),) + (((L1, C1),) if L1 > L0 else ()):
            sel = np.flatnonzero(order == L)
            rows = (offset[sel][:, None] + np.arange((L + 1) ** 2)[None, :]).ravel()
            vals[rows] = C[sel].reshape(-1, nc)
        mant, expo = quantise16(vals, offset)
        header, sections = geometry_parts(slf)
        header["codec"] = self.get_config()
        if transfer_header is not None:
            header["transfer"] = transfer_header
        sections.update({"order": order, "exponent": expo, "coef": mant})
        data = container.pack(header, sections)
        timer.lap("pack")
        self.stats_ = {"seconds": timer.seconds, "bytes": len(data), "raw_bytes": slf.nbytes,
                       "mean_coefficients": float(nb.mean()) if nv else 0.0}
        return data

    @classmethod
    def decode_parts(cls, header, sections, device=None):
        geo = geometry_from(header, sections, per_texel="order")
        n, m1, m2, c = geo["shape"]
        nv = int(geo["mask"].sum())
        order = section(sections, "order", np.uint8, (nv,))
        expo = section(sections, "exponent", np.int8, (nv,))
        if nv and (int(order.max()) + 1) ** 2 > m1 * m2:   # int first: uint8 255 + 1 wraps
            raise FormatError(f"a texel claims SH order {int(order.max())}, more basis functions than "
                              f"the {m1}x{m2} directions")
        total = int(np.sum((order.astype(np.int64) + 1) ** 2))
        coef = section(sections, "coef", np.float16, (total, c))
        if not np.all(np.isfinite(coef)):
            raise FormatError("section 'coef' holds non-finite values")
        return noise_mod.decoded_back(assemble(geo, kernels.sh_decode(order, coef, expo, m1, m2, runtime=device)),
                                      header, FormatError)
