"""Streaming EOB encode from a chunked SLF on disk (slfcl.chunked, slfcl.eob.encoder): the chunked
source round-trips, the file is a valid EOB file at the codec's tolerance whatever the chunk size,
the same bytes as the in-memory encode, in this process and on a 2-process LocalCluster, reads
stay within a chunk, bad input is refused clearly.

Small synthetic SLFs of awkward (prime) sizes, 8x8 directions, a small codec: seconds."""
import json
import os

import numpy as np
import pytest

from slfcl import codecs
from slfcl.chunked import ChunkedSLF, ChunkedWriter, write_chunked
from slfcl.container import FormatError
from slfcl.eob import EOBCodec, encode_chunked
from slfcl.layout import geometry_parts
from slfcl.slf import SurfaceLightField
from slfcl.synthetic import glossy_slf
from conftest import _coded   # the file's coded domain, shared with the other codec tests

SMALL = dict(n_clusters=4, n_exemplars=3, train_sparsity=6, max_iter=4)


def _scene(rng, rows=29, cols=31, m=8, shuffle=True):
    """A glossy SLF with invalid texels and, optionally, texels stored out of atlas order."""
    s = glossy_slf(rows, cols, m, m, seed=int(rng.integers(1 << 30)), invalid_fraction=0.1)
    if not shuffle:
        return s
    order = rng.permutation(s.n_texels)
    return SurfaceLightField(s.radiance[order], s.texels[order], s.atlas_shape, s.mask[order], s.mapping, "obj")


@pytest.fixture()
def source(rng, tmp_path):
    slf = _scene(rng)
    return slf, write_chunked(tmp_path / "slf.slfd", slf, block_texels=101)


def _read(path):
    """A small chunked SLF read whole through its public reads."""
    src = ChunkedSLF(path)
    n = src.n_texels
    return SurfaceLightField(src.read(0, n), src.texels(), src.atlas_shape, src.mask(), src.mapping, src.name,
                             variance=src.read_variance(0, n))


def _rel_error(slf, data):
    y, y_hat = _coded(slf, data)
    return float(np.sqrt(np.sum((y_hat - y) ** 2) / np.sum(y ** 2)))


def test_chunked_source_round_trips(rng, tmp_path, source):
    slf, path = source
    back = _read(path)
    assert np.array_equal(back.radiance, slf.radiance) and np.array_equal(back.mask, slf.mask)
    assert np.array_equal(back.texels, slf.texels) and back.atlas_shape == slf.atlas_shape
    assert (back.mapping, back.name) == (slf.mapping, slf.name)
    src = ChunkedSLF(path)
    rows = np.sort(rng.choice(slf.n_texels, 37, replace=False))
    assert np.array_equal(src.read_rows(rows), slf.radiance[rows])
    with pytest.raises(ValueError, match="no variance.npy"):
        src.read_rows(rows, variance=True)
    var = rng.uniform(0, 1, slf.radiance.shape).astype(np.float32)
    noisy = SurfaceLightField(slf.radiance, slf.texels, slf.atlas_shape, slf.mask, slf.mapping, slf.name, variance=var)
    other = ChunkedSLF(write_chunked(tmp_path / "var.slfd", noisy, block_texels=53))
    assert np.array_equal(other.read_rows(rows, variance=True), var[rows])
    assert np.array_equal(other.read_rows(rows), slf.radiance[rows])
    assert np.array_equal(src.read(13, 200), slf.radiance[13:200])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["slf.slfd", "var.slfd"]      # no temporary left


def test_writer_leaves_nothing_on_error(tmp_path):
    target = tmp_path / "x.slfd"
    with pytest.raises(RuntimeError, match="boom"):
        with ChunkedWriter(target, 10, (4, 4), 3) as w:
            w.write(np.zeros((4, 4, 4, 3), np.float32))
            raise RuntimeError("boom")
    w = ChunkedWriter(target, 10, (4, 4), 3)
    with pytest.raises(ValueError, match="float32"):
        w.write(np.zeros((4, 4, 4, 3)))                          # float64
    with pytest.raises(ValueError, match="runs past"):
        w.write(np.zeros((11, 4, 4, 3), np.float32))
    w.write(np.zeros((3, 4, 4, 3), np.float32))
    with pytest.raises(ValueError, match="3 of 10 texels"):
        w.close()
    assert list(tmp_path.iterdir()) == []
    write_chunked(target, glossy_slf(2, 5, 4, 4))
    with pytest.raises(FileExistsError):
        ChunkedWriter(target, 10, (4, 4), 3)


def test_damaged_sources_are_refused(tmp_path, source):
    _, path = source
    with pytest.raises(FormatError, match="not a folder"):
        ChunkedSLF(tmp_path / "nothing")
    info = json.loads((path / "info.json").read_text())
    (path / "info.json").write_text(json.dumps({**info, "atlas_shape": [0, 3]}))
    with pytest.raises(FormatError, match="atlas_shape"):
        ChunkedSLF(path)
    (path / "info.json").write_text(json.dumps(info))
    with open(path / "radiance.npy", "r+b") as f:
        f.truncate(os.path.getsize(path / "radiance.npy") - 4)
    with pytest.raises(FormatError, match="radiance.npy holds"):
        ChunkedSLF(path)
    np.save(path / "radiance.npy", np.zeros((3, 8, 8, 3)))     # float64
    with pytest.raises(FormatError, match="radiance.npy is float64"):
        ChunkedSLF(path)
    np.save(path / "radiance.npy", np.zeros((3, 8, 8, 3), np.float32))
    with pytest.raises(FormatError, match="mask.npy has .* rows"):
        ChunkedSLF(path)
    (path / "mask.npy").unlink()
    with pytest.raises(FormatError, match="mask.npy is missing"):
        ChunkedSLF(path)


def test_rd_file_is_valid_at_the_tolerance_whatever_the_chunk(runtime, source):
    slf, path = source
    codec = EOBCodec(**SMALL, tolerance=0.05)
    reference = codec.encode(slf, progress=False)
    sizes = {}
    for chunk in (97, 1000, 5000):                                # many chunks .. one
        data = encode_chunked(path, codec, chunk_texels=chunk, progress=False)
        assert codec.stats_["chunks"] == -(-slf.n_texels // chunk)
        back = codecs.decode(data)
        assert np.array_equal(back.mask, slf.mask) and np.array_equal(back.texels[slf.mask], slf.texels[slf.mask])
        assert back.atlas_shape == slf.atlas_shape and back.name == slf.name
        err = _rel_error(slf, data)
        # The promise, and the budget spent (a threshold far too cautious would also "meet" it);
        # quantised bases' rounding is budgeted on average (quant.BASIS_SHARE), hence 3 % slack.
        assert 0.8 * 0.05 <= err <= 1.03 * 0.05, (chunk, err)
        assert np.all(back.radiance[~slf.mask] == 0)
        sizes[chunk] = len(data)
    # The in-memory driver: the same pipeline, one chunk: about the same size.
    assert max(sizes.values()) <= 1.25 * len(reference), (sizes, len(reference))
    # float32 bases budget no rounding: the promise holds to float32 decoding.
    exact = EOBCodec(**SMALL, tolerance=0.05, basis_dtype="float32")
    assert _rel_error(slf, encode_chunked(path, exact, chunk_texels=97, progress=False)) <= 0.05 * (1 + 1e-4)
    # A tolerance the empty code meets stores no coefficient.
    loose = EOBCodec(**SMALL, tolerance=1.5)
    data = encode_chunked(path, loose, chunk_texels=300, progress=False)
    assert loose.stats_["mean_count"] == 0
    assert np.max(codecs.decode(data).radiance) <= 1e-9 * np.max(slf.radiance)   # 0, up to the transfer's rounding


def test_header_and_geometry_are_the_in_memory_encoders(runtime, rng, tmp_path):
    from slfcl import container
    for shuffle in (False, True):
        slf = _scene(rng, 11, 13, shuffle=shuffle)
        path = write_chunked(tmp_path / f"s{shuffle}.slfd", slf)
        codec = EOBCodec(**SMALL)
        h1, s1 = container.unpack(encode_chunked(path, codec, chunk_texels=29, progress=False))
        h2, s2 = container.unpack(codec.encode(slf, progress=False))
        # The transfer's offset: the mean radiance summed by chunks, equal up to rounding.
        t1, t2 = h1.pop("transfer"), h2.pop("transfer")
        assert t1["gamma"] == t2["gamma"] == EOBCodec().gamma and t1["offset"] == pytest.approx(t2["offset"], rel=1e-12)
        assert h1 == h2
        geo_h, geo_s = geometry_parts(slf)
        assert set(geo_s) <= set(s1) and all(np.array_equal(s1[k], v) for k, v in geo_s.items())
        # The same sections, in order ("shared_dct" only where some HRDF chose the DCT pair).
        assert [k for k in s1 if k != "shared_dct"] == [k for k in s2 if k != "shared_dct"]


@pytest.mark.parametrize("threshold", ["relative", "absolute"])
def test_per_hrdf_thresholds_keep_their_promise(runtime, source, threshold):
    slf, path = source
    for gamma in (1.0, 0.5):
        y = np.asarray(_coded(slf, EOBCodec(**SMALL, gamma=gamma).encode(slf, progress=False), slf)[0])
        norm = np.sqrt(np.sum(y ** 2, axis=(1, 2, 3)))
        tol = 0.05 if threshold == "relative" else 0.05 * float(np.median(norm))
        # float32 bases: the promise per texel, |y - y^| <= tol (|y|) in coded units, up to float32
        # rounding (quantised bases budget a share for their non-orthonormality; see test_codec).
        codec = EOBCodec(**SMALL, tolerance=tol, threshold=threshold, basis_dtype="float32", gamma=gamma)
        y, y_hat = _coded(slf, encode_chunked(path, codec, chunk_texels=89, progress=False))
        per = np.sqrt(np.sum((y_hat - y) ** 2, axis=(1, 2, 3)))
        bound = tol * (norm if threshold == "relative" else 1.0)
        assert np.all(per <= bound + 1e-5 * norm), (gamma, np.max(per - bound))
        assert np.max(per / np.maximum(bound, 1e-30)) >= 0.5          # and the budget is used


def test_streaming_and_in_memory_encodes_give_the_same_bytes(runtime, rng, tmp_path):
    """One encoder, two drivers: a captured SLF (with variance, the default noise) and its chunked
    copy give the same file, with pruning and the "auto" cluster count in play, as one chunk and
    as several (every reduction over the chunks is in chunk order; the transfer's mean and the
    weighted energy are exact sums)."""
    from test_noise_aware import noisy_slf
    _, slf = noisy_slf(0.1, seed=int(rng.integers(1 << 20)), rows=11, cols=13)
    path = write_chunked(tmp_path / "v.slfd", slf, block_texels=37)
    kw = dict(n_exemplars=2, train_sparsity=4, max_iter=2, tolerance=0.03)
    mem = EOBCodec(**kw)
    want = mem.encode(slf, progress=False)
    assert mem.stats_["noise"] == "variance" and 0 < mem.stats_["noise_support"] < 1
    assert len(mem.stats_["clusters_tried"]) > 1
    for chunk in (slf.n_texels, 53):
        c = EOBCodec(**kw)
        assert encode_chunked(path, c, chunk_texels=chunk, progress=False) == want, chunk
        assert c.stats_["chunks"] == -(-slf.n_texels // chunk) and c.stats_["clusters_tried"] == mem.stats_["clusters_tried"]
    # Pruning took exemplars out in some count, and the per-cluster rounds give the global greedy's.
    assert any(EOBCodec(**kw, n_clusters=k).encode(slf, progress=False) != EOBCodec(**kw, n_clusters=k, prune=False)
               .encode(slf, progress=False) for k in (4, 2))
    # The noise estimate runs in both drivers alike.
    est = EOBCodec(**kw, noise="estimate")
    bare = slf.with_radiance(slf.radiance)
    assert encode_chunked(write_chunked(tmp_path / "e.slfd", bare), est, chunk_texels=53, progress=False) == \
        EOBCodec(**kw, noise="estimate").encode(bare, progress=False)
    assert est.stats_["noise"] == "estimated"


def test_per_cluster_pruning_rounds_give_the_global_greedy(rng):
    """The encoder's pruning (one removal per cluster and round) against rd.prune's one at a time."""
    from slfcl.eob import rd
    m = 5
    H = rng.random((60, m, m, 3)).astype(np.float32) ** 3
    labels = rng.integers(0, 3, 60)
    U = np.linalg.qr(rng.normal(size=(10, m, m)))[0]
    V = np.linalg.qr(rng.normal(size=(10, m, m)))[0]
    ce = [[0, 1, 2, 9], [3, 4, 5, 9], [6, 7, 8, 9]]
    cand = rd.candidates(H, labels, U, V, ce)
    cost = rd.pair_costs(cand, "per-hrdf", thr2=0.01 * cand.energy)
    for scale in (0.5, 2.0, 5.0, 20.0):
        price = scale * rng.random(10)
        glob = rd.prune(cand, cost, price, 10, keep=(9,))
        per = rd.prune(cand, cost, price, 10, keep=(9,), groups=[g[:-1] for g in ce])
        assert np.array_equal(glob, per), scale
    assert not glob.all() and glob[9]


def test_reads_stay_within_a_chunk(runtime, monkeypatch, source):
    slf, path = source
    seen = []
    real_read, real_rows = ChunkedSLF.read, ChunkedSLF.read_rows
    monkeypatch.setattr(ChunkedSLF, "read", lambda self, a, b: seen.append(b - a) or real_read(self, a, b))
    monkeypatch.setattr(ChunkedSLF, "read_rows", lambda self, r, **kw: seen.append(len(r)) or real_rows(self, r, **kw))
    encode_chunked(path, EOBCodec(**SMALL), chunk_texels=61, progress=False, kmeans_sample=500, max_train=50)
    assert seen and max(seen) <= 61, max(seen)


def test_bad_input_is_refused(runtime, tmp_path, source):
    slf, path = source
    with pytest.raises(TypeError, match="EOBCodec"):
        encode_chunked(path, "eob")
    for bad in (0, 2.5, True):
        with pytest.raises(ValueError, match="chunk_texels"):
            encode_chunked(path, EOBCodec(), chunk_texels=bad)
    with pytest.raises(ValueError, match="workers must be an integer"):
        encode_chunked(path, EOBCodec(), workers=0)
    with pytest.raises(ValueError, match="train_sparsity = 65"):
        encode_chunked(path, EOBCodec(train_sparsity=65))
    for value, what in ((np.nan, "NaN"), (-1.0, "negative")):
        r = slf.radiance.copy()
        i = int(np.flatnonzero(slf.mask)[-3])
        r[i, 2, 5, 1] = value
        with ChunkedWriter(tmp_path / f"bad-{what}.slfd", slf.n_texels, (8, 8), 3, slf.atlas_shape) as w:
            w.write(r, slf.mask, slf.texels)
        with pytest.raises(ValueError, match=f"radiance is {what} at texel {i} .*direction \\(2, 5\\), channel 1"):
            encode_chunked(tmp_path / f"bad-{what}.slfd", EOBCodec(**SMALL), chunk_texels=100, progress=False)


def test_local_cluster_gives_the_in_process_bytes(runtime, rng, tmp_path):
    distributed = pytest.importorskip("distributed")
    slf = _scene(rng, 23, 19)
    path = write_chunked(tmp_path / "s.slfd", slf)
    runs = [(EOBCodec(**SMALL), 53), (EOBCodec(**SMALL, threshold="relative", weight="tonemap"), 200)]
    here = [encode_chunked(path, c, chunk_texels=k, progress=False) for c, k in runs]
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cl, \
            distributed.Client(cl, set_as_default=False) as client:
        there = [encode_chunked(path, c, chunk_texels=k, progress=False, client=client) for c, k in runs]
        pids = set(client.run(os.getpid).values())
    assert len(pids) == 2
    assert here == there
    assert here[0] != encode_chunked(path, EOBCodec(**{**SMALL, "random_state": 1}), chunk_texels=53,
                                            progress=False)


def test_cli_streaming_encode(runtime, tmp_path, source, capsys):
    from slfcl.cli import main
    slf, path = source
    fast = ["-q", "--clusters", "2", "--exemplars", "2", "--sparsity", "4", "--max-iter", "2"]
    np.save(tmp_path / "r.npy", slf.radiance[slf.mask])
    assert main(["encode", str(path), "-o", str(tmp_path / "a.slfc"), "--chunk-texels", "211"] + fast) == 0
    assert main(["encode", str(tmp_path / "r.npy"), "-o", str(tmp_path / "b.slfc"), "--chunk-texels", "97"] + fast) == 0
    assert "streaming, 9 chunks" in capsys.readouterr().out
    back = codecs.decode((tmp_path / "a.slfc").read_bytes())
    assert np.array_equal(back.mask, slf.mask)
    assert _rel_error(slf, (tmp_path / "a.slfc").read_bytes()) <= 1.03 * EOBCodec().tolerance
    assert codecs.decode((tmp_path / "b.slfc").read_bytes()).n_texels == slf.n_valid
    before = sorted(p.name for p in tmp_path.iterdir())       # the chunked copy is gone
    assert before == ["a.slfc", "b.slfc", "r.npy", "slf.slfd"]
    for bad, words in ((["--workers", "0"], "workers must be an integer"), (["--chunk-texels", "0"], "chunk_texels")):
        assert main(["encode", str(tmp_path / "r.npy"), "-o", str(tmp_path / "c.slfc")] + bad + fast) == 2
        assert words in capsys.readouterr().err
        assert sorted(p.name for p in tmp_path.iterdir()) == before


def test_sections_packed_from_pieces_read_back_whole(rng):
    from slfcl import container
    n = int(rng.integers(200_000, 300_000))            # several zstd blocks
    for dt in (np.uint16, np.int16, np.float32, np.uint8):
        a = rng.integers(0, 40, (3, n)).astype(dt)
        cuts = np.sort(rng.choice(np.arange(1, n), 6, replace=False))
        pieces = [lambda c=c, p=p: p[c] for c in range(3) for p in np.split(a, cuts, axis=1)]
        for mode in ("auto", "zstd", "none"):
            data = container.pack({"k": 1}, {"x": container.Pieces(dt, a.shape, pieces), "y": a[0]}, compress=mode)
            h, s = container.unpack(data)
            assert np.array_equal(s["x"], a) and s["x"].dtype == dt and np.array_equal(s["y"], a[0]), (dt, mode)
            whole = container.pack({"k": 1}, {"x": a, "y": a[0]}, compress=mode)
            assert container.describe(data)["sections"][0]["compression"] == \
                container.describe(whole)["sections"][0]["compression"]
    with pytest.raises(ValueError, match="pieces hold 5 elements, shape"):
        container.pack({}, {"x": container.Pieces(np.int16, (6,), [np.zeros(5, np.int16)])})
    with pytest.raises(TypeError, match="a piece is int32"):
        container.pack({}, {"x": container.Pieces(np.int16, (6,), [np.zeros(6, np.int32)])})
