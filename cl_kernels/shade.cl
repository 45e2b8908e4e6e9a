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

typedef struct { int4 tex; float4 w; int n; } Footprint;

/* The valid texels of the 2 x 2 neighbourhood of uv in object o, weights summing to 1. */
inline Footprint footprint(__global const int4 *objects, __global const int *atlas, int o, float2 uv)
{
    const int4 ob = objects[o];            /* rows, cols, first atlas entry */
    const float tx = uv.x * ob.y - 0.5f, ty = uv.y * ob.x - 0.5f;
    const float fx0 = floor(tx), fy0 = floor(ty);
    const float fx = tx - fx0, fy = ty - fy0;
    const int x0 = (int)fx0, y0 = (int)fy0;
    Footprint f;
    f.n = 0;
    float wsum = 0.0f;
    float tw[4];
    int ti[4];
    for (int k = 0; k < 4; ++k) {
        const int dx = k & 1, dy = k >> 1;
        const int x = x0 + dx, y = y0 + dy;
        const float w = (dx ? fx : 1.0f - fx) * (dy ? fy : 1.0f - fy);
        if (w <= 0.0f || x < 0 || y < 0 || x >= ob.y || y >= ob.x) continue;
        const int rec = atlas[ob.z + y * ob.y + x];
        if (rec < 0) continue;
        ti[f.n] = rec;
        tw[f.n] = w;
        wsum += w;
        f.n++;
    }
    f.tex = (int4)(-1, -1, -1, -1);
    f.w = (float4)(0.0f, 0.0f, 0.0f, 0.0f);
    for (int k = 0; k < f.n; ++k) {
        const float w = tw[k] / wsum;
        if (k == 0) { f.tex.s0 = ti[k]; f.w.s0 = w; }
        if (k == 1) { f.tex.s1 = ti[k]; f.w.s1 = w; }
        if (k == 2) { f.tex.s2 = ti[k]; f.w.s2 = w; }
        if (k == 3) { f.tex.s3 = ti[k]; f.w.s3 = w; }
    }
    return f;
}

/* Cell indices and weights of the bilinear lookup of direction d: (i0, i1, j0, j1), (fa, fb). */
inline int4 direction_cells(float3 d, float2 *frac)
{
    const float2 sq = slfcl_hemisphere_to_square(d);
    const float a = sq.x * M1 - 0.5f, b = sq.y * M2 - 0.5f;
    const float fa0 = floor(a), fb0 = floor(b);
    *frac = (float2)(a - fa0, b - fb0);
    const int i = (int)fa0, j = (int)fb0;
    return (int4)(clamp(i, 0, M1 - 1), clamp(i + 1, 0, M1 - 1), clamp(j, 0, M2 - 1), clamp(j + 1, 0, M2 - 1));
}

inline void store(__global float *out, int p, const float *acc)
{
    for (int c = 0; c < NC; ++c) out[(size_t)p * NC + c] = fmax(acc[c], 0.0f);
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
    float acc[NC];
    for (int c = 0; c < NC; ++c) acc[c] = 0.0f;
    const int o = pix_object[p];
    if (o < 0) { store(out, p, acc); return; }
    const Footprint f = footprint(objects, atlas, o, pix_uv[p]);
    float2 fr;
    const int4 cell = direction_cells(pix_dir[p].xyz, &fr);
    const int tex[4] = {f.tex.s0, f.tex.s1, f.tex.s2, f.tex.s3};
    const float tw[4] = {f.w.s0, f.w.s1, f.w.s2, f.w.s3};
    for (int k = 0; k < f.n; ++k) {
        const int4 rec = records[tex[k]];
        __global const float *U0 = U + (size_t)rec.x * M1 * M1 + cell.s0 * M1;
        __global const float *U1 = U + (size_t)rec.x * M1 * M1 + cell.s1 * M1;
        __global const float *V0 = V + (size_t)rec.x * M2 * M2 + cell.s2 * M2;
        __global const float *V1 = V + (size_t)rec.x * M2 * M2 + cell.s3 * M2;
        const int end = rec.y + min(rec.z, MAXK);
        for (int t = rec.y; t < end; ++t) {
            const float4 cf = coefs[t];
            const uint rc = as_uint(cf.w);
            const int r = rc & 0xFFFFu, c = rc >> 16;
            const float g = tw[k] * mix(U0[r], U1[r], fr.x) * mix(V0[c], V1[c], fr.y);
            acc[0] = fma(g, cf.x, acc[0]);
#if NC == 3
            acc[1] = fma(g, cf.y, acc[1]);
            acc[2] = fma(g, cf.z, acc[2]);
#endif
        }
    }
    store(out, p, acc);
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
    float acc[NC];
    for (int c = 0; c < NC; ++c) acc[c] = 0.0f;
    const int o = pix_object[p];
    if (o < 0) { store(out, p, acc); return; }
    const Footprint f = footprint(objects, atlas, o, pix_uv[p]);
    float2 fr;
    const int4 cell = direction_cells(pix_dir[p].xyz, &fr);
    const int tex[4] = {f.tex.s0, f.tex.s1, f.tex.s2, f.tex.s3};
    const float tw[4] = {f.w.s0, f.w.s1, f.w.s2, f.w.s3};
    const float w00 = (1 - fr.x) * (1 - fr.y), w01 = (1 - fr.x) * fr.y, w10 = fr.x * (1 - fr.y), w11 = fr.x * fr.y;
    for (int k = 0; k < f.n; ++k) {
        __global const float *H = radiance + (size_t)tex[k] * M1 * M2 * NC;
        for (int c = 0; c < NC; ++c) {
            const float h = w00 * H[(cell.s0 * M2 + cell.s2) * NC + c] + w01 * H[(cell.s0 * M2 + cell.s3) * NC + c]
                          + w10 * H[(cell.s1 * M2 + cell.s2) * NC + c] + w11 * H[(cell.s1 * M2 + cell.s3) * NC + c];
            acc[c] = fma(tw[k], h, acc[c]);
        }
    }
    store(out, p, acc);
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
    for (int c = 0; c < NC; ++c) out[(size_t)p * NC + c] = v;
}
