"""SLF / G-buffer / frame files: exact round trips, clear errors, atomic writes."""
import os

import numpy as np
import pytest

from slfcl import SurfaceLightField
from slfcl import io
from slfcl.gbuffer import GBuffer


def _slf(rng, n=7, m1=3, m2=5, c=3, atlas=(3, 4), name="obj"):
    rows, cols = atlas
    pos = rng.choice(rows * cols, n, replace=False)  # sparse, shuffled texels
    texels = np.stack(np.divmod(pos, cols), 1)
    r = (rng.random((n, m1, m2, c)) * 10.0 ** rng.uniform(-6, 7, (n, 1, 1, 1))).astype(np.float32)
    r[0, 0, 0] = 1e7
    r[1, 0, 0] = 65504 * 3  # beyond half floats
    mask = np.ones(n, bool)
    mask[2] = False
    return SurfaceLightField(r, texels, atlas, mask, name=name, meta={"spp": 4, "texels": [2, 3]})


def _same(a, b):
    assert np.array_equal(a.radiance, b.radiance)
    assert a.radiance.dtype == np.float32
    assert np.array_equal(a.texels, b.texels)
    assert np.array_equal(a.mask, b.mask)
    assert a.atlas_shape == b.atlas_shape and a.mapping == b.mapping and a.name == b.name and a.meta == b.meta


@pytest.mark.parametrize("ext", [".exr", ".npz"])
def test_slf_round_trip_exact(tmp_path, rng, ext):
    slfs = {"teapot": _slf(rng, name="teapot"), "floor": _slf(rng, n=12, m1=2, m2=2, c=1, atlas=(3, 4), name="f"),
            "full": SurfaceLightField(rng.random((6, 4, 4, 3)).astype(np.float32), atlas_shape=(2, 3))}
    p = tmp_path / f"s{ext}"
    io.save_slfs(p, slfs)
    back = io.load_slfs(p)
    assert list(back) == list(slfs)
    for k in slfs:
        _same(slfs[k], back[k])
    assert not [f for f in os.listdir(tmp_path) if f != p.name]  # no temp file left


def test_exr_atlas_layout_viewable(tmp_path, rng):
    import OpenEXR
    s = _slf(rng)
    p = tmp_path / "a.exr"
    io.save_slfs(p, {"obj": s})
    part = OpenEXR.File(str(p), separate_channels=True).parts[0]
    ch = part.channels
    assert ch["R"].pixels.shape == (3 * 3, 4 * 5) and ch["R"].type() == OpenEXR.FLOAT
    row, col = s.texels[4]
    assert np.array_equal(ch["G"].pixels[row * 3:(row + 1) * 3, col * 5:(col + 1) * 5], s.radiance[4, :, :, 1])
    assert part.header["slfcl_m1"] == 3 and part.header["slfcl_atlas_cols"] == 4
    assert ch["A"].pixels[s.texels[2, 0] * 3, s.texels[2, 1] * 5] == 0  # masked texel


def test_npy_one_object_radiance_only(tmp_path, rng):
    s = _slf(rng)
    io.save_slfs(tmp_path / "x.npy", {"obj": s})
    back = io.load_slfs(tmp_path / "x.npy")
    assert np.array_equal(back["x"].radiance, s.radiance)
    with pytest.raises(ValueError, match="one SLF"):
        io.save_slfs(tmp_path / "y.npy", {"a": s, "b": s})
    assert not (tmp_path / "y.npy").exists()


def test_bad_files(tmp_path, rng):
    with pytest.raises(ValueError, match="no such file"):
        io.load_slfs(tmp_path / "missing.exr")
    bad = tmp_path / "bad.exr"
    bad.write_bytes(b"not an exr at all")
    with pytest.raises(ValueError, match="bad.exr.*OpenEXR"):
        io.load_slfs(bad)
    with pytest.raises(ValueError, match="unknown SLF file type"):
        io.save_slfs(tmp_path / "x.txt", {"a": _slf(rng)})
    # A valid EXR that is not an SLF.
    io.save_frame(tmp_path / "frame.exr", rng.random((4, 5, 3)))
    with pytest.raises(ValueError, match="slfcl_m1"):
        io.load_slfs(tmp_path / "frame.exr")
    with pytest.raises(ValueError, match="not a G-buffer"):
        io.load_gbuffer(tmp_path / "frame.exr")
    bad_npz = tmp_path / "b.npz"
    np.savez(bad_npz, x=np.zeros(3))
    with pytest.raises(ValueError, match="names"):
        io.load_slfs(bad_npz)


def test_duplicate_texels_rejected(tmp_path, rng):
    s = SurfaceLightField(rng.random((2, 2, 2, 3)).astype(np.float32), np.array([[0, 1], [0, 1]]), (1, 2))
    with pytest.raises(ValueError, match="share atlas position"):
        io.save_slfs(tmp_path / "d.exr", {"a": s})
    assert not list(tmp_path.iterdir())


def test_atomic_write_keeps_old_file(tmp_path, rng, monkeypatch):
    p = tmp_path / "s.exr"
    io.save_slfs(p, {"a": _slf(rng)})
    before = p.read_bytes()
    import OpenEXR

    def boom(self, path):
        open(path, "wb").write(b"partial")
        raise RuntimeError("disk full")

    monkeypatch.setattr(OpenEXR.File, "write", boom)
    with pytest.raises(RuntimeError, match="disk full"):
        io.save_slfs(p, {"b": _slf(rng)})
    assert p.read_bytes() == before
    assert [f.name for f in tmp_path.iterdir()] == ["s.exr"]


def test_gbuffer_round_trip(tmp_path, rng):
    h, w = 5, 7
    oi = rng.integers(-1, 3, (h, w))
    gb = GBuffer(oi, rng.random((h, w, 2)), rng.normal(size=(h, w, 3)), ["a", "b", "c"], {"fov": 40.0, "width": w})
    io.save_gbuffer(tmp_path / "g.exr", gb)
    back = io.load_gbuffer(tmp_path / "g.exr")
    assert np.array_equal(back.object_index, gb.object_index) and back.object_index.dtype == np.int32
    assert np.array_equal(back.uv, gb.uv) and np.array_equal(back.view_dir, gb.view_dir)
    assert back.objects == gb.objects and back.camera == gb.camera


def test_gbuffer_validation():
    z2, z3 = np.zeros((2, 2, 2)), np.zeros((2, 2, 3))
    with pytest.raises(ValueError, match="outside"):
        GBuffer(np.full((2, 2), 1), z2, z3, ["a"])
    with pytest.raises(ValueError, match="uv must have shape"):
        GBuffer(np.zeros((2, 2)), np.zeros((2, 3, 2)), z3, ["a"])
    bad = z3.copy()
    bad[1, 1] = np.nan
    with pytest.raises(ValueError, match="row 1, col 1"):
        GBuffer(np.zeros((2, 2)), z2, bad, ["a"])


def test_frame_exr_and_png(tmp_path, rng):
    rgb = (rng.random((6, 9, 3)) * 1e5).astype(np.float32)
    png = io.save_frame(tmp_path / "f.exr", rgb, exposure=1e-5)
    assert np.array_equal(io.load_frame(tmp_path / "f.exr"), rgb)
    data = png.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    import zlib
    import struct
    w, h = struct.unpack(">II", data[16:24])
    assert (w, h) == (9, 6)
    idat = data[data.index(b"IDAT") + 4:data.index(b"IEND") - 8]
    raw = np.frombuffer(zlib.decompress(idat), np.uint8).reshape(6, 1 + 9 * 3)
    from slfcl.metrics import tonemap, to_uint8
    assert np.array_equal(raw[:, 1:].reshape(6, 9, 3), to_uint8(tonemap(rgb, 1e-5)))
    with pytest.raises(ValueError, match="shape"):
        io.save_frame(tmp_path / "g.exr", rgb[..., :2])
    assert not (tmp_path / "g.exr").exists()
