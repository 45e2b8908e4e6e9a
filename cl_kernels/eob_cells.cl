/* eob_cells.cl — EOB shading through a per-frame cache of decoded direction cells (program:
 * footprint.cl, eob_shade.cl, this file). A texel covers many pixels of a frame (the demo at
 * 1280x720: 1610 visible texels, about 570 pixels each) and they all see it from nearly the same
 * direction, so the single-pass shader (shade.cl + eob_shade.cl) sums the same coefficients for
 * the same direction cells again and again. Four launches instead:
 *  1. eob_sample, per sampled pixel (every stride-th of every stride-th row): its texels and
 *     direction cells (i0..i1, j0..j1); eob_need merges them per texel into a window
 *     [i_lo, i_hi] x [j_lo, j_hi] by atomic min / max;
 *  (host: the windows widened by a margin of cells, counted and placed one after the other:
 *     cache_rec per texel)
 *  2. eob_decode_cells, per texel with a window: each cell's coded value
 *     y = sum_t U[i, r_t] s_t V[j, c_t] over the first min(count, cap) coefficients, taken back to
 *     radiance (transfer_back; a linear file keeps y), into the cache (a window row at a time);
 *  (host: each atlas entry gets its texel's cache record: at_first, at_i, at_j, at_n)
 *  3. eob_shade_cells, per pixel: the bilinear interpolation of the cached cells, texels weighted
 *     and renormalised as every shader does (footprint.cl): the raw-SLF shader's work. A texel
 *     whose cells are not all cached (the samples of step 1 missed them) marks its pixel (-1);
 *  4. eob_shade_missed, per marked pixel: shaded from the coefficients (shade_texel_capped, the
 *     single-pass shader's work), so the sampling and the margin decide the speed only.
 * Per cell the sum runs in the order of the single-pass shader, with the same products; the
 * interpolation differs from its corners_back by float rounding only (footprint.cl's bilerp).
 * A texel's window is cached as NC planes of its cells, so no two channels of a cell are
 * neighbours in memory (footprint.cl's note on the vectoriser).
 *
 * Measured on the demo view at 1280x720 (PoCL, 2 cores at load < 1; tools/bench_render.py,
 * launches interleaved): sample + need 1.2-1.5 ms, decode 1-1.7 ms (45 000 cells; 0.5-0.8 since
 * it decodes a window row at a time), shade 18-20 ms
 * (the raw-SLF shader 16-19 ms: the same per-pixel work plus the window lookups), missed 0.4 ms
 * (1001 pixels); 20-23 ms in all, 7x faster than the single pass. Before the per-pixel passes were
 * vectorised (scalar loads of float2 / float4 records and cells): shade 43-60 ms. Sampling
 * every 8th pixel: need 1 ms but 7547 missed pixels (texels no sample saw), the same total
 * within noise; every 6th, the same: stride 4, margin 1 kept. Reading the cache records by atlas
 * entry in step 3 (not atlas, then record: one dependent load less) made it about 1.2x faster.
 * Step 2 as one work-group per texel, its cells across the work-items and a barrier in the
 * coefficient loop (a uniform trip count: PoCL then vectorises across the cells): 2.3-5.2 ms
 * against 1.4 for a work-item per texel (groups of 16-64 for 28 cells a texel): not kept. Cell
 * pairs (H(i, j), H(i, j + 1)) cached as one 64-bit value, half the gathered elements per pixel:
 * the work-item loop then vectorises 4 wide instead of 8, 26-29 ms against 23: not kept; the
 * same pairs of all channels as one float8 per row, the pixel in scalar code with vector loads
 * (no gathers): 62 ms against 20: not kept.
 */

/* Step 1 in two launches: eob_sample, vectorised (footprint.cl's note), writes what each sampled
 * pixel needs in planes; eob_need merges it by atomics (which do not vectorise). One launch doing
 * both ran scalar: 3.4-4.4 ms on the demo view, these two together 1.5-2. */
__kernel void eob_sample(
    GBUFFER,                            /* footprint.cl */
    const int width, const int height, const int stride,   /* every stride-th pixel of every stride-th row */
    const int n_samples,                /* ceil(height / stride) * ceil(width / stride) */
    __global uint *sampled)             /* (6, n_samples): texel k = 0..3 (or -1), i0 | i1 << 16, j0 | j1 << 16 */
{
    const int g = get_global_id(0), cols = (width + stride - 1) / stride;
    if (g >= n_samples) return;
    const int x = (g % cols) * stride, y = (g / cols) * stride;
    const pixel_t px = pixel_prologue(pix_object, pix_uv, pix_dir, y * width + x);
#pragma unroll
    for (int k = 0; k < 4; ++k) {
        float w;
        sampled[k * n_samples + g] = (uint)texel_k(objects, n_objects, atlas, &px, k, &w);
    }
    sampled[4 * n_samples + g] = (uint)px.i0 | (uint)px.i1 << 16;      /* M1, M2 <= 65536 */
    sampled[5 * n_samples + g] = (uint)px.j0 | (uint)px.j1 << 16;
}

__kernel void eob_need(
    __global const uint *sampled,       /* eob_sample's planes */
    const int n_samples,
    __global int *need)                 /* (n_texels, 4): i_lo, i_hi, j_lo, j_hi; (M1, -1, M2, -1) before */
{
    const int g = get_global_id(0);
    if (g >= n_samples) return;
    const uint ci = sampled[4 * n_samples + g], cj = sampled[5 * n_samples + g];
    const int i0 = ci & 0xFFFFu, i1 = ci >> 16, j0 = cj & 0xFFFFu, j1 = cj >> 16;
    for (int k = 0; k < 4; ++k) {
        const int tex = (int)sampled[k * n_samples + g];
        if (tex < 0) continue;
        volatile __global int *q = need + 4 * tex;
        /* the bounds only shrink (min) or grow (max): a stale read can only skip a no-op */
        if (q[0] > i0) atomic_min(q, i0);
        if (q[1] < i1) atomic_max(q + 1, i1);
        if (q[2] > j0) atomic_min(q + 2, j0);
        if (q[3] < j1) atomic_max(q + 3, j1);
    }
}

/* Step 2, per texel with a window, row by row: one pass over the coefficients per window row i,
 * each coefficient's products with the row's cells as one vector, U[i, r] times the run of V's
 * column c over the window's columns (Vt holds V transposed: that run lies together), so a
 * coefficient costs two loads and three vector FMAs per row, not two loads and three FMAs per
 * cell. The same products in the same order as per cell: bit for bit the same cache (checked on
 * the demo view). Demo view: 1.4-1.5 -> 0.49 ms (45 000 cells; 5 columns a window on average,
 * the vector 16 wide). A work-item per texel, scalar code with vector types: PoCL does not
 * vectorise across texels here (loops of varying length), the vector types do it within one. */
__kernel void eob_decode_cells(
    __global const int *live,           /* (n_live,) texels with a window */
    const int n_live,
    __global const int4 *cache_rec,     /* (n_texels,) first value, i_lo, j_lo, ni | nj << 16 */
    __global const int *texel_object,   /* (n_texels,) object slot (its transfer) */
    __global const int4 *records,       /* eob_shade.cl's tables, but V transposed: */
    __global const float4 *coefs,
    __global const float *U,
    __global const float *Vt,           /* (n_exemplars, M2, M2) Vt[e, c, j] = V[e, j, c], then 16 values */
    __global const float4 *transfer,    /*   of padding: a vector load past the last row stays inside */
    const int cap,
    __global float *cache)              /* per texel NC planes of ni x nj cells, one texel after the other */
{
    const int g = get_global_id(0);
    if (g >= n_live) return;
    const int tex = live[g];
    const int4 cr = cache_rec[tex];
    const int ni = cr.w & 0xFFFF, nj = cr.w >> 16;
    const int4 rec = records[tex];
    const int ex = rec.x, first = rec.y, end = rec.y + min(min(rec.z, MAXK), cap);
    const float4 tr = transfer[texel_object[tex]];
    const int lin = tr.w == 1.0f;
    __global float *H = cache + cr.x;
    for (int j0 = cr.z; j0 < cr.z + nj; j0 += 16) {          /* the window's columns, 16 at a time */
        const int b0 = j0 - cr.z, nb = min(16, nj - b0);
        for (int a = 0; a < ni; ++a) {
            __global const float *Ui = U + ex * M1 * M1 + (cr.y + a) * M1;
            float16 y0 = 0.0f, y1 = 0.0f, y2 = 0.0f;
            for (int t = first; t < end; ++t) {
                const float4 cf = coefs[t];
                const uint rc = as_uint(cf.w);
                /* lanes past the window read the next row (or the padding): computed, never stored */
                const float16 pr = Ui[rc & 0xFFFFu] * vload16(0, Vt + (ex * M2 + (int)(rc >> 16)) * M2 + j0);
                y0 = fma(pr, (float16)cf.x, y0);
                y1 = fma(pr, (float16)cf.y, y1);
                y2 = fma(pr, (float16)cf.z, y2);
            }
            float h0[16], h1[16], h2[16];
            vstore16(y0, 0, h0);
            vstore16(y1, 0, h1);
            vstore16(y2, 0, h2);
            for (int b = 0; b < nb; ++b) {
                const int c = a * nj + b0 + b;
                H[c] = lin ? h0[b] : transfer_back(h0[b], tr);
#if NC == 3
                H[ni * nj + c] = lin ? h1[b] : transfer_back(h1[b], tr);
                H[2 * ni * nj + c] = lin ? h2[b] : transfer_back(h2[b], tr);
#endif
            }
        }
    }
}

/* Branch-free scalar code throughout (footprint.cl's note): a pixel's four texels are read whether
 * valid or not (entry 0, value 0 stand in) and masked by selects, so PoCL vectorises it (demo view:
 * 15.3 ms, the raw-SLF shader 14.0; the window's bounds packed in one int instead of three, no
 * measurable change). */
__kernel void eob_shade_cells(
    GBUFFER,                            /* footprint.cl (atlas: unused, the cache records replace it) */
    __global const int *at_first,       /* per atlas entry: its texel's first cached value; -2 off the */
    __global const int *at_i,           /*   charts, -1 for a texel without cached cells; the window's */
    __global const int *at_j,           /*   first cells i_lo, j_lo and its size ni | nj << 16 */
    __global const int *at_n,
    __global const float *cache,
    const int n_pix,
    __global float *out)                /* (NC, P); -1 in channel 0: a texel's cells were not cached */
{
    const int p = get_global_id(0);
    if (p >= n_pix) return;
    float a0 = 0.0f, a1 = 0.0f, a2 = 0.0f, wsum = 0.0f;
    int miss = 0;
    const pixel_t px = pixel_prologue(pix_object, pix_uv, pix_dir, p);
#pragma unroll                          /* an inner loop would keep the work-item loop from vectorising */
    for (int k = 0; k < 4; ++k) {
        float w;
        const int e_raw = atlas_entry(objects, n_objects, &px, k, &w);
        const int e = e_raw < 0 ? 0 : e_raw;
        const int first = at_first[e];
        const int valid = e_raw >= 0 && first != -2;
        const int ci = at_i[e], cj = at_j[e], cn = at_n[e];
        const int ni = cn & 0xFFFF, nj = cn >> 16;
        const int i0 = px.i0 - ci, i1 = px.i1 - ci, j0 = px.j0 - cj, j1 = px.j1 - cj;
        const int hit = first >= 0 && i0 >= 0 && j0 >= 0 && i1 < ni && j1 < nj;
        miss |= valid && !hit;
        const int use = valid && hit;
        const int base = use ? first : 0, r0 = use ? i0 * nj : 0, r1 = use ? i1 * nj : 0;
        const int s0 = use ? j0 : 0, s1 = use ? j1 : 0, plane = use ? ni * nj : 0;
        wsum += valid ? w : 0.0f;
        __global const float *H = cache + base;
        const float h0 = bilerp(0, H[r0 + s0], H[r0 + s1], H[r1 + s0], H[r1 + s1], &px);
        a0 = use ? fma(w, h0, a0) : a0;
#if NC == 3
        __global const float *G = H + plane, *B = H + 2 * plane;
        const float h1 = bilerp(1, G[r0 + s0], G[r0 + s1], G[r1 + s0], G[r1 + s1], &px);
        const float h2 = bilerp(2, B[r0 + s0], B[r0 + s1], B[r1 + s0], B[r1 + s1], &px);
        a1 = use ? fma(w, h1, a1) : a1;
        a2 = use ? fma(w, h2, a2) : a2;
#endif
    }
    store(out, p, n_pix, a0, a1, a2, wsum);
    if (miss) out[p] = -1.0f;           /* radiance is >= 0: the mark cannot be a value */
}

/* The pixels eob_shade_cells missed, shaded from the coefficients (the single-pass shader's work). */
__kernel void eob_shade_missed(
    GBUFFER,                            /* footprint.cl */
    SHADE_TABLES,
    const int cap,
    const int n_pix,
    __global const int *list,           /* (n_list,) pixel indices */
    const int n_list,
    __global float *out)                /* (NC, n_list) */
{
    const int g = get_global_id(0);
    if (g >= n_list) return;
    float a0 = 0.0f, a1 = 0.0f, a2 = 0.0f, wsum = 0.0f;
    const pixel_t px = pixel_prologue(pix_object, pix_uv, pix_dir, list[g]);
    for (int k = 0; k < 4; ++k) {
        float w;
        const int tex = texel_k(objects, n_objects, atlas, &px, k, &w);
        wsum += w;
        shade_texel_capped(&a0, &a1, &a2, tex, w, &px, cap, SHADE_TABLE_ARGS);
    }
    store(out, g, n_list, a0, a1, a2, wsum);
}
