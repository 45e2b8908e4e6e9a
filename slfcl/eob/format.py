"""EOB's file format: every section an EOB file holds, written (:func:`file_sections`) and read
back with its checks (:func:`read_codes`); docs/FORMAT.md describes the layout in words.

Sections: ``U``, ``V`` (the stored exemplars: zigzag integers with ``basis_step``, or float16 /
float32 in the version-1 layout), ``shared_dct`` (the DCT pair the decoder computes is used),
``exemplar``, ``count``, ``step`` per valid texel, and the coefficients: position-major
(``coef_map``, ``coef_delta``, ``coef_dz``, the default) or texel-major (``coef_idx`` with
``coef_val`` or ``coef_zz``, older files).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import transfer
from ..container import FormatError
from ..layout import geometry_from, section
from . import quant
from .train import dct_basis as _dct


@dataclass
class Codes:
    """Coefficients of every valid HRDF, texel-major."""
    exemplar: np.ndarray     # (n,) int64 global exemplar index (0 where count is 0)
    offset: np.ndarray       # (n + 1,) int64
    idx: np.ndarray          # (total,) uint16 packed r * m2 + c, increasing within an HRDF
    val: np.ndarray          # (total, C) float64
    residual: np.ndarray     # (n,) squared residual of the dropped coefficients

    @property
    def count(self) -> np.ndarray:
        return np.diff(self.offset)


@dataclass
class Bases:
    """Every exemplar pair at the precision the file stores it (index ``shared``: the DCT pair,
    which the decoder computes), with the per-exemplar step exponents of quantised bases."""
    U: np.ndarray                    # (E, m1, m1) float32
    V: np.ndarray                    # (E, m2, m2) float32
    shared: int
    basis_exp: np.ndarray | None     # (E,) int16, None: float bases (version-1 layout)
    basis_dtype: str = "auto"


# Zigzag (0, -1, 1, -2, ... -> 0, 1, 2, 3, ...): small magnitudes of either sign become small
# unsigned integers, so the high byte plane is almost all zeros and the low one carries no sign
# flips (docs/eob.md: what planar zigzag values save).

def zigzag(q: np.ndarray) -> np.ndarray:
    q = np.asarray(q, np.int32)
    return ((q << 1) ^ (q >> 31)).astype(np.uint16)


def unzigzag(z: np.ndarray) -> np.ndarray:
    z = np.asarray(z, np.int32)
    return ((z >> 1) ^ -(z & 1)).astype(np.int16)


# Position-major coefficients (the default layout) ------------------------------------------------
#
# Stored texel by texel, the values of one HRDF follow each other: a mix of every position's
# magnitudes, which zstd's per-block statistics see as one wide distribution. Stored position by
# position instead (all texels' coefficient at position j, then j + 1, ...), texels grouped by
# exemplar within a position, neighbouring texels' values at the same position follow each other:
# their differences are small, and the positions each texel keeps become one bit-plane per position.
# (docs/eob.md: what the layout saves.)

def exemplar_rank(exemplar: np.ndarray) -> np.ndarray:
    """(nv,) int64: each texel's place when the texels are ordered by exemplar (stable: by texel
    within an exemplar)."""
    order = np.argsort(np.asarray(exemplar), kind="stable")
    rank = np.empty(order.size, np.int64)
    rank[order] = np.arange(order.size)
    return rank


def pack_map(idx: np.ndarray, owner: np.ndarray, rank: np.ndarray, mm: int) -> np.ndarray:
    """uint8 (mm, ceil(nv / 8)): row j holds, bit-packed (np.packbits order: the first texel in the
    high bit), one bit per texel in exemplar order (``rank``), set where the texel keeps position j."""
    nv = rank.size
    out = np.zeros((mm, (nv + 7) // 8), np.uint8)
    r = rank[np.asarray(owner, np.int64)]
    np.bitwise_or.at(out, (np.asarray(idx, np.int64), r >> 3), (128 >> (r & 7)).astype(np.uint8))
    return out


def stream_order(idx: np.ndarray, owner: np.ndarray, rank: np.ndarray) -> np.ndarray:
    """Permutation of the coefficients (texel-major) into the stream: position, then exemplar
    order (``rank`` of the owner)."""
    return np.lexsort((rank[np.asarray(owner, np.int64)], np.asarray(idx, np.int64)))


def delta_runs(q: np.ndarray, new_run: np.ndarray) -> np.ndarray:
    """uint16 zigzag of each value minus the one before it in its run (the first of a run as it
    is), along the last axis, with int16 wrap-around: exact for every int16."""
    x = np.asarray(q, np.int32)
    d = x.copy()
    d[..., 1:] -= np.where(new_run[1:], 0, x[..., :-1])
    return zigzag(d.astype(np.int16))


def undelta_runs(z: np.ndarray, new_run: np.ndarray) -> np.ndarray:
    """int16 values back from :func:`delta_runs` (a cumulative sum within runs, mod 2^16)."""
    d = unzigzag(z).astype(np.int64)
    cs = np.cumsum(d, axis=-1)
    if cs.shape[-1] == 0:
        return cs.astype(np.int16)
    start = np.maximum.accumulate(np.where(new_run, np.arange(new_run.size), 0))
    return (cs - cs[..., start] + d[..., start]).astype(np.int16)


def _entropy_bits(z: np.ndarray, seg: np.ndarray, n_seg: int) -> np.ndarray:
    """(rows, n_seg) order-0 entropy in bits of each row's values within each segment."""
    out = np.zeros((z.shape[0], n_seg))
    for r in range(z.shape[0]):
        key, cnt = np.unique(seg * 65536 + z[r].astype(np.int64), return_counts=True)
        owner = key >> 16
        size = np.bincount(owner, cnt, minlength=n_seg)
        out[r] = np.bincount(owner, cnt * np.log2(size[owner] / cnt), minlength=n_seg)
    return out


def choose_deltas(q: np.ndarray, new_run: np.ndarray, seg: np.ndarray, n_seg: int) -> tuple[np.ndarray, np.ndarray]:
    """Per row (channel) and segment (position) of the stream, the run deltas where their order-0
    entropy is lower than that of the values themselves (smooth neighbours: deltas are small;
    noise: a difference of two noisy values is noisier than either). -> (uint8 (rows, n_seg) flags,
    the uint16 stream)."""
    raw, dz = zigzag(q), delta_runs(q, new_run)
    flags = (_entropy_bits(dz, seg, n_seg) < _entropy_bits(raw, seg, n_seg)).astype(np.uint8)
    return flags, np.where(flags[:, seg].astype(bool), dz, raw)


def pack_coefficients(idx, qval, count, exemplar, mm):
    """-> (``coef_map`` uint8 (mm, ceil(nv / 8)), ``coef_delta`` uint8 (C, mm), ``coef_dz`` uint16
    (C, total)) of texel-major coefficients: positions as bit-planes (:func:`pack_map`); values
    channel-planar in stream order (:func:`stream_order`), zigzag-coded, in the (channel, position)
    streams ``coef_delta`` flags each minus the previous one of the same position and exemplar
    (:func:`delta_runs`, :func:`choose_deltas`)."""
    count = np.asarray(count, np.int64)
    return pack_positions(idx, np.repeat(np.arange(count.size), count), qval, exemplar, mm)


def pack_positions(idx, owner, qval, exemplar, mm):
    """:func:`pack_coefficients` of coefficients given in any order, each with its position
    ``idx`` and valid-texel ``owner``."""
    owner = np.asarray(owner, np.int64)
    rank = exemplar_rank(exemplar)
    o = stream_order(idx, owner, rank)
    pos, ex = np.asarray(idx, np.int64)[o], np.asarray(exemplar, np.int64)[owner[o]]
    new_run = np.ones(o.size, bool)
    new_run[1:] = (pos[1:] != pos[:-1]) | (ex[1:] != ex[:-1])
    q = np.asarray(qval, np.int16)
    q = q.reshape(o.size, q.shape[-1] if q.ndim == 2 else 1)
    flags, dz = choose_deltas(q[o].T, new_run, pos, mm)
    return pack_map(idx, owner, rank, mm), flags, np.ascontiguousarray(dz)


def map_positions(bitmap, exemplar) -> tuple[np.ndarray, np.ndarray]:
    """(position, texel) of every coefficient a ``coef_map`` holds, in stream order."""
    bits = np.unpackbits(bitmap, axis=1, count=len(exemplar))
    pos, r = np.nonzero(bits)                       # position-major, exemplar order within: the stream
    return pos, np.argsort(np.asarray(exemplar), kind="stable")[r]


def unpack_values(pos, texel, flags, dz, exemplar):
    """Texel-major (idx uint16 (total,), values int16 (total, C)) from :func:`map_positions` and
    the value stream."""
    ex = np.asarray(exemplar, np.int64)[texel]
    new_run = np.ones(pos.size, bool)
    new_run[1:] = (pos[1:] != pos[:-1]) | (ex[1:] != ex[:-1])
    x = np.where(np.asarray(flags, bool)[:, pos], undelta_runs(dz, new_run), unzigzag(dz))   # (C, total), stream order
    back = np.lexsort((pos, texel))                 # texel-major, positions increasing
    return pos[back].astype(np.uint16), np.ascontiguousarray(x[:, back].T)



def used_columns(c: Codes, n_exemplars: int, m1: int, m2: int) -> tuple[np.ndarray, np.ndarray]:
    """(E, m1), (E, m2) bool: the columns of each exemplar's U and V some coefficient uses."""
    owner = np.repeat(c.exemplar, c.count)
    r, col = np.divmod(np.asarray(c.idx, np.int64), m2)
    used_u, used_v = np.zeros((n_exemplars, m1), bool), np.zeros((n_exemplars, m2), bool)
    used_u[owner, r] = True
    used_v[owner, col] = True
    return used_u, used_v


def file_sections(bases: Bases, c: Codes, qval, step, coefficients: bool = True, columns=None) -> dict:
    """The EOB sections of a coded object: stored exemplars renumbered in order, bases as int16
    with ``basis_step`` (then the shared DCT pair, when used, is not stored: the optional section
    ``shared_dct`` says that exemplar index E, one past the stored ones, names it) or as floats.
    Quantised bases store 0 in the columns no coefficient uses (:func:`used_columns`, or
    ``columns`` where the caller has them): the decoder never reads them, and zstd packs zeros.
    ``coefficients=False``: the position-major sections are None, for a caller that assembles
    them (the encoder, from its chunks)."""
    count = c.count
    used = np.unique(c.exemplar[count > 0])
    # Quantised bases (the new layout) leave the DCT pair to the decoder; float bases keep the
    # version-1 layout, where it is stored like any exemplar.
    implicit = bases.basis_exp is not None
    stored = used[used != bases.shared] if implicit else used
    dct_used = implicit and bool(np.any(used == bases.shared))
    remap = np.zeros(len(bases.U), np.int64)
    remap[stored] = np.arange(stored.size)
    if dct_used:
        remap[bases.shared] = stored.size
    if bases.basis_exp is not None:
        e = bases.basis_exp[stored]
        m1, m2 = bases.U.shape[1], bases.V.shape[1]
        used_u, used_v = used_columns(c, len(bases.U), m1, m2) if columns is None else columns
        U = zigzag(np.where(used_u[stored][:, None, :], quant.quantise_bases(bases.U[stored].astype(np.float64), e), 0))
        V = zigzag(np.where(used_v[stored][:, None, :], quant.quantise_bases(bases.V[stored].astype(np.float64), e), 0))
    else:
        dt = np.float16 if bases.basis_dtype == "float16" else np.float32
        U, V = bases.U[stored].astype(dt), bases.V[stored].astype(dt)
    out = {"U": U, "V": V}
    if bases.basis_exp is not None:
        out["basis_step"] = bases.basis_exp[stored].astype(np.int16)
    if dct_used:
        out["shared_dct"] = np.ones(1, np.uint8)
    exemplar = np.where(count > 0, remap[c.exemplar], 0).astype(np.uint16)
    out.update({"exemplar": exemplar, "count": count.astype(np.uint32), "step": step})
    if implicit:   # the new layout: position-major bit-planes and run deltas (pack_coefficients)
        m1, m2 = bases.U.shape[1], bases.V.shape[1]
        out["coef_map"], out["coef_delta"], out["coef_dz"] = \
            pack_coefficients(c.idx, qval, count, exemplar, m1 * m2) if coefficients else (None, None, None)
    else:
        out["coef_idx"] = c.idx.astype(np.uint16)
        out["coef_val"] = qval
    return out


def read_bases(sections: dict, m1: int, m2: int, section, FormatError):
    """float32 U (E', m1, m1), V (E', m2, m2) of an EOB file: float16/float32 sections (format v1)
    or zigzag-coded integers (uint16) with ``basis_step``, plus the DCT pair at index E when
    ``shared_dct`` is present."""
    a = sections.get("U")
    if "shared_dct" in sections and "basis_step" not in sections:
        raise FormatError("section 'shared_dct' belongs to the quantised-basis layout, which has 'basis_step'")
    dt = a.dtype if a is not None else np.dtype(np.float16)
    if dt not in (np.float16, np.float32, np.uint16):
        raise FormatError(f"section 'U' has dtype {dt}")
    U = section(sections, "U", dt, (-1, m1, m1))
    E = U.shape[0]
    V = section(sections, "V", dt, (E, m2, m2))
    if dt == np.uint16:
        e = section(sections, "basis_step", np.int16, (E,))
        if np.any(e > 0) or np.any(e < quant.BASIS_E_MIN):
            raise FormatError(f"section 'basis_step' holds an exponent outside [{quant.BASIS_E_MIN}, 0]")
        U = quant.dequantise_bases(unzigzag(U), e)
        V = quant.dequantise_bases(unzigzag(V), e)
    elif "basis_step" in sections:
        raise FormatError("section 'basis_step' given for float bases")
    U, V = U.astype(np.float32), V.astype(np.float32)
    if "shared_dct" in sections:
        flag = section(sections, "shared_dct", np.uint8, (1,))
        if int(flag[0]) != 1:
            raise FormatError(f"section 'shared_dct' is {int(flag[0])}, expected 1")
        U = np.concatenate([U, _dct(m1).astype(np.float32)[None]])
        V = np.concatenate([V, _dct(m2).astype(np.float32)[None]])
    return U, V


def read_coefficients(sections: dict, count, exemplar, mm: int, c: int, section, FormatError):
    """Texel-major (uint16 packed indices (total,), int16 values (total, C)) of an EOB file, in any
    of its layouts: ``coef_idx`` with ``coef_val`` (format v1, interleaved) or ``coef_zz`` (uint16
    zigzag, planar (C, total)); or ``coef_map``, ``coef_delta`` and ``coef_dz`` (position-major, see
    :func:`slfcl.pack_coefficients`), whose bit-planes must agree with ``count``."""
    total = int(np.sum(count, dtype=np.int64))
    if "coef_map" in sections:
        extra = [k for k in ("coef_idx", "coef_val", "coef_zz") if k in sections]
        if extra:
            raise FormatError(f"section 'coef_map' together with {extra}: a file holds one coefficient layout")
        nv = len(count)
        bitmap = section(sections, "coef_map", np.uint8, (mm, (nv + 7) // 8))
        if nv % 8 and np.any(bitmap[:, -1] & np.uint8((1 << (8 - nv % 8)) - 1)):
            raise FormatError(f"section 'coef_map' has bits set past the {nv} valid texels")
        pos, texel = map_positions(bitmap, exemplar)
        got = np.bincount(texel, minlength=nv)
        bad = np.flatnonzero(got != count)
        if bad.size:
            i = int(bad[0])
            raise FormatError(f"section 'coef_map' holds {int(got[i])} coefficients of valid texel {i}, "
                              f"section 'count' {int(count[i])}")
        flags = section(sections, "coef_delta", np.uint8, (c, mm))
        if np.any(flags > 1):
            raise FormatError("section 'coef_delta' holds a value other than 0 and 1")
        dz = section(sections, "coef_dz", np.uint16, (c, total))
        return unpack_values(pos, texel, flags, dz, exemplar)
    for k in ("coef_dz", "coef_delta"):
        if k in sections:
            raise FormatError(f"section {k!r} without 'coef_map'")
    idx = section(sections, "coef_idx", np.uint16, (total,))
    if "coef_zz" in sections:
        if "coef_val" in sections:
            raise FormatError("sections 'coef_val' and 'coef_zz' both present")
        return idx, unzigzag(section(sections, "coef_zz", np.uint16, (c, total))).T
    return idx, section(sections, "coef_val", np.int16, (total, c))


def read_codes(header, sections) -> dict:
    """The checked tables of an EOB file: geometry, bases U, V (float32), and per valid texel
    its exemplar, coefficient offsets, packed indices and dequantised values (float32)."""
    # A file of blocks (slfcl.eob.blocks) names its counts band_count: a reader that knows no
    # blocks refuses it ("section 'count' is missing") instead of decoding bands as texels.
    count_name = "band_count" if "blocks" in header else "count"
    geo = geometry_from(header, sections, per_texel=count_name)
    n, m1, m2, c = geo["shape"]
    nv = int(geo["mask"].sum())
    U, V = read_bases(sections, m1, m2, section, FormatError)
    E = U.shape[0]
    exemplar = section(sections, "exemplar", np.uint16, (nv,))
    count = section(sections, count_name, np.uint32, (nv,))
    step = section(sections, "step", np.int16, (nv,))
    if np.any(count > m1 * m2):
        raise FormatError(f"a texel claims more than m1*m2 = {m1 * m2} coefficients")
    live = count > 0
    if np.any(exemplar[live] >= E):
        raise FormatError(f"a texel names exemplar {int(exemplar[live].max())} of {E}")
    offset = np.concatenate([[0], np.cumsum(count, dtype=np.int64)])
    total = int(offset[-1])
    idx, qval = read_coefficients(sections, count, exemplar, m1 * m2, c, section, FormatError)
    if total and int(idx.max()) >= m1 * m2:
        raise FormatError(f"a coefficient index {int(idx.max())} is out of range for {m1}x{m2} directions")
    if not np.all(np.isfinite(U)) or not np.all(np.isfinite(V)):
        raise FormatError("bases hold non-finite values")
    # A step exponent is bounded so that every int16 value times its step, taken back from
    # the opponent colour space, is a finite float32 (above: inf pixels; below 2^-160 every
    # value underflows to 0 anyway). The decoder and the renderer both read through here.
    e = step.astype(np.int64)
    lo, hi = -quant.STEP_DENOM * 160, quant.step_exponent_max(c)
    if e.size and (int(e.max()) > hi or int(e.min()) < lo):
        i = int(np.argmax((e > hi) | (e < lo)))
        raise FormatError(f"section 'step': exponent {int(e[i])} of valid texel {i} is outside "
                          f"[{lo}, {hi}] (float32's range)")
    return {"geometry": geo, "U": U.astype(np.float32), "V": V.astype(np.float32),
            "transfer": transfer.from_header(header, FormatError),
            "exemplar": np.where(live, exemplar, 0).astype(np.int64), "offset": offset, "idx": idx,
            "val": quant.dequantise(qval, step, offset)}


def merged_position_major(owners_at, values_at, exemplar, mm: int, nc: int, total: int) -> dict:
    """``coef_map``, ``coef_delta`` and ``coef_dz`` (:func:`pack_coefficients`) of coefficients
    that arrive position by position (the encoder's chunks): ``owners_at(p)`` the valid-texel
    index of each coefficient at position p, ``values_at(ch, p)`` their int16 values of channel
    ch in the same order. The map and the values are pieces, one per position (and channel), so
    no more than one position's coefficients are in memory at once."""
    from ..container import Pieces
    rank = exemplar_rank(exemplar)
    exemplar = np.asarray(exemplar, np.int64)
    nv = exemplar.size

    def at(p):
        own = owners_at(p)
        order = np.argsort(rank[own], kind="stable")
        return own[order], order

    def row(p):
        own, _ = at(p)
        out = np.zeros((nv + 7) // 8, np.uint8)
        r = rank[own]
        np.bitwise_or.at(out, r >> 3, (128 >> (r & 7)).astype(np.uint8))
        return out

    def values(ch, p):
        """(delta flag, uint16 stream) of channel ch at position p (choose_deltas)."""
        own, order = at(p)
        q = values_at(ch, p)[order]
        ex = exemplar[own]
        new_run = np.ones(own.size, bool)
        new_run[1:] = ex[1:] != ex[:-1]
        flag, z = choose_deltas(q[None], new_run, np.zeros(own.size, np.int64), 1)
        return int(flag[0, 0]), z[0]

    flags = np.array([[values(ch, p)[0] for p in range(mm)] for ch in range(nc)], np.uint8)
    return {"coef_map": Pieces(np.uint8, (mm, (nv + 7) // 8), [lambda p=p: row(p) for p in range(mm)]),
            "coef_delta": flags,
            "coef_dz": Pieces(np.uint16, (nc, total), [lambda ch=ch, p=p: values(ch, p)[1]
                                                       for ch in range(nc) for p in range(mm)])}
