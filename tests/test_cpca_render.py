"""cpca_shade.cl against its float64 twin, and against the raw-SLF shader on the decoded SLF."""
import numpy as np
import pytest

import slfcl
from slfcl import container
from slfcl.baselines import CPCACodec
from slfcl.render import Renderer
from slfcl.synthetic import glossy_slf


def cpca_renderer(objects, device):
    """The Renderer of objects that must all be CPCA files (the tests below compare CPCA's shader)."""
    r = Renderer(objects, device=device)
    assert r.codec_id == "cpca", r.codec_id
    return r


def rel(a, b):
    return np.linalg.norm(np.asarray(a, np.float64) - b) / max(np.linalg.norm(b), 1e-300)


@pytest.fixture(scope="module")
def scene():
    a = glossy_slf(13, 17, 7, 9, seed=1, invalid_fraction=0.25)
    b = glossy_slf(5, 3, 7, 9, seed=2, invalid_fraction=0.1)
    return {"big": a, "small": b}


CODECS = [CPCACodec(n_clusters=3, n_components=2, allocation="uniform", iterations=1),
          CPCACodec(n_clusters=5, n_components=0.6, allocation="greedy"),       # greedy: some clusters get no component
          CPCACodec(n_clusters=2, n_components=9, iterations=0)]


@pytest.mark.parametrize("h,w", [(37, 53), (1, 1), (61, 7)])
@pytest.mark.parametrize("ci", range(len(CODECS)))
def test_shade_cpca_matches_twin(runtime, rng, scene, h, w, ci, random_gbuffer):
    enc = {k: CODECS[ci].encode(v) for k, v in scene.items()}
    r = cpca_renderer(enc, device=runtime)
    gb = random_gbuffer(rng, h, w, list(scene))
    img = r.render(gb)
    ref = r.reference(gb)
    assert img.shape == (h, w, 3) and img.dtype == np.float32 and np.all(np.isfinite(img))
    assert np.all(img[gb.object_index < 0] == 0) and np.all(img >= 0)
    # Relative to the twin; where the twin is all zero (a 1x1 view of background) the image must be too.
    assert np.linalg.norm(img - ref) <= 1e-5 * np.linalg.norm(ref), rel(img, ref)
    # a frame of background alone launches nothing (the passes run over the object pixels)
    assert (r.timing["kernel_ms"] > 0) == bool(np.any(gb.object_index >= 0))
    assert r.timing["wall_ms"] >= r.timing["kernel_ms"]


def test_greedy_allocation_left_clusters_without_components(scene):
    """The second codec above really exercises q = 0 texels (mean only) beside q > 0 ones."""
    q = CPCACodec.shading_tables(*CPCACodec.parts(CODECS[1].encode(scene["big"])))["records"][:, 2]
    assert (q == 0).any() and (q > 0).any()


@pytest.mark.parametrize("ci", range(len(CODECS)))
def test_cpca_render_equals_raw_render_of_decoded_slf(runtime, rng, scene, ci, random_gbuffer):
    enc = {k: CODECS[ci].encode(v) for k, v in scene.items()}
    dec = {k: slfcl.decode(v) for k, v in enc.items()}
    gb = random_gbuffer(rng, 43, 47, list(scene))
    a = cpca_renderer(enc, device=runtime).render(gb)
    b = Renderer(dec, device=runtime).render(gb)
    assert rel(a, b) <= 1e-5


def test_single_channel_and_specialisation(runtime, rng, random_gbuffer):
    """NC = 1 builds and matches its twin; scenes of other shapes get kernels of their own."""
    s1 = glossy_slf(6, 7, 5, 4, channels=1, seed=3, invalid_fraction=0.2)
    s3 = glossy_slf(6, 7, 4, 6, seed=3)
    r1 = cpca_renderer({"o": CPCACodec(n_clusters=2, n_components=3).encode(s1)}, device=runtime)
    r3 = cpca_renderer({"o": CPCACodec(n_clusters=2, n_components=3).encode(s3)}, device=runtime)
    assert r1.kernel is not r3.kernel
    gb = random_gbuffer(rng, 19, 23, ["o"])
    img = r1.render(gb)
    assert img.shape == (19, 23, 1)
    assert rel(img, r1.reference(gb)) <= 1e-5
    assert rel(r3.render(gb), r3.reference(gb)) <= 1e-5


def test_rejects_other_inputs(runtime, scene):
    """One scene, one codec and one shape: CPCA files mixed with an EOB file or with uncompressed
    SLFs are refused, and so is an empty scene."""
    cpca = CPCACodec(n_clusters=2).encode(scene["small"])
    eob = slfcl.EOBCodec(n_clusters=2, n_exemplars=2, train_sparsity=4, max_iter=1).encode(scene["small"], progress=False)
    assert Renderer({"o": eob}, device=runtime).codec_id == "eob"
    with pytest.raises(ValueError, match="one codec: the objects hold cpca, eob"):
        Renderer({"a": cpca, "b": eob}, device=runtime)
    with pytest.raises(ValueError, match="not both"):
        Renderer({"a": cpca, "b": scene["small"]}, device=runtime)
    with pytest.raises(ValueError, match="at least one"):
        Renderer({}, device=runtime)
    other = glossy_slf(3, 3, 4, 4)
    with pytest.raises(ValueError, match="one scene, one shape"):
        Renderer({"a": cpca, "b": CPCACodec(n_clusters=2).encode(other)}, device=runtime)


def test_damaged_tables_raise_format_error(runtime, scene):
    data = CPCACodec(n_clusters=3, n_components=2, allocation="greedy").encode(scene["big"])
    header, sections = container.unpack(data)
    bad = dict(sections, cluster=np.full_like(sections["cluster"], 7))
    with pytest.raises(slfcl.FormatError, match="cluster 7"):
        cpca_renderer({"o": container.pack(header, bad)}, device=runtime)
    bad = dict(sections, weight_exponent=np.full_like(sections["weight_exponent"], 127))
    bad["weight"] = np.full_like(sections["weight"], 60000)
    with pytest.raises(slfcl.FormatError, match="not finite"):
        cpca_renderer({"o": container.pack(header, bad)}, device=runtime)
    # Every table finite in float32, but mean + weight * component beyond it: the decode would
    # not be finite, so the renderer refuses too (it would shade inf pixels).
    bad = dict(sections, mean=np.full_like(sections["mean"], 60000), weight=np.full_like(sections["weight"], 60000),
               mean_exponent=np.full_like(sections["mean_exponent"], 112),
               weight_exponent=np.full_like(sections["weight_exponent"], 112))
    with pytest.raises(slfcl.FormatError, match="finite"):
        slfcl.decode(container.pack(header, bad))
    with pytest.raises(slfcl.FormatError, match="float32"):
        cpca_renderer({"o": container.pack(header, bad)}, device=runtime)
    bad = dict(sections)
    del bad["components"]
    with pytest.raises(slfcl.FormatError, match="components"):
        cpca_renderer({"o": container.pack(header, bad)}, device=runtime)


def test_cpca_files_declare_no_lod_bound(runtime, rng, scene):
    """CPCA's shader caps its weights (a level of detail), but the codec gives no bound on what
    that changes: asking for one is a ValueError naming the codec, not a KeyError of EOB's tables."""
    r = cpca_renderer({"o": CODECS[0].encode(scene["small"])}, device=runtime)
    with pytest.raises(ValueError, match="'cpca' files declare no bound"):
        r.lod_error_bound(1)
