"""EOB over blocks of neighbouring texels: the spatial mode of the light field.

The 2D exemplars code each texel's HRDF alone. Neighbouring texels of an atlas see nearly the same
light, so their HRDFs are nearly the same, and each pays again for what the last one coded. This
stage adds the atlas's two spatial dimensions to the basis (after the multidimensional dictionary
ensembles of Miandji, Hajisharif and Unger, ACM TOG 2019): the valid texels are grouped into
atlas-aligned b x b blocks, and an orthonormal spatial basis P (b^2 x b^2) turns each block's b^2
HRDFs into b^2 *bands*, band q = sum_p P[p, q] Y_p (Y: the radiance in the transfer's domain).
The bands are coded by the 2D pipeline as if they were texels, so a texel's HRDF is

    Y(x, y, xi1, xi2) = sum_q P[p(x, y), q] sum_t U_q[xi1, r_t] s_t V_q[xi2, c_t],

the sum over sparse coefficients of products of one spatial and two angular factors. Band 0 of a
smooth block carries nearly all of it; the other bands are small differences, which cost few or no
coefficients.

Layout (:func:`layout`, derived from the file's geometry alone, so only b and P are stored): a block
is the square of rows b i .. b i + b - 1 and columns b j .. b j + b - 1 of the atlas when all its
b^2 texels are valid; blocks in the atlas's raster order, each texel p = (row mod b) b + (col mod b)
of its block. Every other valid texel (an atlas border, a chart's edge, next to a masked texel) is
coded alone. Coded rows: the blocks' bands (row k b^2 + q: band q of block k), then the lone
texels in the order of the valid texels. A block that straddles two charts is coded correctly, only
less compactly (the atlas does not say where charts end).

Under a noise support the Wiener gain of a band pools the same band of the neighbouring blocks, as a
texel's pools its atlas neighbours (:func:`band_planes` lays the coded rows out so that the 2D
pipeline's neighbour table finds them; docs/eob.md has the figures).

P is the Karhunen-Loeve basis of the object's blocks (eigenvectors of the b^2 x b^2 Gram matrix of
their texels, by decreasing energy; each column's sign makes its sum >= 0), stored as float32 and
used as stored. Orthonormal: the bands hold the texels' energy and their coding errors are the
texels' (Parseval), so the tolerance, the rate-distortion allocation and the noise support work on
bands unchanged; band q's noise is sum_p P[p, q]^2 var_p (independent cells).

In memory only (a chunked encode refuses b > 1), "rd" allocation only. The renderer shades such a
file from its codes (:class:`slfcl.eob.codec.EOBSegments`: per texel the sum over its block's bands,
y = sum_q P[p, q] y_q, each band a texel's sum over its coefficients, then the transfer back), and
so does the browser viewer (eob.glsl's SEGMENTS).
"""
from __future__ import annotations

import math

import numpy as np

from .. import container, kernels, transfer
from ..chunked import MemorySource
from ..container import FormatError
from ..layout import as_slf, geometry_of, section

MAX_BLOCK = 8
POOL_BANDS = True             # the Wiener gain of a band pools the same band of the neighbouring blocks
AUTO_BLOCKS = (1, 2, 4)       # block="auto": each coded at the tolerance, the smallest file kept


def layout(texels: np.ndarray, atlas_shape, b: int) -> tuple[np.ndarray, np.ndarray]:
    """(members, alone) of the valid texels' atlas positions ``texels`` (nv, 2): ``members``
    (n_blocks, b^2) int64, the rows of ``texels`` of each block, texel p of the block in column p;
    ``alone`` (n_alone,) int64, the rows coded alone, increasing."""
    texels = np.asarray(texels, np.int64).reshape(-1, 2)
    nv = len(texels)
    if b == 1 or nv == 0:
        return np.zeros((0, b * b), np.int64), np.arange(nv, dtype=np.int64)
    cols_b = -(-int(atlas_shape[1]) // b)
    cell = (texels[:, 0] // b) * cols_b + texels[:, 1] // b
    local = (texels[:, 0] % b) * b + texels[:, 1] % b
    order = np.lexsort((local, cell))                 # by block, then by place in the block
    cells, first, size = np.unique(cell[order], return_index=True, return_counts=True)
    full = size == b * b
    members = order[first[full, None] + np.arange(b * b)[None, :]] if full.any() else np.zeros((0, b * b), np.int64)
    alone = np.ones(nv, bool)
    alone[members.ravel()] = False
    return members.astype(np.int64), np.flatnonzero(alone).astype(np.int64)


def spatial_basis(Y: np.ndarray, members: np.ndarray) -> np.ndarray:
    """The Karhunen-Loeve basis (b^2, b^2) float64 of the blocks of ``Y`` (nv, D): columns by
    decreasing energy, each signed so its sum is >= 0 (no blocks: the identity)."""
    bb = members.shape[1]
    if len(members) == 0:
        return np.eye(bb)
    X = np.asarray(Y, np.float64)[members]                       # (n_blocks, bb, D)
    scale = float(np.max(np.abs(X))) or 1.0                      # HDR: the Gram in range
    G = np.einsum("kpd,kqd->pq", X / scale, X / scale)
    w, P = np.linalg.eigh((G + G.T) / 2)
    P = P[:, np.argsort(-w, kind="stable")]
    sign = np.where(P.sum(axis=0) < 0, -1.0, 1.0)
    return P * sign


def forward(Y: np.ndarray, members: np.ndarray, alone: np.ndarray, P: np.ndarray) -> np.ndarray:
    """The coded rows (nv, ...) float64 of the valid texels' values ``Y`` (nv, ...): each block's
    bands Z_q = sum_p P[p, q] Y_p, then the lone texels."""
    Y = np.asarray(Y, np.float64)
    nb, bb = members.shape
    flat = Y.reshape(len(Y), -1)
    out = np.empty_like(flat)
    out[:nb * bb] = np.einsum("pq,kpd->kqd", np.asarray(P, np.float64), flat[members]).reshape(nb * bb, flat.shape[1])
    out[nb * bb:] = flat[alone]
    return out.reshape(Y.shape)


def inverse(Z: np.ndarray, members: np.ndarray, alone: np.ndarray, P: np.ndarray) -> np.ndarray:
    """The valid texels' values (nv, ...) float64 of coded rows ``Z``: Y_p = sum_q P[p, q] Z_q per
    block (the float64 twin of :func:`slfcl.kernels.unblock`'s scatter), lone texels as coded."""
    Z = np.asarray(Z, np.float64)
    nb, bb = members.shape
    flat = Z.reshape(len(Z), -1)
    out = np.empty_like(flat)
    out[members.ravel()] = np.einsum("pq,kqd->kpd", np.asarray(P, np.float64),
                                     flat[:nb * bb].reshape(nb, bb, flat.shape[1])).reshape(nb * bb, flat.shape[1])
    out[alone] = flat[nb * bb:]
    return out.reshape(Z.shape)


def unblock(Z: np.ndarray, members: np.ndarray, alone: np.ndarray, P: np.ndarray, runtime=None) -> np.ndarray:
    """:func:`inverse` on the device (blocks.cl), float32: the decoder's pass."""
    Z = np.ascontiguousarray(Z, np.float32)
    nb, bb = members.shape
    flat = Z.reshape(len(Z), -1)
    out = np.empty_like(flat)
    if nb:
        out[members.ravel()] = kernels.unblock(flat[:nb * bb], P, runtime=runtime)
    out[alone] = flat[nb * bb:]
    return out.reshape(Z.shape)


def band_planes(texels: np.ndarray, members: np.ndarray, alone: np.ndarray, b: int, gap: int = 3) -> np.ndarray:
    """(rows, 2) int64 atlas coordinates of the coded rows for the neighbour pooling: band q of the
    block at block cell (i, j) at (q (I + gap) + i, j), the lone texels at their own atlas places in
    a plane after the bands' (I: the block rows), so that rows next to each other are the same band
    of neighbouring blocks, or neighbouring lone texels; ``gap`` rows keep the planes apart."""
    texels = np.asarray(texels, np.int64).reshape(-1, 2)
    nb, bb = members.shape
    cell = texels[members[:, 0]] // b if nb else np.zeros((0, 2), np.int64)
    plane = int(cell[:, 0].max(initial=-1)) + 1 + gap
    q = np.tile(np.arange(bb), nb)
    out = np.empty((nb * bb + len(alone), 2), np.int64)
    out[:nb * bb, 0] = q * plane + np.repeat(cell[:, 0], bb)
    out[:nb * bb, 1] = np.repeat(cell[:, 1], bb)
    out[nb * bb:] = texels[alone] + np.array([bb * plane, 0])
    return out


def variance(var: np.ndarray, members: np.ndarray, alone: np.ndarray, P: np.ndarray) -> np.ndarray:
    """Each coded row's per-cell noise variance: sum_p P[p, q]^2 var_p (independent cells)."""
    return np.maximum(forward(var, members, alone, np.asarray(P, np.float64) ** 2), 0.0)


def bound(row_bound: np.ndarray, members: np.ndarray, alone: np.ndarray, P: np.ndarray) -> np.ndarray:
    """A bound (nv,) on each texel's |Y| from bounds on its coded rows' |Z|: sum_q |P[p, q]| bound_q."""
    row_bound = np.asarray(row_bound, np.float64)
    nb, bb = members.shape
    out = np.empty(len(row_bound))
    with np.errstate(over="ignore", invalid="ignore"):
        out[members.ravel()] = (row_bound[:nb * bb].reshape(nb, bb) @ np.abs(np.asarray(P, np.float64)).T).ravel()
    out[alone] = row_bound[nb * bb:]
    return out


class CodedRows(MemorySource):
    """The coded rows as the 2D pipeline's source (MemorySource's reads): one row of "texels", all
    valid, values signed (bands are differences); ``signed`` tells the pipeline's checks so. With
    ``coords`` (:func:`band_planes`) the rows have atlas places whose neighbours are the Wiener
    gain's to pool (``atlas``); without, all lie in one row and none is pooled."""
    signed = True

    def __init__(self, Z: np.ndarray, var: np.ndarray | None, name: str, mapping: str, coords=None):
        n = len(Z)
        self.atlas = coords is not None
        rows = np.stack([np.zeros(n, np.int64), np.arange(n)], axis=1) if coords is None else np.asarray(coords)
        self.slf = _Rows(np.ascontiguousarray(Z, np.float32), None if var is None else
                         np.ascontiguousarray(var, np.float32), np.ones(n, bool), rows.astype(np.int32))
        self.shape = tuple(Z.shape)
        self.atlas_shape = (1, max(n, 1)) if coords is None else (int(rows[:, 0].max(initial=0)) + 1,
                                                                   int(rows[:, 1].max(initial=0)) + 1)
        self.mapping, self.name = mapping, name
        self.has_variance = var is not None
        self.path = f"the coded rows of {name!r}" if name else "the coded rows"


class _Rows:
    def __init__(self, radiance, variance, mask, texels):
        self.radiance, self.variance, self.mask, self.texels = radiance, variance, mask, texels
        self.nbytes = radiance.nbytes


def check(codec, streaming: bool = False) -> None:
    """ValueError where a codec's settings cannot code blocks (b > 1 or "auto")."""
    if codec.block == 1:
        return
    if streaming:
        raise ValueError(f"block = {codec.block} needs the light field in memory: encode_chunked codes texels alone "
                         "(block = 1)")
    if codec.threshold != "rd":
        raise ValueError(f"block = {codec.block} needs threshold='rd' (a per-HRDF threshold would apply to bands, "
                         f"not texels), got {codec.threshold!r}")
    if codec.weight != "none":
        raise ValueError(f"block = {codec.block} needs weight='none' (bands mix texels of different tone-map "
                         f"weights), got {codec.weight!r}")
    if codec.feature == "log":
        raise ValueError(f"block = {codec.block} cannot cluster on feature='log' (bands are signed)")


def _key(codec) -> tuple:
    """What the coded rows depend on besides the SLF."""
    return codec.block, codec.gamma, codec.noise


def prepare(slf, codec) -> dict:
    """The coded rows of a (validated) SLF at ``codec``'s block size and transfer, with what the
    file needs."""
    b = codec.block
    mask = slf.mask
    H = slf.radiance[mask].astype(np.float64)
    # The transfer's offset as the 2D pipeline sets it (the valid radiance's mean, summed exactly).
    mean = math.fsum(H.sum(axis=(1, 2, 3))) / max(H.size, 1)
    offset = transfer.offset_for(np.array([mean])) if codec.gamma < 1 else 0.0
    Y = transfer.forward(H, codec.gamma, offset)
    members, alone = layout(slf.texels[mask], slf.atlas_shape, b)
    P = spatial_basis(Y.reshape(len(Y), -1), members).astype(np.float32)      # coded as stored
    Z = forward(Y, members, alone, P)
    var = None
    if slf.variance is not None and codec.noise in ("variance", "auto"):
        var = variance(transfer.variance(slf.variance[mask], H, codec.gamma, offset), members, alone, P)
    coords = band_planes(slf.texels[mask], members, alone, b) if POOL_BANDS else None
    return {"rows": CodedRows(Z, var, slf.name, slf.mapping, coords), "P": P, "members": members, "alone": alone,
            "transfer": (codec.gamma, offset), "key": _key(codec)}


def rewrap(data: bytes, slf, codec, prep) -> bytes:
    """The 2D pipeline's file of the coded rows (all valid, in one row: no geometry sections, and
    no transfer: gamma 1) made the (validated) SLF's file: its geometry, transfer, codec settings
    and the blocks (header field ``blocks``, section ``block_basis``)."""
    header, sections = container.unpack(data)
    geo_header, geo_sections = geometry_of(slf.radiance.shape, slf.mask, slf.texels, slf.atlas_shape, slf.mapping,
                                           slf.name)
    header.update(geo_header)
    header["codec"] = codec.get_config()
    gamma, offset = prep["transfer"]
    if gamma < 1:
        header["transfer"] = transfer.to_header(gamma, offset)
    header["blocks"] = {"size": codec.block, "count": int(len(prep["members"]))}
    for name in ("mask", "texels"):           # the coded rows' own layout is not the file's
        sections.pop(name, None)
    sections.update(geo_sections)
    sections["band_count"] = sections.pop("count")      # format.read_codes says why
    sections["block_basis"] = prep["P"]
    return container.pack(header, sections)


def from_file(header: dict, sections: dict, geometry: dict):
    """(members, alone, P) of a file with blocks, None without (every texel coded alone); FormatError
    where the header, the basis or the layout the geometry gives disagree."""
    spec = header.get("blocks")
    if spec is None:
        return None
    if not isinstance(spec, dict) or set(spec) != {"size", "count"} or \
            not all(isinstance(spec[k], int) and not isinstance(spec[k], bool) for k in spec) or \
            not 2 <= spec["size"] <= MAX_BLOCK:
        raise FormatError(f"header field 'blocks' = {spec!r} must be {{'size': 2..{MAX_BLOCK}, 'count': int}}")
    b = spec["size"]
    P = section(sections, "block_basis", np.float32, (b * b, b * b))
    if not np.all(np.isfinite(P)):
        raise FormatError("section 'block_basis' holds non-finite values")
    mask = geometry["mask"]
    texels = geometry["texels"]
    if texels is None:
        texels = np.stack(np.divmod(np.arange(len(mask)), geometry["atlas_shape"][1]), axis=1)
    members, alone = layout(texels[mask], geometry["atlas_shape"], b)
    if len(members) != spec["count"]:
        raise FormatError(f"header field 'blocks' counts {spec['count']} blocks, the geometry makes {len(members)}")
    return members, alone, P


def _with(codec, **changes):
    """A copy of ``codec`` with ``changes`` to its settings."""
    config = codec.get_config()
    config.pop("id", None)
    return type(codec)(**{**config, **changes})


def encode(slf, codec, device=None, progress=None, state=None) -> bytes:
    """The file of an SLF at ``codec.block`` (b > 1: its coded rows through the 2D pipeline at
    gamma 1, they are in the transfer's domain already, the file rewrapped; "auto": each of
    :data:`AUTO_BLOCKS` at the tolerance, the smallest file kept). ``state``: a :class:`Trials`
    of the same SLF."""
    from . import encoder
    check(codec)
    slf = as_slf(slf) if state is None else state.slf
    best, tried = None, {}
    sizes = (codec.block,) if codec.block != "auto" else \
        [b for b in AUTO_BLOCKS if b == 1 or len(layout(slf.texels[slf.mask], slf.atlas_shape, b)[0])]
    for b in sizes:        # "auto" leaves out a size whose layout makes no block: it would code every texel alone
        one = _with(codec, block=b) if codec.block == "auto" else codec
        if b == 1:
            data = encoder.encode_memory(slf, one, device, progress, state.plain() if state is not None else None)
        else:
            prep = state.prepared(one) if state is not None else prepare(slf, one)
            inner = _with(one, block=1, gamma=1.0)
            data = encoder.encode_memory(None, inner, device, progress,
                                         state.inners[prep["key"]] if state is not None else None, src=prep["rows"])
            one.stats_ = {**inner.stats_, "blocks": int(len(prep["members"])), "alone": int(len(prep["alone"])),
                          "raw_bytes": slf.nbytes}
            data = rewrap(data, slf, one, prep)
        tried[b] = len(data)
        if best is None or len(data) < len(best[0]):
            best = (data, one.stats_)
    codec.stats_ = {**best[1], "block": min(tried, key=tried.get), "blocks_tried": tried}
    return best[0]


class Trials:
    """A rate search's shared state for a codec with blocks (or "auto"): per block size the coded
    rows made once and the 2D pipeline's :class:`slfcl.eob.encoder.Trials` over them (b = 1:
    over the SLF itself)."""

    def __init__(self, slf, device=None):
        self.slf, self.device, self.preps, self.inners = as_slf(slf), device, {}, {}

    def prepared(self, codec) -> dict:
        from . import encoder
        key = _key(codec)
        if key not in self.preps:
            self.preps[key] = prepare(self.slf, codec)
            self.inners[key] = encoder.Trials(self.preps[key]["rows"], self.device)
        return self.preps[key]

    def plain(self):
        from . import encoder
        if 1 not in self.inners:
            self.inners[1] = encoder.Trials(self.slf, self.device)
        return self.inners[1]

    def encode(self, codec) -> bytes:
        return encode(self.slf, codec, self.device, False, self)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        for inner in self.inners.values():
            inner.__exit__(*exc)
