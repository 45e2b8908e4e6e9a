"""What a file can make the reader allocate: a forged but valid header declaring a huge,
all-invalid light field is refused before allocation; the limit is the caller's to raise;
scene files decode one object at a time."""
import tracemalloc

import numpy as np
import pytest

import slfcl
from slfcl import container, layout
from slfcl.container import FormatError
from slfcl.scene import decode_scene, iter_scene, pack_scene
from slfcl.synthetic import glossy_slf


def forged_all_invalid(n_texels, atlas, m=16):
    """A valid EOB file (checksums and all) whose header declares ``n_texels`` texels, none valid."""
    slf = glossy_slf(rows=4, cols=4, m1=m, m2=m)
    header, sections = container.unpack(slfcl.EOBCodec(n_clusters=1, n_exemplars=1, max_iter=0).encode(slf, progress=False))
    header.update(n_texels=int(n_texels), atlas_shape=list(atlas))
    bases = ("U", "V", "basis_step", "shared_dct", "coef_delta")   # per exemplar or position, not per texel: kept
    # (coef_zz and coef_dz are (C, total), coef_map (m1 m2, texels / 8): emptied along their second axis)
    sections = {k: v[:, :0] if k in ("coef_zz", "coef_dz", "coef_map") else v[:0] for k, v in sections.items() if k not in bases} \
        | {k: sections[k] for k in bases if k in sections}
    sections["mask"] = np.zeros((n_texels + 7) // 8, np.uint8)
    return container.pack(header, sections)


def test_forged_huge_header_is_refused_before_allocation():
    data = forged_all_invalid(1 << 26, (4096, 16384))          # 64 Mi texels of 16x16x3: 192 GiB decoded
    assert len(data) < 64 << 10                   # the file itself is small
    tracemalloc.start()
    try:
        with pytest.raises(FormatError, match=r"above the limit .*MAX_DECODED_BYTES"):
            slfcl.decode(data)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 64 << 20, peak                  # the mask's 8 MiB and the file, not 192 GiB
    from slfcl.render import Renderer
    with pytest.raises(FormatError, match="MAX_DECODED_BYTES"):
        Renderer({"o": data})


def test_the_limit_is_the_callers_to_raise(monkeypatch):
    data = forged_all_invalid(5003, (1, 5003))             # 5003 texels of 16x16x3: 15 MiB decoded
    monkeypatch.setattr(layout, "MAX_DECODED_BYTES", 10 << 20)
    with pytest.raises(FormatError, match="5003 texels"):
        slfcl.decode(data)
    monkeypatch.setattr(layout, "MAX_DECODED_BYTES", 20 << 20)
    back = slfcl.decode(data)
    assert back.n_texels == 5003 and back.n_valid == 0 and not back.radiance.any()


def test_scene_files_decode_one_object_at_a_time():
    codec = slfcl.EOBCodec(n_clusters=2, n_exemplars=2, max_iter=1)
    parts = {name: codec.encode(glossy_slf(rows=r, cols=7, m1=8, m2=8), progress=False)
             for name, r in (("a", 3), ("b", 5))}
    data = pack_scene(parts)
    it = iter_scene(data)
    name, first = next(it)                        # decoded before the second object is touched
    assert name == "a" and first.n_texels == 21
    whole = decode_scene(data)
    assert list(whole) == ["a", "b"]
    for (n, s), (m, t) in zip([("a", first), *it], whole.items()):
        assert n == m and np.array_equal(s.radiance, t.radiance)
