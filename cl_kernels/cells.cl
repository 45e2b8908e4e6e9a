/* cells.cl — shading through a per-frame cache of decoded direction cells, for any codec that
 * provides a decode pass (program: footprint.cl, the codec's texel file (eob_shade.cl,
 * cpca_shade.cl), this file, the codec's decode file (eob_cells.cl, cpca_cells.cl)). A texel
 * covers many pixels of a frame and they all see it from nearly the same direction, so a
 * single-pass shader decodes the same direction cells again and again. Instead, all on the device
 * (no read-back mid-frame):
 *  0. the frame's object pixels listed and, of those, the sampled ones (every stride-th pixel of
 *     every stride-th row; pixels.cl): every per-pixel pass runs over a list (footprint.cl's
 *     PIXELS), so the background costs no work-item;
 *  1. cells_sample, per sampled pixel: its texels and
 *     direction cells (i0..i1, j0..j1); cells_need merges them per texel into a window
 *     [i_lo, i_hi] x [j_lo, j_hi] by atomic min / max;
 *  2. cells_place, one work-item: the windows widened by a margin of cells, placed one after the
 *     other in the cache while they fit its capacity (cache_rec per texel, the list of texels
 *     with a window, the counts); a texel left out is shaded from its codes (step 6);
 *  3. the codec's decode pass, per listed texel: each cell of its window decoded to radiance,
 *     into the cache as NC planes of the window's cells (the codec's file says how);
 *  4. cells_atlas, per atlas entry: its texel's cache record (at_first, at_i, at_j, at_n);
 *  5. cells_shade, per listed pixel: the bilinear interpolation of the cached cells, texels weighted and
 *     renormalised as every shader does (footprint.cl): the raw-SLF shader's work, into planes of
 *     the listed pixels. A texel whose cells are not all cached (the samples of step 1 missed
 *     them) marks its pixel (-1);
 *  6. cells_finish, per listed pixel: a marked pixel shaded from the codes (the codec's
 *     shade_texel_capped, the single-pass shader's work), and every pixel written interleaved
 *     (P, NC) into the frame the host returns (a buffer on the host's zeroed array where the
 *     device shares host memory: the background's zeros), so the host only maps it.
 * The sampling and the margin decide the speed only: the image is the single-pass shader's up to
 * float rounding (the interpolation of decoded cells against the codec's own interpolation).
 * docs/kernels.md has the variants measured.
 */

/* Step 3's interface, which every codec's decode pass (eob_cells.cl, cpca_cells.cl) takes:
 * CELLS_LIST before its tables, CELLS_CACHE after them, and CELLS_TEXEL opens its body with the
 * work-item's listed texel tex and its window, ni x nj cells from (cr.y, cr.z) at cache + cr.x. */
#define CELLS_LIST \
    __global const int *live,           /* cells_place's list of texels with a cached window, */ \
    __global const int *counts,         /*   counts[0] of them */ \
    __global const int4 *cache_rec      /* (n_texels,) first value, i_lo, j_lo, ni | nj << 16 */
#define CELLS_CACHE \
    const int cap,                      /* coefficients or components at most (level of detail) */ \
    __global float *cache               /* per texel NC planes of ni x nj cells, one texel after the other */
#define CELLS_TEXEL \
    const int g = get_global_id(0); \
    if (g >= counts[0]) return; \
    const int tex = live[g]; \
    const int4 cr = cache_rec[tex]; \
    const int ni = cr.w & 0xFFFF, nj = cr.w >> 16

/* Step 1 in two launches: cells_sample writes what each sampled pixel needs in planes and
 * vectorises (footprint.cl's note); cells_need merges it by atomics, which do not vectorise. */
__kernel void cells_sample(
    GBUFFER,                            /* footprint.cl */
    PIXELS,                             /* the sampled object pixels */
    __global uint *sampled)             /* (6, n_list): texel k = 0..3 (or -1), i0 | i1 << 16, j0 | j1 << 16 */
{
    const int g = get_global_id(0);
    if (g >= n_list) return;
    const pixel_t px = pixel_prologue(pix_object, pix_uv, pix_dir, pix_list[g]);
#pragma unroll
    for (int k = 0; k < 4; ++k) {
        float w;
        sampled[k * n_list + g] = (uint)texel_k(objects, n_objects, atlas, &px, k, &w);
    }
    sampled[4 * n_list + g] = (uint)px.i0 | (uint)px.i1 << 16;      /* M1, M2 <= 65536 */
    sampled[5 * n_list + g] = (uint)px.j0 | (uint)px.j1 << 16;
}

__kernel void cells_need(
    __global const uint *sampled,       /* cells_sample's planes */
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

/* Step 2: a prefix sum over the texels in one work-item (a few µs for thousands of texels), so
 * the host never waits for the windows. counts: [0] texels
 * listed, [1] the values all windows would take (saturated at 2^31 - 1: the host grows the cache
 * to it for the next frame), [2] the values placed, [3] missed pixels (step 6 counts them). */
__kernel void cells_place(
    __global const int *need,           /* cells_need's windows */
    const int n_texels, const int margin,
    const int capacity,                 /* values the cache holds */
    __global int4 *cache_rec,           /* (n_texels,) first value, i_lo, j_lo, ni | nj << 16; first -1: not cached */
    __global int *live,                 /* (n_texels,) the texels with a cached window, first n_live */
    __global int *counts)               /* (4,) */
{
    if (get_global_id(0) != 0) return;
    int placed = 0, n_live = 0;
    long wanted = 0;
    for (int t = 0; t < n_texels; ++t) {
        const int i_lo = need[4 * t], i_hi = need[4 * t + 1], j_lo = need[4 * t + 2], j_hi = need[4 * t + 3];
        int4 rec = (int4)(-1, 0, 0, 1 | 1 << 16);              /* not cached: a 1 x 1 window, marked */
        if (i_hi >= i_lo) {
            const int i0 = max(i_lo - margin, 0), i1 = min(i_hi + margin, M1 - 1);
            const int j0 = max(j_lo - margin, 0), j1 = min(j_hi + margin, M2 - 1);
            const int ni = i1 - i0 + 1, nj = j1 - j0 + 1, values = ni * nj * NC;
            wanted += values;
            if (values <= capacity - placed) {
                rec = (int4)(placed, i0, j0, ni | nj << 16);
                live[n_live++] = t;
                placed += values;
            }
        }
        cache_rec[t] = rec;
    }
    counts[0] = n_live;
    counts[1] = (int)min(wanted, (long)INT_MAX);
    counts[2] = placed;
    counts[3] = 0;
}

/* Step 4: what step 5 reads per atlas entry (one dependent load less per texel than atlas, then
 * record). first -2: off the charts; -1: a texel without cached cells. */
__kernel void cells_atlas(
    __global const int *atlas, const int n_entries,
    __global const int4 *cache_rec,
    __global int *at_first, __global int *at_i, __global int *at_j, __global int *at_n)
{
    const int e = get_global_id(0);
    if (e >= n_entries) return;
    const int tex = atlas[e];
    const int4 r = cache_rec[tex < 0 ? 0 : tex];
    at_first[e] = tex < 0 ? -2 : r.x;
    at_i[e] = r.y;
    at_j[e] = r.z;
    at_n[e] = tex < 0 ? 1 | 1 << 16 : r.w;
}

/* Step 5. Branch-free scalar code throughout (footprint.cl's note): a pixel's four texels are read
 * whether valid or not (entry 0, value 0 stand in) and masked by selects, so PoCL vectorises it. */
__kernel void cells_shade(
    GBUFFER,                            /* footprint.cl (atlas: unused, the cache records replace it) */
    PIXELS,                             /* the object pixels */
    __global const int *at_first,       /* cells_atlas's tables */
    __global const int *at_i,
    __global const int *at_j,
    __global const int *at_n,
    __global const float *cache,
    __global float *out)                /* (NC, n_list); -1 in channel 0: a texel's cells were not cached */
{
    const int g = get_global_id(0);
    if (g >= n_list) return;
    float a0 = 0.0f, a1 = 0.0f, a2 = 0.0f, wsum = 0.0f;
    int miss = 0;
    const pixel_t px = pixel_prologue(pix_object, pix_uv, pix_dir, pix_list[g]);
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
    store(out, g, n_list, a0, a1, a2, wsum);
    if (miss) out[g] = -1.0f;           /* radiance is >= 0: the mark cannot be a value */
}

/* Step 6: the frame interleaved; the pixels cells_shade marked shaded from the codes. */
__kernel void cells_finish(
    GBUFFER,                            /* footprint.cl */
    PIXELS,                             /* the object pixels */
    SHADE_TABLES,                       /* the codec's texel file */
    const int cap,
    __global const float *planes,       /* (NC, n_list) cells_shade's values */
    __global int *counts,               /* cells_place's; [3] += the pixels shaded here */
    __global float *out)                /* (P, NC), the background's zeros left as they are */
{
    const int g = get_global_id(0);
    if (g >= n_list) return;
    const int p = pix_list[g];
    const float r0 = planes[g];
    if (r0 < 0.0f) {
        float a0 = 0.0f, a1 = 0.0f, a2 = 0.0f, wsum = 0.0f;
        const pixel_t px = pixel_prologue(pix_object, pix_uv, pix_dir, p);
        for (int k = 0; k < 4; ++k) {
            float w;
            const int tex = texel_k(objects, n_objects, atlas, &px, k, &w);
            wsum += w;
            shade_texel_capped(&a0, &a1, &a2, tex, w, &px, cap, SHADE_TABLE_ARGS);
        }
        const float s = wsum > 0.0f ? 1.0f / wsum : 0.0f;
        out[NC * p] = fmax(a0 * s, 0.0f);
#if NC == 3
        out[NC * p + 1] = fmax(a1 * s, 0.0f);
        out[NC * p + 2] = fmax(a2 * s, 0.0f);
#endif
        atomic_inc(counts + 3);
        return;
    }
    out[NC * p] = r0;
#if NC == 3
    out[NC * p + 1] = planes[n_list + g];
    out[NC * p + 2] = planes[2 * n_list + g];
#endif
}
