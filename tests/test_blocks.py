"""EOB over blocks of texels (slfcl.eob.blocks): the layout, the spatial transform and its kernel
against their float64 twins on awkward sizes, and the files such codecs make."""
import numpy as np
import pytest

import slfcl
from slfcl import container, kernels, metrics, rate, reference, transfer
from slfcl.container import FormatError
from slfcl.eob import EOBCodec, blocks, encode_chunked
from slfcl.report.measure import renderer_for
from slfcl.render import Renderer
from slfcl.synthetic import glossy_slf


def _atlas(rng, rows, cols, invalid):
    """A shuffled list of the valid texels of a rows x cols atlas with a random share masked."""
    rc = np.stack(np.divmod(np.arange(rows * cols), cols), axis=1)
    keep = rng.random(len(rc)) >= invalid
    return rng.permutation(rc[keep])


@pytest.mark.parametrize("rows,cols,b,invalid", [(7, 11, 1, 0.1), (7, 11, 2, 0.0), (13, 5, 2, 0.2), (13, 5, 3, 0.1),
                                                 (1, 17, 2, 0.0), (31, 29, 3, 0.3)])
def test_layout_groups_exactly_the_full_aligned_squares(rows, cols, b, invalid):
    rng = np.random.default_rng(rows * cols + b)
    tex = _atlas(rng, rows, cols, invalid)
    members, alone = blocks.layout(tex, (rows, cols), b)
    # Every valid texel in exactly one place.
    seen = np.concatenate([members.ravel(), alone])
    assert np.array_equal(np.sort(seen), np.arange(len(tex)))
    assert np.all(np.diff(alone) > 0)
    valid = {tuple(t) for t in tex}
    # Brute force over the grid: a square is a block iff all its texels are valid.
    expect = []
    for i in range(0, rows, b):
        for j in range(0, cols, b):
            sq = [(i + a, j + c) for a in range(b) for c in range(b)]
            if all(s in valid for s in sq) and b > 1:
                expect.append(sq)
    assert len(members) == len(expect)
    for k, sq in enumerate(expect):                # raster order, texel p = (row mod b) b + col mod b
        assert [tuple(tex[m]) for m in members[k]] == sq


@pytest.mark.parametrize("b", [1, 2, 3])
def test_transform_is_orthonormal_and_inverts(b):
    rng = np.random.default_rng(b)
    tex = _atlas(rng, 11, 13, 0.15)
    members, alone = blocks.layout(tex, (11, 13), b)
    Y = rng.gamma(0.5, 2.0, (len(tex), 5, 3, 3)) * np.exp(rng.normal(0, 3, (len(tex), 1, 1, 1)))
    P = blocks.spatial_basis(Y.reshape(len(Y), -1), members)
    assert np.allclose(P.T @ P, np.eye(b * b), atol=1e-12)
    assert np.all(P.sum(axis=0) >= 0)
    Z = blocks.forward(Y, members, alone, P)
    assert np.isclose(np.sum(Z ** 2), np.sum(Y ** 2), rtol=1e-12)      # Parseval
    assert np.allclose(blocks.inverse(Z, members, alone, P), Y, rtol=1e-12, atol=1e-12 * np.abs(Y).max())
    if len(members) > 1:
        # The KLT orders the bands by energy: band 0 holds the most.
        e = np.sum(Z[:len(members) * b * b].reshape(len(members), b * b, -1) ** 2, axis=(0, 2))
        assert np.all(np.diff(e) <= 1e-9 * e[0])


@pytest.mark.parametrize("b,d,n", [(2, 7 * 5 * 3, 13), (3, 1 * 3 * 1, 1), (2, 16 * 16 * 3, 5), (4, 9 * 7, 3)])
def test_unblock_kernel_matches_its_twin(b, d, n):
    rng = np.random.default_rng(b * 1000 + d)
    Z = rng.normal(size=(n * b * b, d)).astype(np.float32) * np.float32(1e5)
    P = np.linalg.qr(rng.normal(size=(b * b, b * b)))[0].astype(np.float32)
    got = kernels.unblock(Z, P)
    want = reference.unblock(Z, P)
    assert got.shape == want.shape and got.dtype == np.float32
    assert np.allclose(got, want, rtol=1e-5, atol=1e-5 * np.abs(want).max())


def test_device_inverse_matches_the_host_one():
    rng = np.random.default_rng(5)
    tex = _atlas(rng, 17, 19, 0.1)
    members, alone = blocks.layout(tex, (17, 19), 3)
    Z = rng.normal(size=(len(tex), 4, 6, 3))
    P = np.linalg.qr(rng.normal(size=(9, 9)))[0].astype(np.float32)
    got = blocks.unblock(Z, members, alone, P)
    assert np.allclose(got, blocks.inverse(Z, members, alone, P), rtol=1e-5, atol=1e-5)


def test_band_noise_is_the_transformed_variance():
    rng = np.random.default_rng(7)
    tex = _atlas(rng, 8, 8, 0.0)
    members, alone = blocks.layout(tex, (8, 8), 2)
    var = rng.uniform(0.1, 4.0, (len(tex), 2, 2, 1))
    P = np.linalg.qr(rng.normal(size=(4, 4)))[0]
    draws = np.stack([blocks.forward(rng.normal(size=var.shape) * np.sqrt(var), members, alone, P)
                      for _ in range(4000)])
    assert np.allclose(draws.var(axis=0), blocks.variance(var, members, alone, P), rtol=0.12)


def _object(rows=13, cols=11, m=8, invalid=0.1, seed=0):
    return glossy_slf(rows, cols, m, m, invalid_fraction=invalid, seed=seed)


@pytest.mark.parametrize("b,gamma", [(2, 1 / 3), (3, 1.0)])
def test_a_block_file_meets_its_tolerance_in_the_transfer_domain(b, gamma):
    slf = _object()
    tol = 0.03
    codec = EOBCodec(block=b, gamma=gamma, tolerance=tol, n_clusters=2, n_exemplars=2, max_iter=3)
    data = codec.encode(slf)
    header, sections = container.unpack(data)
    assert header["blocks"]["size"] == b and header["blocks"]["count"] == codec.stats_["blocks"] > 0
    back = slfcl.decode(data)
    assert back.radiance.shape == slf.radiance.shape and np.array_equal(back.mask, slf.mask)
    assert np.all(back.radiance[~slf.mask] == 0)
    m = slf.mask
    off = transfer.offset_for(np.array([slf.radiance[m].astype(np.float64).mean()])) if gamma < 1 else 0.0
    y = transfer.forward(slf.radiance[m], gamma, off)
    y_back = transfer.forward(back.radiance[m], gamma, off)
    # "rd": |y - y^| <= tol |y| over the object (float32 and the clamp at 0 add a little).
    assert np.linalg.norm(y - y_back) <= 1.02 * tol * np.linalg.norm(y)
    assert codec.encode(slf) == data                                       # deterministic


def test_blocks_code_a_smooth_object_in_fewer_bytes():
    slf = glossy_slf(24, 24, 8, 8, seed=3)
    size = {b: len(EOBCodec(block=b, gamma=1.0, tolerance=0.01, n_clusters=2, max_iter=3).encode(slf)) for b in (1, 2)}
    assert size[2] < size[1]


def test_a_byte_budget_is_met_with_blocks_and_its_file_is_a_plain_encode():
    slf = _object(16, 16)
    codec = EOBCodec(block=2, n_clusters=1, n_exemplars=2, max_iter=2)
    searched = 0
    for ratio in (12, 40):
        target = slf.nbytes // ratio
        data, used, trials = rate.encode_to_size(codec, slf, target)
        assert abs(len(data) / target - 1) <= 0.02
        assert used.block == 2 and used.encode(slf) == data
        searched += len(trials) > 1
    assert searched            # a search's trials (blocks.Trials) give a plain encode's bytes


def test_noise_reaches_the_bands():
    slf = _object(16, 16, invalid=0.0)
    rng = np.random.default_rng(1)
    var = (0.05 * slf.radiance + 1e-3) ** 2
    noisy = slf.with_radiance(np.maximum(slf.radiance + rng.normal(size=var.shape) * np.sqrt(var), 0).astype(np.float32))
    noisy.variance = var.astype(np.float32)
    on = EOBCodec(block=2, noise="variance", tolerance=0.005, n_clusters=1, max_iter=2)
    off = EOBCodec(block=2, noise="off", tolerance=0.005, n_clusters=1, max_iter=2)
    d_on, d_off = on.encode(noisy), off.encode(noisy)
    assert on.stats_["noise"] == "variance" and off.stats_["noise"] == "off"
    assert len(d_on) < len(d_off)      # the support leaves out what the bands hold less of than their noise
    clean = slf.radiance[slf.mask]
    assert metrics.snr_db(clean, slfcl.decode(d_on).radiance[slf.mask]) > metrics.snr_db(clean, noisy.radiance[slf.mask])


def test_settings_that_cannot_code_blocks_are_refused():
    for bad in ({"block": 0}, {"block": 9}, {"block": 2.0}, {"block": 2, "threshold": "relative"},
                {"block": 2, "weight": "tonemap"}, {"block": 2, "feature": "log"}):
        with pytest.raises(ValueError):
            EOBCodec(**bad)
    with pytest.raises(ValueError, match="in memory"):
        encode_chunked(slfcl.chunked.MemorySource(_object()), EOBCodec(block=2))


def test_damaged_block_sections_are_format_errors():
    slf = _object()
    data = EOBCodec(block=2, n_clusters=1, max_iter=2).encode(slf)
    header, sections = container.unpack(data)
    for change in ({"count": header["blocks"]["count"] + 1}, {"size": 1}, {"size": True}):
        h = {**header, "blocks": {**header["blocks"], **change}}
        with pytest.raises(FormatError):
            slfcl.decode(container.pack(h, sections))
    old = {k: v for k, v in header.items() if k != "blocks"}       # a reader that knows no blocks
    with pytest.raises(FormatError, match="'count' is missing"):
        slfcl.decode(container.pack(old, sections))
    s = dict(sections)
    s.pop("block_basis")
    with pytest.raises(FormatError, match="block_basis"):
        slfcl.decode(container.pack(header, s))
    s = {**sections, "block_basis": np.full((4, 4), np.inf, np.float32)}
    with pytest.raises(FormatError, match="non-finite"):
        slfcl.decode(container.pack(header, s))


@pytest.mark.parametrize("b,gamma,nc", [(2, 1 / 3, 3), (3, 1.0, 3), (2, 1.0, 1), (4, 0.5, 3), (2, 0.5, 1)])
def test_block_files_are_shaded_from_their_codes(runtime, rng, b, gamma, nc):
    """A scene holding a file coded in blocks (beside one of texels alone) is shaded from its codes
    (EOBSegments: a texel sums its block's bands, weighted): the single pass and the cell cache
    against the float64 twin, and against the decoded light fields shaded raw; a prime-sized atlas
    with masked texels (blocks end at them and at the atlas's edge: lone texels among blocks)."""
    from slfcl.eob.codec import EOBSegments
    from test_lod import shade_decoded, smooth_gbuffer, truncated_codes
    big = glossy_slf(13, 17, 8, 8, channels=nc, invalid_fraction=0.2 if b < 4 else 0.03, seed=1)
    small = glossy_slf(5, 3, 8, 8, channels=nc, invalid_fraction=0.1, seed=2)
    kw = dict(gamma=gamma, n_clusters=2, n_exemplars=3, max_iter=3, tolerance=0.01)
    enc = {"big": EOBCodec(block=b, **kw).encode(big, progress=False), "small": EOBCodec(**kw).encode(small, progress=False)}
    members, alone, layout_P = blocks.from_file(*container.unpack(enc["big"]), {"mask": big.mask, "texels": big.texels,
                                                                                "atlas_shape": big.atlas_shape})
    assert len(members) and len(alone)
    dec = {k: slfcl.decode(v, device=runtime) for k, v in enc.items()}
    gb = smooth_gbuffer(rng, 53, 61, list(enc))
    raw = Renderer(dec, device=runtime).render(gb) if gamma < 1 else None
    for cache in (False, True):
        r = Renderer(enc, device=runtime, cell_cache=cache)
        assert r._source is EOBSegments and r.cell_cache == cache and r._defines["SEGMENTS"] == 1
        img = r.render(gb)
        ref = r.reference(gb)
        assert np.any(img > 0) and np.all(img[gb.object_index < 0] == 0)
        assert np.linalg.norm(img - ref) <= 1e-5 * np.linalg.norm(ref)
        if raw is None:         # linear: the decoder clamps each cell at 0, the shader the pixel
            codes = truncated_codes(enc, 1 << 30, coded=True)
            codes["big"] = (codes["big"][0], blocks.inverse(codes["big"][1], members, alone, layout_P))
            raw = np.maximum(shade_decoded(r, gb, codes), 0.0)
        assert np.linalg.norm(img - raw) <= 1e-5 * np.linalg.norm(raw)
    assert renderer_for(enc, dec)[1] == "eob"
    # Files of texels alone keep the shader without segments.
    plain = Renderer({"small": enc["small"]}, device=runtime)
    assert plain._source is EOBCodec and "SEGMENTS" not in plain._defines


def test_a_block_files_level_of_detail_error_bound_holds(runtime, rng):
    """Capping each coded row at its first N coefficients: every texel's coded HRDF (the weighted
    sum of its block's capped bands) moves by at most lod_error_bound, and so does every pixel of a
    linear file."""
    from test_lod import smooth_gbuffer, truncated_codes
    slf = _object(13, 17, m=8, invalid=0.2, seed=3)
    for gamma in (1.0, 1 / 3):
        data = EOBCodec(block=2, gamma=gamma, n_clusters=2, n_exemplars=3, max_iter=3, tolerance=0.005).encode(slf)
        header, sections = container.unpack(data)
        geo = {"mask": slf.mask, "texels": slf.texels, "atlas_shape": slf.atlas_shape}
        layout = blocks.from_file(header, sections, geo)
        r = Renderer({"obj": data}, device=runtime)
        maxk = int(r.tables["records"][:, 2].max())
        full = blocks.inverse(truncated_codes({"obj": data}, maxk, coded=True)["obj"][1], *layout)
        for cap in (0, 1, int(rng.integers(2, maxk))):
            bound = r.lod_error_bound(cap)
            cut = blocks.inverse(truncated_codes({"obj": data}, cap, coded=True)["obj"][1], *layout)
            err = np.sqrt(np.sum((full - cut) ** 2, axis=(1, 2, 3)))
            assert np.all(err <= bound * (1 + 1e-4) + 1e-6), (cap, float(np.max(err - bound)))
            assert np.any(err > 0) and np.any(bound > 0) == (cap < maxk)
            if gamma == 1.0:
                gb = smooth_gbuffer(rng, 23, 29, ["obj"])
                diff = np.abs(r.render(gb, lod=cap).astype(np.float64) - r.render(gb))
                tex, _ = reference.footprint(r.objects, r.atlas, *r.pixel_arrays(gb)[:2])
                worst = np.where(tex >= 0, bound[np.maximum(tex, 0)], 0.0).max(axis=1)
                assert np.all(diff.reshape(len(worst), -1).max(axis=1) <= worst * (1 + 1e-4) + 1e-5)


def test_auto_keeps_the_smallest_of_its_block_sizes():
    slf = _object(16, 16)
    settings = dict(tolerance=0.02, n_clusters=1, n_exemplars=2, max_iter=2)
    files = {b: EOBCodec(block=b, **settings).encode(slf) for b in blocks.AUTO_BLOCKS}
    auto = EOBCodec(block="auto", **settings)
    data = auto.encode(slf)
    assert auto.stats_["blocks_tried"] == {b: len(f) for b, f in files.items()}
    best = min(files, key=lambda b: len(files[b]))
    assert data == files[best] and auto.stats_["block"] == best
    # A rate search with "auto": its trials' files are plain encodes too.
    target = slf.nbytes // 30
    got, used, _ = rate.encode_to_size(auto, slf, target)
    assert abs(len(got) / target - 1) <= 0.02 and used.encode(slf) == got
    # A size whose layout makes no block (a 3-texel-wide atlas has no 4 x 4 square) is not tried.
    thin = _object(3, 40)
    auto.encode(thin)
    assert set(auto.stats_["blocks_tried"]) == {1, 2}


@pytest.mark.parametrize("rows,cols,b,invalid", [(7, 11, 2, 0.0), (13, 5, 2, 0.2), (31, 29, 3, 0.3), (17, 13, 4, 0.1)])
def test_band_planes_make_the_same_band_of_neighbouring_blocks_neighbours(rows, cols, b, invalid):
    """blocks.band_planes against a loop over every pair of coded rows: two rows are 8-neighbours
    on the planes exactly where they are the same band of blocks whose cells touch, or two lone
    texels that touch on the atlas (never a band and a lone texel, never two bands of one block)."""
    from slfcl.eob import neighbours
    rng = np.random.default_rng(rows * cols + b)
    tex = _atlas(rng, rows, cols, invalid)
    members, alone = blocks.layout(tex, (rows, cols), b)
    assert len(members) and len(alone)
    coords = blocks.band_planes(tex, members, alone, b)
    nb, bb = members.shape
    assert len(np.unique(coords, axis=0)) == len(coords) == nb * bb + len(alone)
    # What each coded row is: (band, block cell) or (None, atlas place).
    what = [(q, tuple(tex[members[k, 0]] // b)) for k in range(nb) for q in range(bb)]
    what += [(None, tuple(tex[i])) for i in alone]
    table = neighbours.atlas_neighbours(coords, np.zeros(len(coords), np.int64), 1)
    for i, (qi, pi) in enumerate(what):
        expect = {j for j, (qj, pj) in enumerate(what)
                  if qj == qi and max(abs(pi[0] - pj[0]), abs(pi[1] - pj[1])) <= 1}
        assert set(table[i][table[i] >= 0]) == expect, (i, what[i])


def test_pooling_the_bands_brings_a_noisy_object_nearer_the_truth(monkeypatch):
    """With blocks, the Wiener gain of a band pools the same band of the neighbouring blocks
    (the default): the file is nearer the clean SLF than with each band's own gain."""
    from test_noise_aware import noisy_slf
    clean, slf = noisy_slf(0.2, rows=32, cols=32, m=8)
    m = clean.mask
    snr = {}
    for pool in (False, True):
        monkeypatch.setattr(blocks, "POOL_BANDS", pool)
        c = EOBCodec(block=2, gamma=1.0, n_clusters=2, n_exemplars=3, train_sparsity=6, max_iter=3, tolerance=3e-3)
        data = c.encode(slf, progress=False)
        assert c.encode(slf, progress=False) == data
        snr[pool] = metrics.snr_db(clean.radiance[m], slfcl.decode(data).radiance[m])
    assert snr[True] > snr[False] + 0.1, snr
