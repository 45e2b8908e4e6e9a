"""The transfer EOB codes in (slfcl.transfer): y = (H + e)^g - e^g, taken back by the decoder and
the renderer."""
import warnings

import numpy as np
import pytest

import slfcl
from slfcl import metrics, transfer
from slfcl.container import FormatError
from slfcl.synthetic import glossy_slf


@pytest.mark.parametrize("g", [1.0, 0.5, 1 / 3, 0.1])
def test_forward_inverse_round_trip_and_slope(rng, g):
    H = np.concatenate([[0.0, 1e-6], 10.0 ** rng.uniform(-6, 7, 997)])
    e = transfer.offset_for(H)
    y = transfer.forward(H, g, e)
    assert y[0] == 0 and np.all(np.diff(y[np.argsort(H)]) >= 0)          # 0 -> 0, increasing
    assert np.allclose(transfer.inverse(y, g, e), H, rtol=1e-9, atol=1e-12 * e)
    assert np.all(transfer.inverse(-np.abs(y) - 1, g, e) == 0)             # below 0: black
    # The variance's first-order transfer is the slope squared (finite difference).
    var = np.full(H.size, 1e-3)
    h = 1e-6 * (H + e)
    slope = (transfer.forward(H + h, g, e) - transfer.forward(H, g, e)) / h
    assert np.allclose(transfer.variance(var, H, g, e), var * slope ** 2, rtol=1e-4)


def test_bad_gamma_is_refused():
    # 2**70 and 10**400: Python ints no ufunc takes and no float holds
    for g in (0.0, 0.05, 1.5, float("nan"), float("inf"), "0.5", True, 2 ** 70, 10 ** 400):
        with pytest.raises(ValueError, match="gamma"):
            slfcl.EOBCodec(gamma=g)
    assert transfer.from_header({}, FormatError) == (1.0, 0.0)
    with pytest.raises(FormatError, match="offset"):
        transfer.from_header({"transfer": {"gamma": 0.5, "offset": 0.0}}, FormatError)
    # A forged header (found by tools/fuzz_container.py: gamma 2**70 escaped as TypeError).
    for name in ("gamma", "offset"):
        for v in (2 ** 70 if name == "gamma" else 2 ** 120, -(2 ** 70), 10 ** 400, float("nan"), float("inf"),
                  None, "1", [0.5], True):
            t = {"gamma": 0.5, "offset": 0.1, name: v}
            with pytest.raises(FormatError, match=name):
                transfer.from_header({"transfer": t}, FormatError)


def test_a_scaled_light_field_codes_the_same(runtime):
    """The offset follows the object's mean: k * SLF decodes to k * (the SLF's decode)."""
    slf = glossy_slf(9, 11, 6, 7, seed=3, black_fraction=0.1)
    codec = slfcl.EOBCodec(n_clusters=2, n_exemplars=2, train_sparsity=5, max_iter=3, tolerance=0.02)
    data = codec.encode(slf, device=runtime, progress=False)
    snr = metrics.snr_db(slf.radiance, slfcl.decode(data, device=runtime).radiance)
    for k in (1e-5, 1e5):
        big = slf.with_radiance((slf.radiance.astype(np.float64) * k).astype(np.float32))
        other = codec.encode(big, device=runtime, progress=False)
        b = slfcl.decode(other, device=runtime).radiance / k
        # The same error and size up to the quantiser's discrete steps (2^(1/8)).
        assert abs(metrics.snr_db(slf.radiance, b) - snr) < 0.5, (k, metrics.snr_db(slf.radiance, b), snr)
        assert abs(len(other) / len(data) - 1) < 0.05, (k, len(other), len(data))


def test_the_transfer_puts_error_where_a_tone_map_shows_it(runtime):
    """At equal bytes, coding y = sqrt-like values gives the tone-mapped image less error than
    coding radiance (HDR data: a few bright lobes over a dim surround)."""
    from slfcl.rate import encode_to_size
    slf = glossy_slf(16, 16, 8, 8, seed=5, highlight=40.0, black_fraction=0.0)
    ref = metrics.tonemap(slf.radiance[slf.mask])
    out = {}
    for g in (1.0, 0.5):
        codec = slfcl.EOBCodec(n_clusters=2, n_exemplars=3, train_sparsity=6, max_iter=3, gamma=g)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)     # sizes jump; compared below
            data, _, _ = encode_to_size(codec, slf, slf.nbytes // 40, device=runtime)
        back = slfcl.decode(data, device=runtime).radiance[slf.mask]
        out[g] = (len(data), metrics.psnr_db(ref, metrics.tonemap(back)))
    assert out[0.5][0] <= 1.02 * out[1.0][0], out                 # no more bytes (measured 4776 vs 5120)
    assert out[0.5][1] > out[1.0][1] + 1.0, out                    # measured +2.0 dB
