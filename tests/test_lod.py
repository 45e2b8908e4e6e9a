"""The cell-cache EOB shader and the level of detail: a cap on each texel's coefficients (stored in
order of significance) shades the truncated code, against the float64 twin and against the
decoded truncated codes; the cap's error bound holds; the cache is really used."""
import numpy as np
import pytest

import slfcl
from slfcl import container, reference, transfer
from slfcl.eob import EOBCodec
from slfcl.gbuffer import GBuffer
from slfcl.render import Renderer
from slfcl.synthetic import glossy_slf


def rel(a, b):
    return np.linalg.norm(np.asarray(a, np.float64) - b) / max(np.linalg.norm(b), 1e-300)


def close(a, b):
    """Within 1e-5 of b relatively; a cap of 0 leaves only the float rounding of the transfer's
    (e^g)^(1/g) - e (about 1e-8), hence the small absolute floor."""
    return np.linalg.norm(np.asarray(a, np.float64) - b) <= 1e-5 * np.linalg.norm(b) + 1e-7 * np.sqrt(np.size(b))


@pytest.fixture(scope="module")
def objects():
    a = glossy_slf(13, 17, 7, 9, seed=3, invalid_fraction=0.25)
    b = glossy_slf(5, 3, 7, 9, seed=4, invalid_fraction=0.1)
    return {"big": a, "small": b}


def encoded(objects, gamma):
    codec = slfcl.EOBCodec(n_clusters=3, n_exemplars=3, train_sparsity=6, max_iter=3, gamma=gamma, tolerance=0.005)
    return {k: codec.encode(v, progress=False) for k, v in objects.items()}


def smooth_gbuffer(rng, h, w, objects):
    """A camera-like view: uv and the view direction vary slowly across the screen, so every
    texel is seen by many neighbouring pixels (what the cell cache is for)."""
    y, x = np.mgrid[0:h, 0:w]
    uv = np.stack([(x + 0.5) / w, (y + 0.5) / h], axis=-1) * 0.98 + 0.01
    th = rng.uniform(0.2, 1.2) * (x / w) + 0.1
    ph = rng.uniform(0, 2 * np.pi) + 0.6 * (y / h)
    d = np.stack([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)], axis=-1)
    obj = np.where(x < w // 2, 0, len(objects) - 1)
    obj[rng.random((h, w)) < 0.05] = -1
    return GBuffer(obj, uv, d, objects)


def truncated_codes(data: dict, cap: int, coded: bool = False) -> dict:
    """{name: (geometry, (n_valid, m1, m2, C) float64 radiance)}: each file decoded from the first
    ``cap`` coefficients of each texel in order of significance, then taken back through its
    transfer (not clamped at 0 per cell as slfcl.decode does: a shader clamps the pixel, and a
    linear code cut to one coefficient undershoots in many cells). ``coded``: the coded values y,
    before the transfer back."""
    out = {}
    for name, blob in data.items():
        header, sections = container.unpack(blob)
        t = EOBCodec.read_codes(header, sections)
        m1, m2 = t["geometry"]["shape"][1:3]
        order = EOBCodec.significance_order(t["val"], t["offset"])
        count = np.diff(t["offset"])
        rank = np.arange(len(order)) - np.repeat(t["offset"][:-1], count)
        keep = order[rank < cap]                        # each texel's first cap, texel after texel
        offset = np.concatenate([[0], np.cumsum(np.minimum(count, cap))])
        H = reference.reconstruct(t["U"], t["V"], t["exemplar"], offset, t["idx"][keep], t["val"][keep], m1, m2)
        gamma, e = t["transfer"]
        out[name] = (t["geometry"], transfer.inverse(H, gamma, e) if gamma < 1 and not coded else H)
    return out


def shade_decoded(r, gb, codes):
    """The raw-SLF shader's twin on the decoded codes, over the renderer's own geometry."""
    obj, uv, d = r.pixel_arrays(gb)
    H = np.concatenate([codes[k][1] for k in r.names]).transpose(0, 3, 1, 2)    # the shader's channel planes
    out = reference.shade_raw(obj, uv, d, r.objects, r.atlas, (r.m1, r.m2, r.channels), H)
    return out.reshape(*gb.shape, r.channels)


@pytest.mark.parametrize("h,w,gamma", [(37, 53, 1 / 3), (29, 31, 1.0), (1, 1, 0.5), (41, 7, 0.5)])
def test_lod_prefix_matches_twin_and_decoded_truncated_codes(runtime, rng, objects, random_gbuffer, h, w, gamma):
    enc = encoded(objects, gamma)
    r = Renderer(enc, device=runtime, need_stride=int(rng.integers(1, 4)))
    counts = r.tables["records"][:, 2]
    assert counts.max() >= 3                            # else no cap below would truncate anything
    for gb in (random_gbuffer(rng, h, w, list(objects)), smooth_gbuffer(rng, h, w, list(objects))):
        for cap in (0, 1, int(rng.integers(2, counts.max())), None):
            img = r.render(gb, lod=cap)
            ref = r.reference(gb, lod=cap)
            assert np.all(np.isfinite(img)) and np.all(img >= 0)
            assert close(img, ref), (cap, rel(img, ref))
            if cap is not None:
                raw = shade_decoded(r, gb, truncated_codes(enc, cap))
                assert close(img, raw), (cap, rel(img, raw))
        if gb.object_index.size > 1:
            assert np.any(r.render(gb, lod=1) != r.render(gb))       # the cap does change the image


def test_cell_cache_is_used_and_equals_single_pass(runtime, rng, objects):
    enc = encoded(objects, 1 / 3)
    gb = smooth_gbuffer(rng, 97, 131, list(objects))
    single = Renderer(enc, device=runtime, cell_cache=False)
    a = single.render(gb)
    ref = single.reference(gb)
    for stride, margin in ((1, 0), (4, 1), (7, 0)):
        r = Renderer(enc, device=runtime, need_stride=stride, margin=margin)
        b = r.render(gb)
        assert rel(b, ref) <= 1e-5 and rel(b, a) <= 1e-5, (stride, margin, rel(b, ref))
        st = r.cache_stats
        fg = int((gb.object_index >= 0).sum())
        if stride == 1:
            # Every pixel's cells were gathered by cells_need: nothing falls back.
            assert st["missed_pixels"] == 0, st
        assert st["missed_pixels"] < 0.2 * fg, st           # most pixels come from the cache
        assert 0 < st["texels"] <= len(r.tables["records"])
    # The single-pass shader takes the cap as its compile-time bound: the same prefix.
    for cap in (0, 2):
        assert close(single.render(gb, lod=cap), single.reference(gb, lod=cap)), cap
    assert rel(single.render(gb, lod=2), r.render(gb, lod=2)) <= 1e-5


@pytest.mark.parametrize("m1,m2", [(5, 21), (6, 16), (3, 2), (2, 1)])
def test_cell_decode_over_any_column_count(runtime, rng, random_gbuffer, m1, m2):
    """eob_decode_cells takes a window's columns 16 at a time from V transposed: windows wider
    than 16 (two runs, the second short), exactly 16, and two or one column give the single
    pass's image and the twin's; random directions make the windows as wide as the HRDF."""
    slf = glossy_slf(6, 7, m1, m2, seed=5, invalid_fraction=0.2)
    codec = slfcl.EOBCodec(n_clusters=2, n_exemplars=2, train_sparsity=min(4, m1 * m2), max_iter=2, gamma=1 / 3)
    enc = {"o": codec.encode(slf, progress=False)}
    gb = random_gbuffer(rng, 23, 29, ["o"])
    r = Renderer(enc, device=runtime, need_stride=1)
    single = Renderer(enc, device=runtime, cell_cache=False)
    for lod in (None, 1):
        a, ref = r.render(gb, lod=lod), r.reference(gb, lod=lod)
        assert r.cache_stats["missed_pixels"] == 0           # every pixel from the decoded cells
        assert close(a, ref) and rel(a, single.render(gb, lod=lod)) <= 1e-5, (lod, rel(a, ref))


def test_lod_error_bound_holds(runtime, rng, objects):
    """Coded-domain bound per texel against the decoded truncated codes, and per pixel for a
    linear file (coded domain = radiance): each pixel moves by at most its texels' bound."""
    for gamma in (1.0, 1 / 3):
        enc = encoded(objects, gamma)
        r = Renderer(enc, device=runtime)
        maxk = int(r.tables["records"][:, 2].max())
        full = truncated_codes(enc, maxk, coded=True)
        for cap in (0, 1, int(rng.integers(1, maxk))):
            bound = r.lod_error_bound(cap)
            cut = truncated_codes(enc, cap, coded=True)
            errs = []
            for name in r.names:
                y_full, y_cut = full[name][1], cut[name][1]
                errs.append(np.sqrt(np.sum((y_full.astype(np.float64) - y_cut) ** 2, axis=(1, 2, 3))))
            err = np.concatenate(errs)
            assert np.all(err <= bound * (1 + 1e-4) + 1e-6), (cap, float(np.max(err - bound)))
            assert np.any(bound > 0) == (cap < maxk)
            # For orthonormal exemplars the bound is the error itself (up to rounding).
            live = bound > 1e-3 * bound.max() if bound.max() > 0 else bound > 0
            assert np.allclose(err[live], bound[live], rtol=0.05), cap
            if gamma == 1.0:
                gb = smooth_gbuffer(rng, 23, 29, list(objects))
                diff = np.abs(r.render(gb, lod=cap).astype(np.float64) - r.render(gb))
                tex, _ = reference.footprint(r.objects, r.atlas, *r.pixel_arrays(gb)[:2])
                worst = np.where(tex >= 0, bound[np.maximum(tex, 0)], 0.0).max(axis=1)
                assert np.all(diff.reshape(len(worst), -1).max(axis=1) <= worst * (1 + 1e-4) + 1e-5)


def test_lod_argument_checks(runtime, objects):
    enc = encoded(objects, 0.5)
    r = Renderer(enc, device=runtime)
    gb = smooth_gbuffer(np.random.default_rng(0), 5, 7, list(objects))
    with pytest.raises(ValueError, match="lod"):
        r.render(gb, lod=-1)
    with pytest.raises(TypeError, match="lod"):
        r.render(gb, lod=1.5)
    with pytest.raises(ValueError, match="need_stride"):
        Renderer(enc, device=runtime, need_stride=0)
    with pytest.raises(ValueError, match="lod"):
        Renderer(objects, device=runtime).render(gb, lod=2)          # raw SLFs have nothing to cap


def test_cli_render_lod(runtime, rng, objects, tmp_path, capsys):
    from slfcl import io
    from slfcl.cli import main
    from slfcl.scene import pack_scene
    enc = encoded(objects, 1 / 3)
    container.save(tmp_path / "scene.slfc", pack_scene(enc))
    gb = smooth_gbuffer(rng, 19, 23, list(objects))
    io.save_gbuffer(tmp_path / "view.exr", gb)
    r = Renderer(enc, device=runtime)
    for lod in (1, 2):
        assert main(["render", str(tmp_path / "scene.slfc"), "--gbuffer", str(tmp_path / "view.exr"),
                     "-o", str(tmp_path / f"lod{lod}.exr"), "--lod", str(lod)]) == 0
        assert f"lod {lod}:" in capsys.readouterr().out
        frame = io.load_frame(tmp_path / f"lod{lod}.exr")
        assert close(frame, r.render(io.load_gbuffer(tmp_path / "view.exr"), lod=lod))
    assert not np.allclose(io.load_frame(tmp_path / "lod1.exr"), io.load_frame(tmp_path / "lod2.exr"))
    # A codec whose shader caps its codes but that declares no bound (CPCA): one line, exit 2, no frame.
    from slfcl.baselines import CPCACodec
    cpca = {k: CPCACodec(n_clusters=2, n_components=2).encode(v) for k, v in objects.items()}
    container.save(tmp_path / "cpca.slfc", pack_scene(cpca))
    capsys.readouterr()
    assert main(["render", str(tmp_path / "cpca.slfc"), "--gbuffer", str(tmp_path / "view.exr"),
                 "-o", str(tmp_path / "cpca.exr"), "--lod", "1"]) == 2
    err = capsys.readouterr().err
    assert "'cpca' files declare no bound" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "cpca.exr").exists() and not (tmp_path / "cpca.png").exists()


def test_report_writes_the_lod_curve(runtime, rng, objects, tmp_path):
    """slfcl report's lod.csv: caps 1, 2, 4, ... then all; at all, the EOB row's own image; the
    image PSNR of each cap re-derived from the file the row's config encodes."""
    import csv
    import json
    from slfcl.metrics import psnr_db, tonemap
    from slfcl.report import run_report
    slf = objects["big"]
    gb = smooth_gbuffer(rng, 31, 37, ["synthetic"])
    res = run_report(slf, tmp_path, gbuffer=gb, codecs="eob", budgets="6", iterations=(), progress=False, repeat=1,
                     params={"eob": {"n_clusters": 3, "n_exemplars": 3, "train_sparsity": 6, "max_iter": 2}})
    assert not res["failures"], res["failures"]
    assert (tmp_path / "lod.png").read_bytes()[:4] == b"\x89PNG"
    with open(tmp_path / "lod.csv") as f:
        pts = list(csv.DictReader(f))
    row = res["rows"][0]
    caps = [int(p["lod"]) for p in pts]
    assert len(caps) >= 2 and caps[:-1] == [1 << k for k in range(len(caps) - 1)] and caps[-1] > caps[-2]
    assert float(pts[-1]["psnr_vs_raw_db"]) == pytest.approx(row["psnr_vs_raw_db"], abs=1e-9)
    data = slfcl.get_codec(row["config"]).encode(slf, progress=False)
    r = Renderer({"synthetic": data}, device=runtime)
    raw = Renderer({"synthetic": slf}, device=runtime).render(gb)
    fg = gb.object_index == 0
    for p in pts:
        img = r.render(gb, lod=int(p["lod"]))
        assert float(p["psnr_vs_raw_db"]) == pytest.approx(psnr_db(tonemap(raw)[fg], tonemap(img)[fg]), abs=1e-6)
    assert json.loads((tmp_path / "report.json").read_text())["rows"][1]["lod"]


@pytest.mark.parametrize("gamma", [1.0, 0.5])
def test_one_channel_cell_cache_and_lod(runtime, rng, gamma):
    """C = 1 builds its own cell cache (cells.cl, eob_cells.cl): the same checks against the twin."""
    objs = {"grey": glossy_slf(11, 13, 5, 7, channels=1, seed=5, invalid_fraction=0.2)}
    enc = encoded(objs, gamma)
    r = Renderer(enc, device=runtime, need_stride=2)
    gb = smooth_gbuffer(rng, 43, 47, ["grey"])
    for cap in (1, None):
        img = r.render(gb, lod=cap)
        assert img.shape == (43, 47, 1) and close(img, r.reference(gb, lod=cap)), cap
    assert r.cache_stats["missed_pixels"] < 0.2 * gb.object_index.size


def test_coefficients_are_stored_in_order_of_significance(runtime, objects):
    """Within each texel of the shading tables: energies non-increasing, and the same multiset of
    (index, values) as the file holds."""
    enc = encoded(objects, 0.5)
    r = Renderer(enc, device=runtime)
    rec, coefs = r.tables["records"].astype(np.int64), r.tables["coefs"]
    e = np.sum(coefs[:, :3].astype(np.float64) ** 2, axis=1)
    starts = np.concatenate([np.arange(f, f + c - 1) for f, c in rec[:, 1:3] if c > 1] or [np.zeros(0, np.int64)])
    assert starts.size > 0                              # pairs (t, t + 1) within one texel
    assert np.all(e[starts] >= e[starts + 1])
    t = EOBCodec.read_codes(*container.unpack(enc[r.names[0]]))
    n = len(t["idx"])
    m2 = t["geometry"]["shape"][2]
    rc = coefs[:n, 3].view(np.uint32).astype(np.int64)
    stored = sorted(zip((rc & 0xFFFF) * m2 + (rc >> 16), map(tuple, coefs[:n, :3].tolist())))
    assert stored == sorted(zip(t["idx"].astype(np.int64), map(tuple, t["val"].astype(np.float32).tolist())))
