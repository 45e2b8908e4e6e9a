"""Does zstd pay on the sections a CEOB file holds? Measures it on a synthetic glossy scene.

Makes a synthetic SLF (16x16 directions, RGB, diffuse + a GGX-like lobe around a per-texel
reflection direction, radiance spread over ~4 decades), codes it the way the EOB codec does
(16 clusters by lobe direction, a per-cluster orthonormal basis pair, largest coefficients kept
until the residual is under 5 % of ||H||, channel-summed selection), and writes the streams a
codec stores: float16 values scaled per HRDF, uint16 packed (row, col) indices, int32 per-texel
records, float32 scales and exemplars. For each it prints raw bytes and the zstd size at several
levels, with and without byte shuffling (bytes of each element split into planes), and the
compression speed. Figures last as ``name: value``.

    python tools/zstd_sections.py [--texels 16384] [--seed 0]
"""
from __future__ import annotations

import argparse
import time

import numpy as np
import zstandard

LEVELS = (3, 9, 19)


def glossy_slf(n: int, m: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """(n, m, m, 3) float32 radiance and each texel's lobe-direction bin (16 bins)."""
    a = (np.arange(m) + 0.5) / m
    u, v = np.meshgrid(a, a, indexing="ij")
    # A plain uniform-hemisphere map is enough here: only the statistics of the streams matter.
    phi = 2 * np.pi * u
    ct = 1 - v
    st = np.sqrt(np.maximum(0, 1 - ct * ct))
    w = np.stack([st * np.cos(phi), st * np.sin(phi), ct], -1)           # (m, m, 3)
    th = rng.uniform(0, 1.2, n)
    ph = rng.uniform(0, 2 * np.pi, n)
    r = np.stack([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)], -1)
    rough = rng.uniform(0.05, 0.4, n)
    cosang = np.einsum("ijk,nk->nij", w, r)
    lobe = np.exp((cosang - 1) / (rough[:, None, None] ** 2))
    diffuse = rng.uniform(0.01, 1, (n, 1, 1, 3))
    spec = rng.uniform(0.5, 100, (n, 1, 1, 1)) * rng.uniform(0.5, 1, (n, 1, 1, 3))
    h = diffuse + spec * lobe[..., None]
    h *= 10.0 ** rng.uniform(-2, 2, (n, 1, 1, 1))                      # lit and shadowed texels
    bins = (np.floor(th / 1.2 * 4).clip(0, 3) * 4 + np.floor(ph / (2 * np.pi) * 4).clip(0, 3)).astype(int)
    return h.astype(np.float32), bins


def code(h: np.ndarray, bins: np.ndarray, tol: float) -> dict[str, np.ndarray]:
    n, m1, m2, c = h.shape
    k = int(bins.max()) + 1
    ex_u = np.zeros((k, m1, m1), np.float32)
    ex_v = np.zeros((k, m2, m2), np.float32)
    idx, val, cnt, scale = [], [], np.zeros(n, np.int64), np.zeros(n, np.float32)
    for b in range(k):
        sel = np.flatnonzero(bins == b)
        hb = h[sel].astype(np.float64)
        # 2D-PCA basis pair: eigenvectors of sum H H^T and sum H^T H (a stand-in for trained EOB).
        U = np.linalg.eigh(np.einsum("nijc,nkjc->ik", hb, hb))[1][:, ::-1]
        V = np.linalg.eigh(np.einsum("nijc,nikc->jk", hb, hb))[1][:, ::-1]
        ex_u[b], ex_v[b] = U, V
        S = np.einsum("ip,nijc,jq->npqc", U, hb, V).reshape(len(sel), m1 * m2, c)
        e = (S * S).sum(-1)
        order = np.argsort(-e, axis=1, kind="stable")
        es = np.take_along_axis(e, order, 1)
        tail = np.cumsum(es[:, ::-1], 1)[:, ::-1]                       # energy dropped if kept < j
        budget = (tol ** 2) * e.sum(1)
        kk = np.argmax(np.concatenate([tail, np.zeros((len(sel), 1))], 1) <= budget[:, None], 1)
        for row, i in enumerate(sel):
            keep = np.sort(order[row, :kk[row]])
            s = S[row, keep]
            sc = float(np.abs(s).max()) if keep.size else 0.0
            cnt[i], scale[i] = keep.size, sc
            idx.append((i, keep))
            val.append((i, s / sc if sc else s))
    idx.sort(key=lambda t: t[0])
    val.sort(key=lambda t: t[0])
    return {
        "values_f16": np.concatenate([v for _, v in val]).astype(np.float16),
        "indices_u16": np.concatenate([x for _, x in idx]).astype(np.uint16),
        "records_i32": np.stack([bins, np.zeros(n, int), cnt], 1).astype(np.int32),
        "scales_f32": scale,
        "exemplars_f32": np.concatenate([ex_u.ravel(), ex_v.ravel()]),
    }


def shuffle(a: np.ndarray) -> bytes:
    return np.ascontiguousarray(a.reshape(-1).view(np.uint8).reshape(-1, a.itemsize).T).tobytes()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--texels", type=int, default=16384)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--tolerance", type=float, default=0.05)
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    h, bins = glossy_slf(args.texels, 16, rng)
    streams = code(h, bins, args.tolerance)
    print(f"scene: {args.texels} texels, 16x16x3, tolerance {args.tolerance}, "
          f"{len(streams['indices_u16']) / args.texels:.1f} coefficients per HRDF")
    figures = {}
    tot_raw, tot = 0, {}
    for name, a in streams.items():
        raw = a.tobytes()
        tot_raw += len(raw)
        line = [f"{name:14s} raw {len(raw):9d}"]
        for lvl in LEVELS:
            cctx = zstandard.ZstdCompressor(level=lvl, write_checksum=False, write_dict_id=False)
            for sh in (False, True):
                src = shuffle(a) if sh else raw
                t = time.perf_counter()
                out = cctx.compress(src)
                dt = time.perf_counter() - t
                key = f"L{lvl}{'s' if sh else ''}"
                tot[key] = tot.get(key, 0) + min(len(out), len(raw))   # "auto" keeps raw if bigger
                line.append(f"{key} {len(out) / len(raw):.3f} ({len(raw) / dt / 1e6:.0f} MB/s)")
                figures[f"{name}_{key}_ratio"] = len(out) / len(raw)
        print("  ".join(line))
    print(f"{'total':14s} raw {tot_raw:9d}  " + "  ".join(f"{k} {v / tot_raw:.3f}" for k, v in tot.items()))
    for k, v in figures.items():
        print(f"{k}: {v:.3f}")
    for k, v in tot.items():
        print(f"total_{k}_ratio: {v / tot_raw:.3f}")


if __name__ == "__main__":
    main()
