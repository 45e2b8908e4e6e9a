/* eob_cells.cl — EOB shading through a per-frame cache of decoded direction cells (program:
 * footprint.cl, eob_shade.cl, this file). A texel covers many pixels of a frame (the demo at
 * 1280x720: 1610 visible texels, about 570 pixels each) and they all see it from nearly the same
 * direction, so the single-pass shader (shade.cl + eob_shade.cl) sums the same coefficients for
 * the same direction cells again and again. Four launches instead:
 *  1. eob_need, per sampled pixel (every stride-th of every stride-th row): the direction cells
 *     (i0..i1, j0..j1) of each of its texels, merged per texel into a window
 *     [i_lo, i_hi] x [j_lo, j_hi] by atomic min / max;
 *  (host: the windows widened by a margin of cells, counted and placed one after the other:
 *     cache_rec per texel)
 *  2. eob_decode_cells, per texel with a window: each cell's coded value
 *     y = sum_t U[i, r_t] s_t V[j, c_t] over the first min(count, cap) coefficients, taken back to
 *     radiance (transfer_back; a linear file keeps y), into the cache;
 *  (host: each atlas entry gets its texel's cache record, cache_at)
 *  3. eob_shade_cells, per pixel: the bilinear interpolation of the cached cells, texels weighted
 *     and renormalised as every shader does (footprint.cl): the raw-SLF shader's work. A texel
 *     whose cells are not all cached (the samples of step 1 missed them) marks its pixel (-1);
 *  4. eob_shade_missed, per marked pixel: shaded from the coefficients (shade_texel_capped, the
 *     single-pass shader's work), so the sampling and the margin decide the speed only.
 * Per cell the sum runs in the order of the single-pass shader, with the same products, and the
 * interpolation is its corners_back's: the demo's image is the single-pass one bit for bit.
 *
 * Measured on the demo view (PoCL, 2 shared cores; tools/bench_render.py, launches interleaved):
 * need 7-24 ms, decode 2 ms (45 000 cells), shade about the raw-SLF shader's time, missed 1 ms
 * (1001 pixels); 2.5-3x faster than the single pass. Sampling every 8th pixel: need 2 ms but
 * 7547 missed pixels (texels no sample saw), the same total: stride 4, margin 1 kept. Reading the
 * cache records by atlas entry in step 3 (not atlas, then record: one dependent load less) made
 * it about 1.2x faster; padding cells to float4, no measurable change (kept: one load a cell).
 */

/* A cached cell: its NC values, for three channels padded to one aligned 16-byte load */
#if NC == 3
typedef float4 cell_t;
#else
typedef float cell_t;
#endif

__kernel void eob_need(
    __global const int *pix_object, __global const float2 *pix_uv, __global const float4 *pix_dir,
    __global const int4 *objects, __global const int *atlas,
    const int width, const int height, const int stride,   /* every stride-th pixel of every stride-th row */
    __global int *need)                 /* (n_texels, 4): i_lo, i_hi, j_lo, j_hi; (M1, -1, M2, -1) before */
{
    const int g = get_global_id(0), cols = (width + stride - 1) / stride;
    const int x = (g % cols) * stride, y = (g / cols) * stride;
    if (y >= height) return;
    const int p = y * width + x;
    const pixel_t px = pixel_prologue(pix_object, pix_uv, pix_dir, p);
    if (px.o < 0) return;
    for (int k = 0; k < 4; ++k) {
        const int tex = texel2(objects, atlas, px.o, px.uv, k).x;
        if (tex < 0) continue;
        volatile __global int *q = need + 4 * tex;
        /* the bounds only shrink (min) or grow (max): a stale read can only skip a no-op */
        if (q[0] > px.i0) atomic_min(q, px.i0);
        if (q[1] < px.i1) atomic_max(q + 1, px.i1);
        if (q[2] > px.j0) atomic_min(q + 2, px.j0);
        if (q[3] < px.j1) atomic_max(q + 3, px.j1);
    }
}

__kernel void eob_decode_cells(
    __global const int *live,           /* (n_live,) texels with a window */
    const int n_live,
    __global const int4 *cache_rec,     /* (n_texels,) first cell, i_lo, j_lo, ni | nj << 16 */
    __global const int *texel_object,   /* (n_texels,) object slot (its transfer) */
    SHADE_TABLES,
    const int cap,
    __global cell_t *cache)             /* (cells,) */
{
    const int g = get_global_id(0);
    if (g >= n_live) return;
    const int tex = live[g];
    const int4 cr = cache_rec[tex];
    const int ni = cr.w & 0xFFFF, nj = cr.w >> 16;
    const int4 rec = records[tex];
    const int ex = rec.x, first = rec.y, end = rec.y + min(min(rec.z, MAXK), cap);
    const float4 tr = transfer[texel_object[tex]];
    for (int a = 0; a < ni; ++a) {
        __global const float *Ui = U + ex * M1 * M1 + (cr.y + a) * M1;
        for (int b = 0; b < nj; ++b) {
            __global const float *Vj = V + ex * M2 * M2 + (cr.z + b) * M2;
            float y0 = 0.0f, y1 = 0.0f, y2 = 0.0f;
            for (int t = first; t < end; ++t) {
                const float4 cf = coefs[t];
                const uint rc = as_uint(cf.w);
                const float pr = Ui[rc & 0xFFFFu] * Vj[rc >> 16];
                y0 = fma(pr, cf.x, y0);
                y1 = fma(pr, cf.y, y1);
                y2 = fma(pr, cf.z, y2);
            }
            const int lin = tr.w == 1.0f;
#if NC == 3
            cache[cr.x + a * nj + b] = lin ? (float4)(y0, y1, y2, 0.0f)
                : (float4)(transfer_back(y0, tr), transfer_back(y1, tr), transfer_back(y2, tr), 0.0f);
#else
            cache[cr.x + a * nj + b] = lin ? y0 : transfer_back(y0, tr);
#endif
        }
    }
}

__kernel void eob_shade_cells(
    __global const int *pix_object, __global const float2 *pix_uv, __global const float4 *pix_dir,
    __global const int4 *objects,
    __global const int4 *cache_at,      /* per atlas entry: its texel's cache_rec; first cell -2 off the
                                           charts, -1 for a texel without cached cells */
    __global const cell_t *cache,
    const int n_pix,
    __global float *out)                /* (P, NC); -1 in channel 0: a texel's cells were not cached */
{
    const int p = get_global_id(0);
    if (p >= n_pix) return;
    float a0 = 0.0f, a1 = 0.0f, a2 = 0.0f, wsum = 0.0f;
    int miss = 0;
    const pixel_t px = pixel_prologue(pix_object, pix_uv, pix_dir, p);
    if (px.o >= 0) {
        /* footprint.cl's texel2, reading the cache records by atlas entry (one dependent load
           less than atlas, then record: measured 1.2x faster than through texel2) */
        const int4 ob = objects[px.o];
        const float tx = px.uv.x * ob.y - 0.5f, ty = px.uv.y * ob.x - 0.5f;
        const float fx0 = floor(tx), fy0 = floor(ty);
        const float fx = tx - fx0, fy = ty - fy0;
        for (int k = 0; k < 4; ++k) {
            const int dx = k & 1, dy = k >> 1;
            const int x = (int)fx0 + dx, y = (int)fy0 + dy;
            const float w = (dx ? fx : 1.0f - fx) * (dy ? fy : 1.0f - fy);
            if (w <= 0.0f || x < 0 || y < 0 || x >= ob.y || y >= ob.x) continue;
            const int4 cr = cache_at[ob.z + y * ob.y + x];
            if (cr.x == -2) continue;
            wsum += w;
            const int ni = cr.w & 0xFFFF, nj = cr.w >> 16;
            const int i0 = px.i0 - cr.y, i1 = px.i1 - cr.y, j0 = px.j0 - cr.z, j1 = px.j1 - cr.z;
            if (cr.x < 0 || i0 < 0 || j0 < 0 || i1 >= ni || j1 >= nj) {
                miss = 1;                   /* no loop here: a loop would keep PoCL from vectorising */
                continue;
            }
            __global const cell_t *H = cache + cr.x;
            const int c00 = i0 * nj + j0, c01 = i0 * nj + j1, c10 = i1 * nj + j0, c11 = i1 * nj + j1;
            const cell_t h = (1.0f - px.fa) * ((1.0f - px.fb) * H[c00] + px.fb * H[c01])
                           + px.fa * ((1.0f - px.fb) * H[c10] + px.fb * H[c11]);
#if NC == 3
            a0 = fma(w, h.x, a0);
            a1 = fma(w, h.y, a1);
            a2 = fma(w, h.z, a2);
#else
            a0 = fma(w, h, a0);
#endif
        }
    }
    store(out, p, a0, a1, a2, wsum);
    if (miss) out[p * NC] = -1.0f;      /* radiance is >= 0: the mark cannot be a value */
}

/* The pixels eob_shade_cells missed, shaded from the coefficients (the single-pass shader's work). */
__kernel void eob_shade_missed(
    __global const int *pix_object, __global const float2 *pix_uv, __global const float4 *pix_dir,
    __global const int4 *objects, __global const int *atlas,
    SHADE_TABLES,
    const int cap,
    __global const int *list,           /* (n_list,) pixel indices */
    const int n_list,
    __global float *out)                /* (n_list, NC) */
{
    const int g = get_global_id(0);
    if (g >= n_list) return;
    const int p = list[g];
    float a0 = 0.0f, a1 = 0.0f, a2 = 0.0f, wsum = 0.0f;
    const pixel_t px = pixel_prologue(pix_object, pix_uv, pix_dir, p);
    for (int k = 0; k < 4; ++k) {
        const int2 tw = texel2(objects, atlas, px.o, px.uv, k);
        if (tw.x < 0) continue;
        wsum += as_float(tw.y);
        shade_texel_capped(&a0, &a1, &a2, tw.x, as_float(tw.y), &px, cap, SHADE_TABLE_ARGS);
    }
    store(out, g, a0, a1, a2, wsum);
}
