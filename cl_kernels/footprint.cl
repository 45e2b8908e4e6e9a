/* footprint.cl — the lookup every shader shares; a shading program is common.cl + footprint.cl +
 * one codec's texel file (eob_shade.cl, raw_shade.cl, cpca_shade.cl) + shade.cl, the one kernel.
 *
 * Compile-time constants: M1, M2 (directions), NC (channels).
 *
 * One work-item per pixel p of the G-buffer (object o, uv, view direction d in o's shading frame):
 *  1. background (o < 0): zero;
 *  2. texels: the four atlas texels around uv (texel (row, col) is centred at uv = ((col + .5) /
 *     cols, (row + .5) / rows)), bilinear weights renormalised over the valid ones only, so
 *     nothing bleeds from off-chart texels and chart seams do not show; the atlas image maps a
 *     texel to its record in O(1) (texel2);
 *  3. directions: d -> (xi1, xi2) in the square (common.cl), bilinear between the cell centres
 *     ((i + .5) / M1, (j + .5) / M2), clamped at the square's edges (pixel_prologue);
 *  4. what each valid texel contributes at those directions: the codec's shade_texel;
 *  5. radiance = weighted sum over the texels, renormalised and clamped at 0 (store).
 *
 * PoCL's default work-group code vectorises across work-items only while the kernel keeps to
 * plain scalar code: loop-carried accumulators are scalars (not vectors or private arrays) and
 * indices are int (a size_t index in the final stores alone measured 20x slower). So the helpers
 * return small values or structs of scalars, shade_texel adds to the kernel's scalar accumulators
 * (inlined, they stay scalars), and the host keeps every array of a launch below 2^31 elements.
 */

/* Neighbour k (0..3) of the 2 x 2 texels around uv in object o: (its record, or -1 where it is
 * outside the atlas, off the charts or of zero weight; the bits of its bilinear weight). */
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
 * gives the cells of the bilinear lookup, the rest their weights. The map runs once per pixel. */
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

/* What every shader needs of a pixel: its object slot (-1: the background, then nothing else is
 * set), uv, and the four direction cells around its view direction (i0|i1, j0|j1), the fractions
 * between them, their bilinear weights and their offsets in an HRDF of (M1, M2, NC) values. */
typedef struct {
    int o;
    float2 uv;
    int i0, i1, j0, j1;
    float fa, fb;
    float w00, w01, w10, w11;       /* cells (i0 j0), (i0 j1), (i1 j0), (i1 j1) */
    int c00, c01, c10, c11;
} pixel_t;

inline pixel_t pixel_prologue(__global const int *pix_object, __global const float2 *pix_uv,
                              __global const float4 *pix_dir, int p)
{
    pixel_t px;
    px.o = pix_object[p];
    if (px.o < 0) return px;
    px.uv = pix_uv[p];
    const float2 ab = direction_cell_coords(pix_dir[p].xyz);
    const int4 cell = direction_cells(ab);
    px.i0 = cell.s0; px.i1 = cell.s1; px.j0 = cell.s2; px.j1 = cell.s3;
    px.fa = ab.x - floor(ab.x);
    px.fb = ab.y - floor(ab.y);
    px.w00 = (1 - px.fa) * (1 - px.fb); px.w01 = (1 - px.fa) * px.fb;
    px.w10 = px.fa * (1 - px.fb); px.w11 = px.fa * px.fb;
    px.c00 = (px.i0 * M2 + px.j0) * NC; px.c01 = (px.i0 * M2 + px.j1) * NC;
    px.c10 = (px.i1 * M2 + px.j0) * NC; px.c11 = (px.i1 * M2 + px.j1) * NC;
    return px;
}

/* The pixel's radiance: the accumulated sums renormalised over the valid texels, clamped at 0. */
inline void store(__global float *out, int p, float a0, float a1, float a2, float wsum)
{
    const float s = wsum > 0.0f ? 1.0f / wsum : 0.0f;
    out[p * NC] = fmax(a0 * s, 0.0f);
#if NC == 3
    out[p * NC + 1] = fmax(a1 * s, 0.0f);
    out[p * NC + 2] = fmax(a2 * s, 0.0f);
#endif
}
