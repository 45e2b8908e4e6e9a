/* footprint.cl — the lookup every shader shares (listed after common.cl by each shading program).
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
 *  4. radiance = weighted sum over the texels, renormalised and clamped at 0 (store).
 * What a texel contributes at the four direction cells is each codec's own (shade.cl, cpca_shade.cl).
 *
 * PoCL's default work-group code vectorises across work-items only while the kernel keeps to
 * plain scalar code: loop-carried accumulators are scalars (not vectors or private arrays) and
 * indices are int (a size_t index in the final stores alone measured 20x slower). So the helpers
 * below return small values, the 2 x 2 texel loop and its accumulators stay in each kernel, and
 * the host keeps every array of a launch below 2^31 elements.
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

/* The per-pixel prologue of every shader: pixel p's object slot (returned; -1 for the background,
 * and then nothing else is read), its uv, the four direction cells around its view direction
 * (*cell: i0, i1, j0, j1) and the fractions between them (*fr). */
inline int pixel_prologue(__global const int *pix_object, __global const float2 *pix_uv,
                          __global const float4 *pix_dir, int p, float2 *uv, int4 *cell, float2 *fr)
{
    const int o = pix_object[p];
    if (o < 0) return o;
    *uv = pix_uv[p];
    const float2 ab = direction_cell_coords(pix_dir[p].xyz);
    *fr = ab - floor(ab);
    *cell = direction_cells(ab);
    return o;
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
