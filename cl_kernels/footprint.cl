/* footprint.cl — the lookup every shader shares; a shading program is common.cl + footprint.cl +
 * one codec's texel file (eob_shade.cl, raw_shade.cl, cpca_shade.cl) + shade.cl, the one kernel.
 *
 * Compile-time constants: M1, M2 (directions), NC (channels).
 *
 * One work-item per pixel p of the G-buffer (object o, uv, view direction d in o's shading frame):
 *  1. background (o < 0): zero (the passes run over a list of the object pixels, PIXELS: a
 *     background pixel gets no work-item, its zero comes from the frame's buffer);
 *  2. texels: the four atlas texels around uv (texel (row, col) is centred at uv = ((col + .5) /
 *     cols, (row + .5) / rows)), bilinear weights renormalised over the valid ones only, so
 *     nothing bleeds from off-chart texels and chart seams do not show; the atlas image maps a
 *     texel to its record in O(1) (texel_k);
 *  3. directions: d -> (xi1, xi2) in the square (common.cl), bilinear between the cell centres
 *     ((i + .5) / M1, (j + .5) / M2), clamped at the square's edges (pixel_prologue);
 *  4. what each valid texel contributes at those directions: the codec's shade_texel;
 *  5. radiance = weighted sum over the texels, renormalised and clamped at 0 (store).
 *
 * PoCL's default work-group code vectorises across work-items only while the kernel keeps to
 * plain scalar code: loop-carried accumulators are scalars (not vectors or private arrays) and
 * indices are int. LLVM 15's loop vectoriser cannot widen a value of vector type either: one
 * float2 load of uv, one float4 of a direction or an int4 record, a length() of a float2, and the
 * whole kernel runs scalar. So the G-buffer, the objects and every table the per-pixel passes read
 * are arrays of one scalar type, read as scalars (tables in planes: the host transposes them once;
 * the frame is written in channel planes too, as interleaved stores are slower, while interleaved
 * G-buffer loads cost nothing), the direction map is written in scalars (common.cl),
 * the lookups are branch-free selects, the helpers return scalars or structs of scalars,
 * shade_texel adds to the kernel's scalar accumulators (always inlined, so they stay scalars: the
 * inliner alone left CPCA's shade_texel a call), and the host keeps every array of a launch below
 * 2^31 elements. The single-pass shaders (EOB, CPCA) loop over each texel's coefficients, an inner
 * loop of varying length that the vectoriser does not take: they run scalar. docs/kernels.md has
 * the figures.
 */

/* The G-buffer and the scene's geometry as every shading kernel takes them, in arrays of one scalar
 * type each (see the note on PoCL's vectoriser above):
 *   pix_object (P,) object slot, -1 background;  pix_uv (P, 2) u, v;  pix_dir (P, 3) the view
 *   direction x, y, z: the GBuffer's own arrays, uploaded as they are (read as scalars at strides 2
 *   and 3, which vectorise, so the host need not transpose them into planes);
 *   objects (3, n_objects) rows, cols, first atlas entry;  atlas: the concatenated atlas images
 *   (texel record or -1; the host appends one -1, so index 0 is always readable). */
#define GBUFFER \
    __global const int *pix_object, __global const float *pix_uv, __global const float *pix_dir, \
    __global const int *objects, const int n_objects, __global const int *atlas
#define GBUFFER_ARGS pix_object, pix_uv, pix_dir, objects, n_objects, atlas

/* The pixels a per-pixel pass shades: the G-buffer's object pixels, listed on the device
 * (pixels.cl; pixel numbers, in an order of no account). One work-item per listed pixel, so the
 * background costs no work-item: the
 * passes are branch-free (computed whether a pixel is valid or not, see the note above), and a
 * frame where objects cover a seventh of the pixels would otherwise pay for all of them. */
#define PIXELS __global const int *pix_list, const int n_list

/* What every shader needs of a pixel: its object slot (-1: the background; the rest is computed
 * anyway, branch-free, and its texels come out invalid), uv, and the four direction cells around
 * its view direction (i0|i1, j0|j1), the fractions between them, their bilinear weights and cell
 * numbers i * M2 + j in an HRDF of M1 x M2 cells. */
typedef struct {
    int o;
    float u, v;
    int i0, i1, j0, j1;
    float fa, fb;
    float w00, w01, w10, w11;       /* cells (i0 j0), (i0 j1), (i1 j0), (i1 j1) */
    int c00, c01, c10, c11;
} pixel_t;

inline __attribute__((always_inline)) pixel_t pixel_prologue(__global const int *pix_object, __global const float *pix_uv,
                                                             __global const float *pix_dir, int p)
{
    pixel_t px;
    px.o = pix_object[p];
    px.u = pix_uv[2 * p];
    px.v = pix_uv[2 * p + 1];
    float su, sv;
    slfcl_hemisphere_to_square_xyz(pix_dir[3 * p], pix_dir[3 * p + 1], pix_dir[3 * p + 2], &su, &sv);
    /* cell coordinates (xi1 * M1 - 0.5, xi2 * M2 - 0.5): their floor gives the cells, clamped at
       the square's edges, the rest the weights */
    const float a = su * M1 - 0.5f, b = sv * M2 - 0.5f;
    const float fla = floor(a), flb = floor(b);
    const int i = (int)fla, j = (int)flb;
    px.i0 = clamp(i, 0, M1 - 1); px.i1 = clamp(i + 1, 0, M1 - 1);
    px.j0 = clamp(j, 0, M2 - 1); px.j1 = clamp(j + 1, 0, M2 - 1);
    px.fa = a - fla;
    px.fb = b - flb;
    px.w00 = (1 - px.fa) * (1 - px.fb); px.w01 = (1 - px.fa) * px.fb;
    px.w10 = px.fa * (1 - px.fb); px.w11 = px.fa * px.fb;
    px.c00 = px.i0 * M2 + px.j0; px.c01 = px.i0 * M2 + px.j1;
    px.c10 = px.i1 * M2 + px.j0; px.c11 = px.i1 * M2 + px.j1;
    return px;
}

/* Texel k (0..3) of the 2 x 2 around the pixel's uv: its atlas entry, or -1 where it is outside
 * the atlas or of zero weight (or the pixel is background); *w its bilinear weight. Branch-free:
 * an invalid neighbour reads entry 0 and is masked. */
inline __attribute__((always_inline)) int atlas_entry(__global const int *objects, int n_objects, const pixel_t *px,
                                                      int k, float *w)
{
    const int o = px->o < 0 ? 0 : px->o;
    const int rows = objects[o], cols = objects[n_objects + o], base = objects[2 * n_objects + o];
    const float tx = px->u * cols - 0.5f, ty = px->v * rows - 0.5f;
    const float fx0 = floor(tx), fy0 = floor(ty);
    const float fx = tx - fx0, fy = ty - fy0;
    const int dx = k & 1, dy = k >> 1;
    const int x = (int)fx0 + dx, y = (int)fy0 + dy;
    const float wk = (dx ? fx : 1.0f - fx) * (dy ? fy : 1.0f - fy);
    const int inside = px->o >= 0 && wk > 0.0f && x >= 0 && y >= 0 && x < cols && y < rows;
    *w = inside ? wk : 0.0f;
    return inside ? base + y * cols + x : -1;
}

/* Texel k's record (-1: none, or off the charts) and *w its weight (0 where -1). */
inline __attribute__((always_inline)) int texel_k(__global const int *objects, int n_objects, __global const int *atlas,
                                                  const pixel_t *px, int k, float *w)
{
    const int e = atlas_entry(objects, n_objects, px, k, w);
    const int rec = atlas[e < 0 ? 0 : e];
    const int tex = e < 0 ? -1 : rec;
    *w = tex < 0 ? 0.0f : *w;
    return tex;
}

/* The bilinear interpolation of one channel's values at the four cells, in form F (0, 1, 2) of
 * three algebraically equal forms: a shader interpolates channel c in form c. Three identical
 * expression trees would be fused by LLVM's SLP pass into 2-wide vectors before PoCL builds its
 * work-item loop, and that loop then is not vectorised; the forms differ by float rounding only. */
inline __attribute__((always_inline)) float bilerp(int F, float x00, float x01, float x10, float x11, const pixel_t *px)
{
    const float fa = px->fa, fb = px->fb;
    if (F == 0) return (1.0f - fa) * ((1.0f - fb) * x00 + fb * x01) + fa * ((1.0f - fb) * x10 + fb * x11);
    if (F == 1) {
        const float y0 = x00 + fb * (x01 - x00), y1 = x10 + fb * (x11 - x10);
        return y0 + fa * (y1 - y0);
    }
    return px->w00 * x00 + px->w01 * x01 + px->w10 * x10 + px->w11 * x11;
}

/* The pixel's radiance into out (NC planes of `stride` values): the accumulated sums renormalised
 * over the valid texels, clamped at 0. */
inline __attribute__((always_inline)) void store(__global float *out, int p, int stride, float a0, float a1, float a2,
                                                 float wsum)
{
    const float s = wsum > 0.0f ? 1.0f / wsum : 0.0f;
    out[p] = fmax(a0 * s, 0.0f);
#if NC == 3
    out[stride + p] = fmax(a1 * s, 0.0f);
    out[2 * stride + p] = fmax(a2 * s, 0.0f);
#endif
}
