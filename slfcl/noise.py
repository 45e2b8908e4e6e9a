"""The noise energy of each HRDF: what a coder may leave out because the noise explains it.

EOB uses it two ways: the noise support (:mod:`slfcl.eob.rd`, on by default where the SLF records its
variance: positions of a cluster's exemplar whose members hold less energy than noise are left
out) and, optionally, a floor per HRDF (``noise_floor``, the discrepancy principle below).

A Monte-Carlo capture's HRDF is the converged one plus noise; coding it below its noise energy
N_i = E|noise_i|^2 spends bytes on the noise (and keeps it in the decoded SLF). The discrepancy
principle stops at a residual of N_i instead: what is left out is what the noise explains.

- ``from_variance``: N_i = sum over directions and channels of the per-cell variance of the
  Monte-Carlo mean (``SurfaceLightField.variance``, recorded at capture).
- ``estimate``: without a recorded variance, a robust estimate from the data: in the basis that
  compacts an HRDF best (its coding candidates), the signal sits in few large coefficients and
  white noise spreads evenly over all m1*m2 of them, so a low quantile of the sorted coefficient
  energies is noise alone. The per-coefficient noise energy is that quantile divided by the same
  quantile of the chi-square law of C channels' squared Gaussian noise, times m1*m2 coefficients.
  Estimates are pooled over each HRDF's cluster (the median of its members' noise-to-signal
  ratios, times each member's own energy) to tame the spread of a 256-value sample.
  The estimate errs low (the trained exemplars fit a little of the noise), on the side of coding
  some noise, never signal; the untrained DCT pair alone errs high, so it is not used (figures:
  docs/eob.md).
"""
from __future__ import annotations

import numpy as np

NOISE_MODES = ("off", "variance", "estimate", "auto")
QUANTILE = 0.25     # of the sorted energies, counted from the smallest: noise alone in a compact basis


def from_variance(variance: np.ndarray) -> np.ndarray:
    """(n,) float64 sum of the per-cell variance of (n, m1, m2, C) HRDFs."""
    return np.sum(np.asarray(variance, np.float64), axis=(1, 2, 3))


def spec_energy(noise) -> np.ndarray:
    """(n,) float64 noise energy per HRDF of a coder's noise: ("white", energies) or ("cells",
    per-cell variance), as slfcl.eob.rd takes it."""
    kind, val = noise
    return np.asarray(val, np.float64) if kind == "white" else from_variance(val)


def _chi2_quantile(q: float, dof: int) -> float:
    from scipy.stats import chi2
    return float(chi2.ppf(q, dof))


def estimate(rel_sorted: np.ndarray, pair_hrdf: np.ndarray, energy: np.ndarray, n_channels: int,
             labels: np.ndarray | None = None) -> np.ndarray:
    """(n,) estimated noise energy per HRDF from its candidates' sorted relative coefficient
    energies (:class:`slfcl.eob.rd.Candidates` ``rel``, descending): the least over its candidates
    of the QUANTILE energy, in units of chi-square(C) noise (see the module docstring)."""
    n = energy.size
    mm = rel_sorted.shape[1]
    if rel_sorted.shape[0] == 0:
        return np.zeros(n)
    k = min(mm - 1, int(round((1.0 - QUANTILE) * (mm - 1))))
    low = rel_sorted[:, k].astype(np.float64)             # the QUANTILE-th smallest
    per = np.full(n, np.inf)
    np.minimum.at(per, pair_hrdf, low)
    per[~np.isfinite(per)] = 0.0
    sigma2 = per * energy / _chi2_quantile(QUANTILE, n_channels)   # per coefficient and channel
    N = sigma2 * mm * n_channels
    if labels is not None and n:
        # Pool within clusters: the noise-to-signal ratio of a member is near its cluster's.
        ratio = np.divide(N, energy, out=np.zeros(n), where=energy > 0)
        labels = np.asarray(labels, np.int64)
        N = pooled_ratio(ratio, energy, labels, int(labels.max()) + 1)[labels] * energy
    return N


def pooled_ratio(ratio: np.ndarray, energy: np.ndarray, labels: np.ndarray, n_clusters: int) -> np.ndarray:
    """(n_clusters,) the median noise-to-signal ratio of each cluster's lit members (0: none)."""
    out = np.zeros(n_clusters)
    for c in range(n_clusters):
        m = (labels == c) & (energy > 0)
        if m.any():
            out[c] = np.median(ratio[m])
    return out


# Equal knowledge for every codec ---------------------------------------------------------------
# The baselines (slfcl.baselines) code in the same transfer as EOB and know the same noise: the
# capture's per-cell variance of the mean, propagated through the transfer's derivative
# (slfcl.transfer.variance), so a coefficient's noise energy is its basis vector's squared
# entries weighted by the cells' variance (independent cells).

BASELINE_NOISE = ("off", "variance")


def coded_input(slf, gamma: float, noise: str, noise_scale: float = 1.0):
    """(valid HRDFs in the transfer's domain (nv, m1, m2, C) float32, the transfer's header entry
    (None when linear), their per-cell noise variance in that domain (nv, m1, m2, C) float64, or
    None when ``noise`` is "off" or the SLF records no variance)."""
    from . import transfer
    H_lin = slf.radiance[slf.mask]
    offset = transfer.offset_for(H_lin) if gamma < 1 else 0.0
    Y = np.ascontiguousarray(transfer.forward(H_lin, gamma, offset), np.float32)
    var = None
    if noise == "variance" and slf.variance is not None:
        var = float(noise_scale) * transfer.variance(slf.variance[slf.mask], H_lin, gamma, offset)
    return Y, (transfer.to_header(gamma, offset) if gamma < 1 else None), var


def with_radiance(slf, Y):
    """A copy of ``slf`` whose valid texels hold ``Y`` (its other texels zero), no variance."""
    from .slf import SurfaceLightField
    rad = np.zeros(slf.radiance.shape, np.float32)
    rad[slf.mask] = Y
    return SurfaceLightField(rad, slf.texels, slf.atlas_shape, slf.mask, slf.mapping, slf.name, dict(slf.meta), None)


def decoded_back(slf, header: dict, FormatError):
    """The decoded ``slf`` taken back from the transfer its file records (unchanged when linear:
    files written before the transfer decode bit-identically)."""
    from . import transfer
    g, e = transfer.from_header(header, FormatError)
    if g == 1.0:
        return slf
    with np.errstate(over="ignore", invalid="ignore"):
        H = transfer.inverse(slf.radiance[slf.mask], g, e).astype(np.float32)
    if not np.all(np.isfinite(H)):
        raise FormatError("decoded radiance is not finite after the transfer: the coefficients are damaged")
    rad = slf.radiance.copy()
    rad[slf.mask] = H
    slf.radiance = rad
    return slf


def projected_noise(P: np.ndarray, var_sum: np.ndarray) -> np.ndarray:
    """(r,) noise energy that rows P (r, D) of a basis hold over HRDFs whose per-value noise
    variances sum to ``var_sum`` (D,): sum_d P[j, d]^2 var_sum[d] (independent values)."""
    return (np.asarray(P, np.float64) ** 2) @ np.asarray(var_sum, np.float64)


def wiener_gain(signal2: np.ndarray, noise2: np.ndarray) -> np.ndarray:
    """max(0, 1 - noise2 / signal2): the empirical Wiener shrink of a coefficient (or component)
    of measured energy ``signal2`` holding noise of energy ``noise2`` (0 where signal2 is 0)."""
    s = np.asarray(signal2, np.float64)
    n = np.asarray(noise2, np.float64)
    return np.where(s > 0, np.maximum(1.0 - np.divide(n, s, out=np.ones_like(s), where=s > 0), 0.0), 0.0)
