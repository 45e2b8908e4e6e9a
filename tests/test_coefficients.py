"""EOB's position-major coefficient layout (coef_map, coef_delta, coef_dz; slfcl.eob.format.pack_coefficients):
exact round trips, files that decode as the texel-major layout did, damage refused, the older
layout still read, and the streaming encoder writing the same sections."""
from pathlib import Path

import numpy as np
import pytest

import slfcl
from slfcl import container
from slfcl.chunked import write_chunked
from slfcl.eob import encode_chunked
from slfcl.eob import format as fmt
from slfcl.eob import quant, rd
from slfcl.layout import section
from slfcl.synthetic import glossy_slf

FIXTURES = Path(__file__).resolve().parent / "fixtures" / "coef_zz"
SMALL = dict(n_clusters=3, n_exemplars=3, train_sparsity=4, max_iter=2)


def _random_codes(rng, nv, mm, nc, smooth):
    count = rng.integers(0, mm + 1, nv)
    count[rng.random(nv) < 0.2] = 0
    idx = [np.sort(rng.choice(mm, k, replace=False)) for k in count]
    idx = np.concatenate(idx).astype(np.uint16) if count.sum() else np.zeros(0, np.uint16)
    exemplar = rng.integers(0, 4, nv).astype(np.uint16)
    total = int(count.sum())
    if smooth:      # neighbours alike: the run deltas are small
        q = (1000 + np.cumsum(rng.integers(-2, 3, (total, nc)), axis=0)).astype(np.int16)
    else:           # the whole int16 range, extremes included
        q = rng.integers(-32768, 32768, (total, nc)).astype(np.int16)
        q[rng.random(total) < 0.1] = -32768
        q[rng.random(total) < 0.1] = 32767
    return count, idx, exemplar, q


@pytest.mark.parametrize("nv,mm,nc", [(1, 1, 1), (13, 7, 3), (97, 31, 3), (211, 61, 1), (0, 5, 3), (8, 3, 3)])
def test_pack_round_trips_exactly(rng, nv, mm, nc):
    for smooth in (False, True):
        count, idx, exemplar, q = _random_codes(rng, nv, mm, nc, smooth)
        bitmap, flags, dz = fmt.pack_coefficients(idx, q, count, exemplar, mm)
        assert bitmap.shape == (mm, (nv + 7) // 8) and flags.shape == (nc, mm) and dz.shape == (nc, count.sum())
        pos, texel = fmt.map_positions(bitmap, exemplar)
        back_idx, back_q = fmt.unpack_values(pos, texel, flags, dz, exemplar)
        back_count = np.bincount(texel, minlength=nv)
        assert np.array_equal(back_count, count) and np.array_equal(back_idx, idx) and np.array_equal(back_q, q)
        assert back_idx.dtype == np.uint16 and back_q.dtype == np.int16


def test_deltas_are_chosen_per_stream_and_wrap(rng):
    # Position 0 smooth along the stream, position 1 white noise: deltas for 0 only.
    n = 997
    q = np.stack([np.cumsum(rng.integers(-1, 2, n)) + 3000, rng.integers(-3000, 3000, n)]).astype(np.int16)
    seg = np.repeat([0, 1], n)
    new_run = np.zeros(2 * n, bool)
    new_run[[0, n]] = True
    flags, z = fmt.choose_deltas(q.reshape(1, -1), new_run, seg, 2)
    assert flags.tolist() == [[1, 0]]
    assert np.array_equal(z[0, n:], fmt.zigzag(q[1]))
    # int16 wrap-around: every difference of two extremes comes back.
    x = np.array([[-32768, 32767, -32768, 0, 32767, 32767, -1]], np.int16)
    runs = np.array([True, False, False, False, True, False, False])
    assert np.array_equal(fmt.undelta_runs(fmt.delta_runs(x, runs), runs), x)


def _old_layout(data):
    """The same codes in the texel-major layout (coef_idx + coef_zz) slfcl wrote before."""
    header, sec = container.unpack(data)
    t = slfcl.EOBCodec.read_codes(header, sec)
    nc = sec["coef_dz"].shape[0]
    _, q = fmt.read_coefficients(sec, sec["count"], sec["exemplar"], sec["coef_map"].shape[0], nc, section,
                                slfcl.FormatError)
    old = {k: v for k, v in sec.items() if k not in ("coef_map", "coef_delta", "coef_dz")}
    old.update(coef_idx=t["idx"], coef_zz=np.ascontiguousarray(fmt.zigzag(q).T))
    return container.pack(header, old)


def _scenes(rng):
    out = []
    for seed in (1, 2):
        g = glossy_slf(rows=16, cols=15, m1=8, m2=8, seed=seed, invalid_fraction=0.1, black_fraction=0.1)
        noisy = np.maximum(g.radiance * (1 + 0.3 * rng.standard_normal(g.radiance.shape)), 0).astype(np.float32)
        out += [g, slfcl.SurfaceLightField(noisy, mask=g.mask)]
    return out


def test_files_decode_as_the_texel_major_layout_and_are_smaller(runtime, rng):
    for slf in _scenes(rng):
        for tol in (0.003, 0.02, 0.1):
            data = slfcl.EOBCodec(**SMALL, tolerance=tol).encode(slf, device=runtime, progress=False)
            old = _old_layout(data)
            new_back = slfcl.decode(data, device=runtime).radiance
            assert np.array_equal(new_back, slfcl.decode(old, device=runtime).radiance)
            # The coefficient sections only (the rest is shared): never larger than texel-major.
            sizes = {s["name"]: s["stored_bytes"] for f in (data, old) for s in container.describe(f)["sections"]}
            new_b = sizes["coef_map"] + sizes["coef_delta"] + sizes["coef_dz"]
            assert new_b <= sizes["coef_idx"] + sizes["coef_zz"], (tol, sizes)
            assert len(data) < len(old)


def _damaged(sec):
    nv = sec["count"].size
    live = int(np.flatnonzero(sec["count"])[0])
    rank = fmt.exemplar_rank(sec["exemplar"])[live]
    j = int(np.flatnonzero((sec["coef_map"][:, rank >> 3] >> (7 - (rank & 7))) & 1)[0])   # a position it keeps
    flip = sec["coef_map"].copy()
    flip[j, rank >> 3] ^= np.uint8(128 >> (rank & 7))           # texel `live` loses a coefficient
    assert nv % 8, "the padding cases need a texel count that is not a multiple of 8"
    pads = []
    for b in range(8 - nv % 8):                                 # every bit past the last texel, in turn
        pad = sec["coef_map"].copy()
        pad[(3 * b) % pad.shape[0], -1] |= np.uint8(1 << b)
        pads.append(({"coef_map": pad}, "past the"))
    two = sec["coef_delta"].copy()
    two[0, 0] = 2
    return pads + [({"coef_map": flip}, f"coef_map.*valid texel {live}"),
            ({"coef_map": sec["coef_map"][:-1]}, "coef_map"), ({"coef_map": sec["coef_map"].astype(np.uint16)}, "coef_map"),
            ({"coef_delta": two}, "coef_delta"), ({"coef_delta": sec["coef_delta"][:, :-1]}, "coef_delta"),
            ({"coef_dz": sec["coef_dz"][:, :-1]}, "coef_dz"), ({"coef_dz": sec["coef_dz"].astype(np.int16)}, "coef_dz"),
            ({"coef_idx": np.zeros(sec["count"].sum(), np.uint16)}, "one coefficient layout"),
            ({"coef_map": None}, "without 'coef_map'"), ({"coef_delta": None}, "coef_delta.* missing"),
            ({"coef_dz": None}, "coef_dz.* missing")]


def test_damaged_sections_are_refused_by_the_decoder_and_the_renderer(runtime):
    from slfcl.render import Renderer
    slf = glossy_slf(rows=5, cols=7, m1=6, m2=5, seed=3, black_fraction=0.1)       # 35 texels
    header, sec = container.unpack(slfcl.EOBCodec(**SMALL).encode(slf, device=runtime, progress=False))
    for change, what in _damaged(sec):
        bad = {k: v for k, v in {**sec, **change}.items() if v is not None}
        data = container.pack(header, bad)
        with pytest.raises(slfcl.FormatError, match=what):
            slfcl.decode(data, device=runtime)
        with pytest.raises(slfcl.FormatError, match=what):
            Renderer({"o": data}, device=runtime)


@pytest.mark.parametrize("name", ["eob0_slf0", "eob0_slf1"])
def test_texel_major_files_still_decode(runtime, name):
    """Files of the texel-major quantised layout (written by slfcl before the position-major one)."""
    data = container.load(FIXTURES / f"{name}.slfc")
    _, sec = container.unpack(data)
    assert "coef_zz" in sec and "coef_idx" in sec and "coef_map" not in sec
    back = slfcl.decode(data, device=runtime).radiance
    expect = np.load(FIXTURES / f"{name}.npy")
    assert back.shape == expect.shape
    assert np.linalg.norm(back.astype(np.float64) - expect) <= 1e-5 * max(np.linalg.norm(expect), 1e-30)


def test_streaming_writes_the_sections_of_its_own_codes(runtime, rng, tmp_path, monkeypatch):
    from slfcl.eob import encoder
    for k, slf in enumerate(_scenes(rng)[:2]):
        path = write_chunked(tmp_path / f"s{k}.slfd", slf)
        codec = slfcl.EOBCodec(**SMALL, tolerance=0.02)
        files = [encode_chunked(path, codec, chunk_texels=ch, progress=False) for ch in (29, 97, 1000)]
        assert files[0] == files[1] == files[2]           # the chunking changes nothing
        # Packed piece by piece from the chunks' spills (a large object) or at once: the same bytes.
        with monkeypatch.context() as m:
            m.setattr(encoder, "IN_MEMORY_VALUES", 0)
            assert encode_chunked(path, codec, chunk_texels=97, progress=False) == files[0]
        header, sec = container.unpack(files[0])
        t = slfcl.EOBCodec.read_codes(header, sec)
        _, q = fmt.read_coefficients(sec, sec["count"], sec["exemplar"], 64, 3, section, slfcl.FormatError)
        bitmap, flags, dz = fmt.pack_coefficients(t["idx"], q, sec["count"], sec["exemplar"], 64)
        assert np.array_equal(bitmap, sec["coef_map"]) and np.array_equal(flags, sec["coef_delta"])
        assert np.array_equal(dz, sec["coef_dz"])
        assert flags.any() or k == 1


def test_unused_basis_columns_are_stored_as_zeros_and_never_read(runtime, rng):
    slf = _scenes(rng)[0]
    data = slfcl.EOBCodec(**SMALL, tolerance=0.05).encode(slf, device=runtime, progress=False)
    header, sec = container.unpack(data)
    t = slfcl.EOBCodec.read_codes(header, sec)
    m2 = t["V"].shape[1]
    r, c = np.divmod(t["idx"].astype(np.int64), m2)
    owner = np.repeat(t["exemplar"], np.diff(t["offset"]))
    E = sec["U"].shape[0]
    for name, col in (("U", r), ("V", c)):
        used = np.zeros((E + 1, sec[name].shape[2]), bool)
        used[owner, col] = True
        used = used[:E]
        assert (~used).any() and used.any()
        assert np.all(sec[name][np.broadcast_to(~used[:, None, :], sec[name].shape)] == 0)
        # Any content there decodes the same: the decoder never reads an unused column.
        junk = dict(sec)
        junk[name] = np.where(used[:, None, :], sec[name], rng.integers(0, 3000, sec[name].shape)).astype(np.uint16)
        assert np.array_equal(slfcl.decode(container.pack(header, junk), device=runtime).radiance,
                              slfcl.decode(data, device=runtime).radiance)


def test_fuzzed_files_of_both_layouts_decode_or_are_refused(runtime, rng):
    """Mutated files of the position-major layout and the texel-major fixtures (tools/fuzz_container.py,
    content mutations included): the original decode or FormatError, never another exception."""
    import sys
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tools"))
    import fuzz_container as fuzzmod
    files = [slfcl.EOBCodec(**SMALL).encode(s, device=runtime, progress=False) for s in fuzzmod.codec_slfs(1)]
    assert all("coef_map" in container.unpack(f)[1] for f in files)
    files += [container.load(f) for f in sorted(FIXTURES.glob("*.slfc"))]
    r = fuzzmod.fuzz(files, cases=600, seed=int(rng.integers(1 << 31)), time_limit_per_case=1.0, decode=True)
    assert r["crashes"] == 0 and r["hangs"] == 0, r["failures"]
    assert r["decode_rejected"] > 200 and r["decode_identical"] + r["decode_forged"] > 0
