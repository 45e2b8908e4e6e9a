"""What every registered codec promises, one test per promise parametrised over the registry (a
codec registered later is covered once it has a small configuration here): configs round-trip
through JSON and compare by value; damaged files raise FormatError."""
import json

import numpy as np
import pytest

import slfcl
from slfcl import codecs
from slfcl.synthetic import glossy_slf

pytestmark = pytest.mark.usefixtures("one_blas_thread")

# Small, fast, non-default configurations (they differ from each class's defaults).
SMALL = {"eob": {"n_clusters": 3, "n_exemplars": 2, "train_sparsity": 4, "max_iter": 2, "tolerance": 0.02,
                 "threshold": "absolute"},
         "cpca": {"n_clusters": 3, "n_components": 2.5, "iterations": 1},
         "sh": {"order": 2.4, "regularization": 1e-3},
         "ksvd": {"n_atoms": 24, "sparsity": 4, "tolerance": 0.1, "ksvd_iter": 1, "max_coefs": 7}}
REGISTERED = sorted(codecs._REGISTRY)


@pytest.fixture(scope="module")
def slf():
    return glossy_slf(rows=11, cols=13, m1=6, m2=7, seed=5, invalid_fraction=0.1, black_fraction=0.05)


def test_every_registered_codec_is_covered():
    assert set(SMALL) == set(REGISTERED), "give each registered codec a small configuration in SMALL"


@pytest.mark.parametrize("cid", REGISTERED)
def test_config_round_trip_and_equality(cid):
    codec = slfcl.get_codec({"id": cid, **SMALL[cid]})
    cfg = json.loads(json.dumps(codec.get_config()))
    assert cfg["id"] == cid and slfcl.get_codec(cfg) == codec and type(codec).from_config(cfg) == codec
    assert codec != type(codec)() and hash(slfcl.get_codec(cfg)) == hash(codec)
    with pytest.raises(ValueError, match="no parameter"):
        type(codec).from_config({**cfg, "bogus": 1})


def test_unknown_codec_id():
    with pytest.raises(ValueError, match="unknown codec"):
        slfcl.get_codec({"id": "nope"})


@pytest.mark.parametrize("cid", REGISTERED)
def test_format_errors_on_damage(runtime, slf, rng, cid):
    data = slfcl.get_codec({"id": cid, **SMALL[cid]}).encode(slf, progress=False)
    good = slfcl.decode(data).radiance
    for cut in (0, 7, 41, len(data) // 3, len(data) // 2, len(data) - 1):
        with pytest.raises(slfcl.FormatError):
            slfcl.decode(data[:cut])
    for pos in rng.choice(len(data), 40, replace=False):
        bad = bytearray(data)
        bad[pos] ^= 1 << int(rng.integers(8))
        try:
            back = slfcl.decode(bytes(bad))
        except slfcl.FormatError:
            continue
        assert np.array_equal(back.radiance, good)       # only padding may change unnoticed
