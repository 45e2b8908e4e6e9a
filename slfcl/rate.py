"""Rate control: encode with any codec at a file size (or, for EOB, an SNR) by searching the
codec's own rate knob, so codecs compare at equal bytes.

Each codec declares ``rate_knob = (parameter, lo, hi, scale, decreasing)`` (a class attribute,
or an instance attribute where the knob depends on the codec's settings): a parameter
whose value moves the file size monotonically (``decreasing``: larger values, smaller files),
searched on a ``"log"`` or ``"linear"`` scale within [lo, hi] (a codec may narrow that per input
with ``rate_bounds(slf)``). The baselines' knobs are continuous by design (CPCA: mean components per
cluster with greedy allocation; SH: fractional order; K-SVD: OMP tolerance; CPCA and K-SVD with
their "rd" defaults: ``bits``, the budget in bits per value their dictionary, its precision and the
codes are planned for), so the size moves in small steps; where a step is still larger than the
tolerance, the search ends on the two values that bracket the target and returns the nearer.

A target out of reach (beyond what the knob's range can make, or inside a step of the size) gives
a RuntimeWarning, or with ``strict=True`` a ValueError, that names why: the smallest (largest)
file the codec makes, or the two sizes the target falls between.

A codec may offer a second knob, ``rate_knob2(slf)`` (same tuple), searched with ``fill=True``
from the largest file under the budget when the first knob found none within the tolerance (EOB:
its noise support's kappa, so the support's ceiling moves with the budget). Not by default: what
the second knob adds is fidelity to the noisy input, not to the scene (EOB on builtin:spheres at
20:1, SNR against a 512-spp capture: the plane 31.3 dB in its capped file of -37 %, 23.9 dB filled;
``tools/bench_images.py``), so a budget is a cap, met or under; and ``rate_trials(slf, device)``, a
context manager whose ``encode(codec)`` makes the trials' files reusing what they share.

A codec whose encodes make a choice of their own may offer ``rate_pin`` (None, or a function
of a trial's codec after its encode giving the codec with that choice fixed): at the first trial
within :data:`PIN_WITHIN` of the budget the search goes on with that trial's choice pinned (EOB: the
cluster count its walk chose there), so each later trial codes one choice instead of trying them
all, and the size no longer jumps where the choice would change.

The search: start at the codec's own value, extrapolate (secant on log size; from one trial on a
linear knob, the bytes taken as proportional to the knob above its range's bottom) until the target
is bracketed, then Illinois regula falsi (a bisection that converges superlinearly) until the size
is within ``rel_tol``. The size is that of the whole file (``len(encode(slf))``). Every trial
is recorded: knob value, bytes, relative error, seconds (and SNR for :func:`encode_to_snr`).
"""
from __future__ import annotations

import math
import time
import warnings

import numpy as np

from . import metrics
from .codecs import decode, get_codec
from .layout import as_slf, check_number


# slfcl.rate pins a codec's own choices (``rate_pin``) at the first trial within this share of the
# budget: EOB's cluster walk codes three to five counts a trial and moves the size where it changes
# its count (a sphere's search at 50:1: +31 %, +14 %, +40 %, -28 % as the tolerance fell).
PIN_WITHIN = 0.35


def rate_knob(codec, slf=None) -> tuple:
    """(parameter, lo, hi, scale, decreasing) of ``codec``, bounds narrowed for ``slf``."""
    knob = getattr(codec, "rate_knob", None)
    if knob is None:
        raise ValueError(f"codec {getattr(codec, 'codec_id', codec)!r} declares no rate_knob")
    name, lo, hi, scale, decreasing = knob
    if slf is not None and hasattr(codec, "rate_bounds"):
        lo, hi = codec.rate_bounds(slf)
    if scale not in ("log", "linear") or not lo < hi or (scale == "log" and lo <= 0):
        raise ValueError(f"invalid rate knob {knob!r} of codec {codec.codec_id!r}")
    return name, float(lo), float(hi), scale, bool(decreasing)


class _Plain:
    """Trials of a codec that offers no ``rate_trials``: each a plain encode."""

    def __init__(self, slf, device):
        self.slf, self.device = slf, device

    def encode(self, codec) -> bytes:
        return codec.encode(self.slf, device=self.device, progress=False)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return None


def _trials(codec, slf, device):
    """The codec's own trial runner (``codec.rate_trials(slf, device)``: a context manager whose
    ``encode(codec)`` gives the bytes of ``codec.encode(slf)`` for a codec of the same settings
    but its rate knobs, reusing what the trials share), or plain encodes."""
    own = getattr(codec, "rate_trials", None)
    return own(slf, device) if own is not None else _Plain(slf, device)


def _search(codec, slf, measure, accept, max_trials, runner, trials, knob=None, known=None, log_size=False,
            until=None, tag=None):
    """Find a knob value v with accept(g(v)), g = measure(data) increasing with the file size.

    Appends to ``trials``; -> {s: (g, data, codec, trial index)}. ``measure(data, codec)`` returns
    (g, extra fields); ``knob`` (default: the codec's rate knob) is the parameter searched;
    ``known``: the (g, data, codec, trial index) of ``codec`` itself, a trial already made;
    ``log_size``: g is log(bytes / target), so a linear knob's first step can take the bytes as
    proportional to the knob's distance from the bottom of its range (bits per value); ``until``:
    also stop at a g it accepts; ``tag``: fields added to every trial's record."""
    name, lo, hi, scale, decreasing = rate_knob(codec, slf) if knob is None else knob
    others = [k for k in _knob_names(codec) if k != name]
    fwd = (lambda v: math.log(v)) if scale == "log" else (lambda v: v)
    inv = (lambda t: math.exp(t)) if scale == "log" else (lambda t: t)
    sgn = -1.0 if decreasing else 1.0           # in s = sgn * t the size rises with s
    s_lo, s_hi = sorted((sgn * fwd(lo), sgn * fwd(hi)))
    results, start = {}, len(trials)

    def run(s):
        s = min(max(s, s_lo), s_hi)
        if s in results:
            return s, results[s][0]
        v = inv(sgn * s)
        cfg = codec.get_config()
        cfg[name] = v
        c = get_codec(cfg)
        t0 = time.perf_counter()
        data = runner.encode(c)
        sec = time.perf_counter() - t0
        g, extra = measure(data, c)
        trials.append({name: v, **{k: cfg[k] for k in others}, **(tag or {}), "bytes": len(data), "seconds": sec,
                       **extra})
        results[s] = (g, data, c, len(trials) - 1)
        return s, g

    s0 = sgn * fwd(min(max(float(getattr(codec, name)), lo), hi)) if getattr(codec, name) else (s_lo + s_hi) / 2
    a = b = None                                 # bracket: g(a) < 0 < g(b)
    if known is not None:
        results[s0] = known
    s, g = run(s0)                               # (a known start is not encoded again)
    prev, flat = None, 0
    while len(trials) - start < max_trials and not accept(g) and not (until is not None and until(g)):
        if g < 0:
            a = (s, g) if a is None or s > a[0] else a
        else:
            b = (s, g) if b is None or s < b[0] else b
        if a is not None and b is not None:
            if b[0] - a[0] <= 1e-9 * max(1.0, abs(a[0]), abs(b[0])):
                break                            # a step of the size function: nothing in between
            # Illinois: halve the weight of an end that stays put twice in a row.
            ga, gb = a[1], b[1]
            if prev == "a":
                gb *= 0.5
            elif prev == "b":
                ga *= 0.5
            s_new = a[0] - ga * (b[0] - a[0]) / (gb - ga)
            width = b[0] - a[0]
            s_new = min(max(s_new, a[0] + 0.02 * width), b[0] - 0.02 * width)
            s2, g2 = run(s_new)
            if s2 in (a[0], b[0]):
                break
            # A step of the size function wider than the tolerance: the bytes stop changing.
            flat = flat + 1 if trials[-1]["bytes"] in (trials[results[a[0]][3]]["bytes"], trials[results[b[0]][3]]["bytes"]) else 0
            if flat >= 4:
                break
            prev = "a" if g2 < 0 else "b"
            s, g = s2, g2
            continue
        # Not bracketed yet: extrapolate from the last two trials (secant), else a first guess.
        pts = sorted((k, v[0]) for k, v in results.items())
        edge = s_hi if g < 0 else s_lo
        if s == edge:
            break                                # the target lies beyond the knob's range
        if len(pts) == 1 and scale == "linear" and log_size and s - s_lo > 1e-9 * max(1.0, abs(s)):
            # Bytes ~ (s - s_lo). The generic step below takes a linear knob from a file too large
            # to the bottom of its range (bits 0: K-SVD's 1 248-byte file), and regula falsi then
            # crawls back from that far end (6-9 trials at 30-100:1 in slfcl report).
            s, g = run(s_lo + (s - s_lo) * math.exp(-g))
            continue
        if len(pts) >= 2:
            (k1, g1), (k2, g2_) = (pts[-2:] if g < 0 else pts[:2])
            slope = (g2_ - g1) / (k2 - k1) if k2 != k1 and g2_ != g1 else 0.0
        else:
            slope = 0.0
        if slope <= 0:
            slope = 1.0 if scale == "log" else max(abs(g) / max(abs(s), 1e-3), 1e-3)
        step = -g / slope
        span = 4.0 * (abs(s) + 1.0) if scale == "linear" else 3.0
        s, g = run(s + max(-span, min(span, step)) * 1.25)
    return results


def _knob_names(codec) -> list:
    second = codec.rate_knob2() if hasattr(codec, "rate_knob2") else None
    return [rate_knob(codec)[0]] + ([second[0]] if second else [])


def _best(trials, results, key):
    _, data, c, _ = min(results, key=lambda r: key(trials[r[3]]))
    return data, c


DOMINANT = True    # the file with fewer bytes and less error than the nearest wins (_dominant)


def _dominant(trials, results, data, c, least_bytes=0):
    """(data, codec) of the trial with the least error among those no larger than ``data`` whose
    codec measures its error (``rate_distortion``), where it is less than ``data``'s: where the
    sizes are not monotone in the knob (EOB: at some tolerances fewer exemplars survive), a file with
    fewer bytes and less error than the one nearest the budget is better on both counts. Only
    trials pinned as ``data``'s was (the same choices made, :meth:`rate_pin`) compete, so the codec
    returned stays one that codes its choice, not one that makes it again; none under
    ``least_bytes``."""
    chosen = next((t for _, d, _, t in results if d is data), None)
    err = None if chosen is None else trials[chosen].get("distortion")
    if err is None:
        return data, c
    pin = trials[chosen].get("pinned")
    better = [r for r in results if trials[r[3]].get("distortion") is not None and trials[r[3]].get("pinned") == pin
              and least_bytes <= trials[r[3]]["bytes"] <= len(data) and trials[r[3]]["distortion"] < err]
    if not better:
        return data, c
    _, d, c2, _ = min(better, key=lambda r: (trials[r[3]]["distortion"], trials[r[3]]["bytes"]))
    return d, c2


def _miss(codec, trials, target, rel_tol, knobs):
    """Why no trial landed within the tolerance, in words."""
    def at(t):
        return ", ".join(f"{k} = {t[k]:.6g}" for k in knobs if k in t)
    small = min(trials, key=lambda t: t["bytes"])
    large = max(trials, key=lambda t: t["bytes"])
    below = [t for t in trials if t["bytes"] < target]
    above = [t for t in trials if t["bytes"] > target]
    if not below:
        return (f"the smallest file it makes is {small['bytes']} bytes ({at(small)}, "
                f"the end of its range or of the search)")
    if not above:
        return (f"the largest file it makes is {large['bytes']} bytes ({at(large)}, "
                f"the end of its range or of the search)")
    lo = max(below, key=lambda t: t["bytes"])
    hi = min(above, key=lambda t: t["bytes"])
    return (f"its sizes jump from {lo['bytes']} to {hi['bytes']} bytes between {at(lo)} and "
            f"{at(hi)} (no value in between came within {100 * rel_tol:g} % in {len(trials)} trials)")


def encode_to_size(codec, slf, target_bytes, rel_tol=0.02, max_trials=16, device=None, strict=False, fill=False):
    """Encode ``slf`` with ``codec``'s rate knob tuned so the file is within ``rel_tol`` of
    ``target_bytes``. -> (bytes, codec used, trials). If no knob value lands within the tolerance
    (target beyond the knob's range, or a step of the size larger than the tolerance), the nearest
    trial under the target is returned (the nearest over it if none is) and a RuntimeWarning says
    why (the smallest or largest file the codec makes, or the sizes the target falls between);
    with ``strict`` a ValueError does. ``fill``: search the codec's second knob too (see the
    module) where the first finds no file within the tolerance. A budget is a cap: where a trial
    no larger than the file found has less error by the codec's own measure (``rate_distortion``,
    EOB's), that trial's file is returned (:func:`_dominant`; with ``strict`` or ``fill`` only one
    within the tolerance)."""
    slf = as_slf(slf)
    check_number("target_bytes", target_bytes, 1)
    check_number("rel_tol", rel_tol, 0.0, 1.0, lo_open=True)
    check_number("max_trials", max_trials, 1, integer=True)

    def measure(data, c):
        r = len(data) / target_bytes - 1.0
        extra = {"rel_error": r}
        if hasattr(c, "rate_distortion"):
            extra["distortion"] = c.rate_distortion()
        return math.log(len(data) / target_bytes), extra

    accept = lambda g: abs(math.expm1(g)) <= rel_tol    # noqa: E731
    near = lambda g: abs(math.expm1(g)) <= PIN_WITHIN   # noqa: E731
    trials = []
    with _trials(codec, slf, device) as runner:
        pins = getattr(codec, "rate_pin", None) is not None
        results = list(_search(codec, slf, measure, accept, max_trials, runner, trials, log_size=True,
                               until=near if pins else None).values())
        close = [r for r in results if near(r[0]) and not accept(r[0])]
        if pins and close and not any(accept(r[0]) for r in results) and len(trials) < max_trials:
            # A trial near the budget: the rest of the search codes its choice (EOB: its cluster count).
            g, _, c, _ = min(close, key=lambda r: abs(r[0]))
            pinned = c.rate_pin()
            if pinned is not None:
                tag = {k: v for k, v in pinned.get_config().items() if v != c.get_config()[k]}
                results += _search(pinned, slf, measure, accept, max_trials - len(trials), runner, trials,
                                   log_size=True, tag={"pinned": tag}).values()
        second = codec.rate_knob2(slf) if fill and hasattr(codec, "rate_knob2") else None
        below = [r for r in results if trials[r[3]]["bytes"] < target_bytes]
        if second is not None and below and not any(accept(math.log(t["bytes"] / target_bytes)) for t in trials):
            # No file within the tolerance: every file under the budget (the first knob's
            # ceiling), or the budget inside a jump of its sizes (EOB: a count or a bases' step
            # changed). The largest file under the budget is what the second stage starts from
            # (EOB: its noise support's kappa lowered, fewer positions left out, a larger file).
            top = max(below, key=lambda r: trials[r[3]]["bytes"])
            more = _search(top[2], slf, measure, accept, max_trials, runner, trials, second, top, log_size=True).values()
            results += [r for r in more if r is not top]
    # Within the tolerance: the nearest. Else a budget is a cap: the nearest file under it (one
    # over it would compare unfairly), or the nearest over it when every file is.
    under = any(t["rel_error"] < 0 for t in trials)
    data, c = _best(trials, results, lambda t: (under and t["rel_error"] > rel_tol, abs(t["rel_error"])))
    err = len(data) / target_bytes - 1.0
    nearest = len(data)
    if DOMINANT:
        # A budget is a cap; asked to fill it, or to land within the tolerance, no smaller file.
        data, c = _dominant(trials, results, data, c, (1 - rel_tol) * target_bytes if fill or strict else 0)
    if abs(err) > rel_tol:
        why = _miss(c, trials, target_bytes, rel_tol, _knob_names(codec))
        msg = (f"{c.codec_id}: no file within {100 * rel_tol:g} % of {target_bytes} bytes: {why}; the nearest "
               f"has {nearest} ({100 * err:+.1f} %) after {len(trials)} trials")
        if len(data) != nearest:
            msg += f"; returned: {len(data)} bytes, which has less error"
        if strict:
            raise ValueError(msg)
        warnings.warn(msg, RuntimeWarning, stacklevel=2)
    return data, c, trials


def encode_to_snr(codec, slf, target_snr_db, tol_db=0.1, max_trials=16, device=None):
    """Encode ``slf`` with the smallest file found whose SNR (dB, over the valid texels, see
    :mod:`slfcl.metrics`) is >= ``target_snr_db``, stopping once within ``tol_db`` above it.
    -> (bytes, codec used, trials). Meant for EOB (its tolerance); works for any codec with a
    rate knob. If the target is out of reach, the highest SNR found is returned with a warning."""
    slf = as_slf(slf)
    check_number("target_snr_db", target_snr_db)
    check_number("tol_db", tol_db, 0.0, lo_open=True)
    ref = slf.radiance[slf.mask]

    def measure(data, c):
        snr = metrics.snr_db(ref, decode(data, device=device).radiance[slf.mask])
        g = snr - target_snr_db if np.isfinite(snr) else 1e3
        return g, {"snr_db": snr}

    trials = []
    with _trials(codec, slf, device) as runner:
        results = list(_search(codec, slf, measure, lambda g: 0.0 <= g <= tol_db, max_trials, runner, trials).values())
    ok = [t for t in trials if t["snr_db"] >= target_snr_db]
    if ok:
        data, c = _best(trials, results, lambda t: (t["snr_db"] < target_snr_db, t["bytes"]))
    else:
        data, c = _best(trials, results, lambda t: -t["snr_db"])
        warnings.warn(f"{codec.codec_id}: SNR {target_snr_db} dB not reached; best "
                      f"{max(t['snr_db'] for t in trials):.2f} dB after {len(trials)} trials", RuntimeWarning, stacklevel=2)
    return data, c, trials
