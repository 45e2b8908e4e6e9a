/* shade.cl — deferred shading of surface light fields from a G-buffer.
 *
 * Compile-time constants: M1, M2 (directions), NC (channels), MAXK (largest coefficient count
 * of the scene, a bound against damaged tables).
 *
 * One work-item per pixel p of the G-buffer (object o, uv, view direction d in o's shading frame):
 *  1. background (o < 0): zero;
 *  2. texels: the four atlas texels around uv (texel (row, col) is centred at uv = ((col + .5) /
 *     cols, (row + .5) / rows)), bilinear weights renormalised over the valid ones only, so
 *     nothing bleeds from off-chart texels and chart seams do not show; the atlas image maps a
 *     texel to its record in O(1);
 *  3. directions: d -> (xi1, xi2) in the square (common.cl), bilinear between the cell centres
 *     ((i + .5) / M1, (j + .5) / M2), clamped at the square's edges. For EOB it is separable:
 *     H(xi) = sum_t s_t * lerp(U[i0, r_t], U[i1, r_t]) * lerp(V[j0, c_t], V[j1, c_t]), the exact
 *     bilinear interpolation of the decoded HRDF at no extra cost per coefficient;
 *  4. radiance = weighted sum over the texels, clamped at 0.
 *
 * Memory layout, for cache-friendly reads: the G-buffer as three arrays of one type each (object
 * index, uv, direction), read once per pixel, coalesced; per texel one int4 record (exemplar,
 * first coefficient, count, -); per coefficient one 16-byte float4 (values of up to three
 * channels, and the packed index r | c << 16 in the last lane), so a coefficient is one load.
 * Neighbouring pixels hit the same or neighbouring texels, whose coefficients lie together,
 * and the exemplars of a cluster, shared by many texels, stay in cache.
 */

/* Neighbour k (0..3) of the 2 x 2 texels around uv in object o: its record, or -1 where it is
 * outside the atlas, off the charts or of zero weight; *w gets its bilinear weight. */
inline int2 texel2(__global const int4 *objects, __global const int *atlas, int o, float2 uv, int k)
{
    const int4 ob = objects[o];            /* rows, cols, first atlas entry */
    const float tx = uv.x * ob.y - 0.5f, ty = uv.y * ob.x - 0.5f;
    const float fx0 = floor(tx), fy0 = floor(ty);
    const float fx = tx - fx0, fy = ty - fy0;
    const int dx = k & 1, dy = k >> 1;
    const int x = (int)fx0 + dx, y = (int)fy0 + dy;
    const float w = (dx ? fx : 1.0f - fx) * (dy ? fy : 1.0f - fy);
    if (w <= 0.0f || x < 0 || y < 0 || x >= ob.y || y >= ob.x) return (int2)(-1, 0);
    return (int2)(atlas[ob.z + y * ob.y + x], as_int(w));
}

/* The direction d in cell units of the square: (xi1 * M1 - 0.5, xi2 * M2 - 0.5). Its floor
 * gives the cells of the bilinear lookup, the rest their weights. The map runs once per pixel:
 * it is the most expensive step of the raw shader (atan2). */
inline float2 direction_cell_coords(float3 d)
{
    const float2 sq = slfcl_hemisphere_to_square(d);
    return (float2)(sq.x * M1 - 0.5f, sq.y * M2 - 0.5f);
}

/* Cell indices (i0, i1, j0, j1) around cell coordinates ab, clamped at the square's edges. */
inline int4 direction_cells(float2 ab)
{
    const int i = (int)floor(ab.x), j = (int)floor(ab.y);
    return (int4)(clamp(i, 0, M1 - 1), clamp(i + 1, 0, M1 - 1), clamp(j, 0, M2 - 1), clamp(j + 1, 0, M2 - 1));
}

/* Bilinear weights of the four cells (i0 j0, i0 j1, i1 j0, i1 j1) around a direction, and
 * their offsets in an HRDF of (M1, M2, NC) values. */
inline float4 cell_weights(float2 fr)
{
    return (float4)((1 - fr.x) * (1 - fr.y), (1 - fr.x) * fr.y, fr.x * (1 - fr.y), fr.x * fr.y);
}

inline int4 cell_offsets(int4 cell)
{
    return (int4)((cell.s0 * M2 + cell.s2) * NC, (cell.s0 * M2 + cell.s3) * NC,
                  (cell.s1 * M2 + cell.s2) * NC, (cell.s1 * M2 + cell.s3) * NC);
}

/* PoCL's default work-group code vectorises across work-items only while the kernel keeps to
 * plain scalar code: loop-carried accumulators are scalars (not vectors or private arrays) and
 * indices are int (a size_t index in the final stores alone measured 20x slower). The host keeps
 * every array of a launch below 2^31 elements. */
inline void store(__global float *out, int p, float a0, float a1, float a2, float wsum)
{
    const float s = wsum > 0.0f ? 1.0f / wsum : 0.0f;     /* renormalise over the valid texels */
    out[p * NC] = fmax(a0 * s, 0.0f);
#if NC == 3
    out[p * NC + 1] = fmax(a1 * s, 0.0f);
    out[p * NC + 2] = fmax(a2 * s, 0.0f);
#endif
}

__kernel void shade_eob(
    __global const int *pix_object,     /* (P,) object slot, -1 background */
    __global const float2 *pix_uv,      /* (P,) */
    __global const float4 *pix_dir,     /* (P,) direction to the camera, shading frame (xyz) */
    __global const int4 *objects,       /* (n_objects,) rows, cols, first atlas entry, - */
    __global const int *atlas,          /* concatenated atlas images: texel record or -1 */
    __global const int4 *records,       /* (n_texels,) exemplar, first coefficient, count, - */
    __global const float4 *coefs,       /* (n_coefs,) values (NC of 3 lanes), index r | c << 16 */
    __global const float *U,            /* (n_exemplars, M1, M1) */
    __global const float *V,            /* (n_exemplars, M2, M2) */
    const int n_pix,
    __global float *out)                /* (P, NC) */
{
    const int p = get_global_id(0);
    if (p >= n_pix) return;
    float a0 = 0.0f, a1 = 0.0f, a2 = 0.0f, wsum = 0.0f;
    const int o = pix_object[p];
    if (o >= 0) {
        const float2 uv = pix_uv[p];
        const float2 ab = direction_cell_coords(pix_dir[p].xyz);
        const float2 fr = ab - floor(ab);
        const int4 cell = direction_cells(ab);
        const float fa = fr.x, fb = fr.y;                 /* scalars: see store() */
        const int u0 = cell.s0 * M1, u1 = cell.s1 * M1, v0 = cell.s2 * M2, v1 = cell.s3 * M2;
        for (int k = 0; k < 4; ++k) {
            const int2 tw = texel2(objects, atlas, o, uv, k);
            const int tex = tw.x;
            const float w = as_float(tw.y);
            if (tex < 0) continue;
            wsum += w;
            const int4 rec = records[tex];
            const int ex = rec.x, first = rec.y, end = rec.y + min(rec.z, MAXK);
            __global const float *U0 = U + ex * M1 * M1 + u0;
            __global const float *U1 = U + ex * M1 * M1 + u1;
            __global const float *V0 = V + ex * M2 * M2 + v0;
            __global const float *V1 = V + ex * M2 * M2 + v1;
            for (int t = first; t < end; ++t) {
                const float4 cf = coefs[t];
                const uint rc = as_uint(cf.w);
                const int r = rc & 0xFFFFu, c = rc >> 16;
                const float ur = U0[r] + fa * (U1[r] - U0[r]), vc = V0[c] + fb * (V1[c] - V0[c]);
                const float g = w * ur * vc;
                a0 = fma(g, cf.x, a0);
                a1 = fma(g, cf.y, a1);
                a2 = fma(g, cf.z, a2);
            }
        }
    }
    store(out, p, a0, a1, a2, wsum);
}

/* The same interpolation on uncompressed HRDFs (N, M1, M2, NC): the image error then splits into
 * capture/interpolation error (this shader against the path-traced frame) and codec error. */
__kernel void shade_raw(
    __global const int *pix_object, __global const float2 *pix_uv, __global const float4 *pix_dir,
    __global const int4 *objects, __global const int *atlas,
    __global const float *radiance,     /* concatenated (n_texels, M1, M2, NC) */
    const int n_pix, __global float *out)
{
    const int p = get_global_id(0);
    if (p >= n_pix) return;
    float a0 = 0.0f, a1 = 0.0f, a2 = 0.0f, wsum = 0.0f;
    const int o = pix_object[p];
    if (o >= 0) {
        const float2 uv = pix_uv[p];
        const float2 ab = direction_cell_coords(pix_dir[p].xyz);
        const float2 fr = ab - floor(ab);
        const int4 cell = direction_cells(ab);
        const float4 cw = cell_weights(fr);
        const int4 co = cell_offsets(cell);
        const float w00 = cw.s0, w01 = cw.s1, w10 = cw.s2, w11 = cw.s3;   /* scalars: see store() */
        const int c00 = co.s0, c01 = co.s1, c10 = co.s2, c11 = co.s3;
        for (int k = 0; k < 4; ++k) {
            const int2 tw = texel2(objects, atlas, o, uv, k);
            const int tex = tw.x;
            const float w = as_float(tw.y);
            if (tex < 0) continue;
            wsum += w;
            __global const float *H = radiance + tex * M1 * M2 * NC;
#if NC == 3
            const float4 h = w00 * (float4)(vload3(0, H + c00), 0.0f) + w01 * (float4)(vload3(0, H + c01), 0.0f)
                           + w10 * (float4)(vload3(0, H + c10), 0.0f) + w11 * (float4)(vload3(0, H + c11), 0.0f);
#else
            const float4 h = (float4)(w00 * H[c00] + w01 * H[c01] + w10 * H[c10] + w11 * H[c11], 0.0f, 0.0f, 0.0f);
#endif
            a0 = fma(w, h.x, a0);
            a1 = fma(w, h.y, a1);
            a2 = fma(w, h.z, a2);
        }
    }
    store(out, p, a0, a1, a2, wsum);
}

/* The memory floor of shading: read the G-buffer, write a frame (tools/bench_render.py). */
__kernel void gbuffer_copy(
    __global const int *pix_object, __global const float2 *pix_uv, __global const float4 *pix_dir,
    const int n_pix, __global float *out)
{
    const int p = get_global_id(0);
    if (p >= n_pix) return;
    const float2 uv = pix_uv[p];
    const float4 d = pix_dir[p];
    const float v = (float)pix_object[p] + uv.x + uv.y + d.x + d.y + d.z;
    for (int c = 0; c < NC; ++c) out[p * NC + c] = v;
}
