/* eob_shade.cl — what one texel of an EOB-coded light field adds (program: footprint.cl, this
 * file, shade.cl: the single-pass shader). The renderer's default shades through the per-frame
 * cache of decoded cells (cells.cl, eob_cells.cl) and uses shade_texel_capped for the pixels the
 * cache misses.
 * Compile-time constant MAXK: the scene's largest coefficient count, a bound against damaged tables.
 *
 * The direction interpolation is separable, H(xi) = sum_t s_t * lerp(U[i0, r_t], U[i1, r_t])
 * * lerp(V[j0, c_t], V[j1, c_t]), the exact bilinear interpolation of the decoded HRDF at no extra
 * cost per coefficient. Per texel one int4 record (exemplar, first coefficient, count, -); per
 * coefficient one 16-byte float4 (values of up to three channels, and the packed index
 * r | c << 16 in the last lane), so a coefficient is one load. A texel's coefficients are stored
 * in order of significance (largest energy first, slfcl.eob.codec's shading_tables), so the first
 * `cap` of them are the level of detail's coarser code. Neighbouring pixels hit the same or
 * neighbouring texels, whose coefficients lie together, and the exemplars of a cluster, shared by
 * many texels, stay in cache. docs/kernels.md has the variants measured. With SEGMENTS defined (a
 * scene with files coded in blocks) a texel is a weighted sum of coded rows (below).
 */

#ifdef SEGMENTS
/* A scene with files coded in blocks (slfcl.eob.blocks): a texel's coded HRDF is a weighted sum of
 * coded rows, y = sum_q P[p, q] y_q (its block's bands; a texel coded alone: its own row, weight 1),
 * each row coded as a texel is: per texel one int4 (first segment, segments, their largest count,
 * -), per segment one int4 (exemplar, first coefficient, count, weight as float bits). */
#define SHADE_TABLES \
    __global const int4 *records,       /* (n_texels,) first segment, segment count, largest count, - */ \
    __global const int4 *segments,      /* (n_segments,) exemplar, first coefficient, count, weight bits */ \
    __global const float4 *coefs,       /* (n_coefs,) values (NC of 3 lanes), index r | c << 16 */ \
    __global const float *U,            /* (n_exemplars, M1, M1) */ \
    __global const float *V,            /* (n_exemplars, M2, M2) */ \
    __global const float4 *transfer     /* (n_objects,) 1/g, e^g, e, g of each object's coded values */
#define SHADE_TABLE_ARGS records, segments, coefs, U, V, transfer
#else
#define SHADE_TABLES \
    __global const int4 *records,       /* (n_texels,) exemplar, first coefficient, count, - */ \
    __global const float4 *coefs,       /* (n_coefs,) values (NC of 3 lanes), index r | c << 16 */ \
    __global const float *U,            /* (n_exemplars, M1, M1) */ \
    __global const float *V,            /* (n_exemplars, M2, M2) */ \
    __global const float4 *transfer     /* (n_objects,) 1/g, e^g, e, g of each object's coded values */
#define SHADE_TABLE_ARGS records, coefs, U, V, transfer
#endif

/* A texel coded through a transfer (slfcl.transfer, g < 1): y at the four direction cells around
 * the view (one pass over the coefficients, four products each), each taken back to radiance,
 * H = (max(y, 0) + e^g)^(1/g) - e, then interpolated bilinearly: the bilinear interpolation of the
 * decoded HRDF, as for linear files (interpolating y and taking the pixel back would darken
 * contrasty HRDFs: the inverse transfer is convex). */
inline float transfer_back(float y, float4 t)
{
    const float x = fmax(y, 0.0f) + t.y;
    /* g = 1/3 (the default) and 1/2: products, not a pow (a library call per value on PoCL) */
    const float h = t.x == 3.0f ? x * x * x : t.x == 2.0f ? x * x : pow(x, t.x);
    return fmax(h - t.z, 0.0f);
}

inline float corners_back(float y00, float y01, float y10, float y11, float fa, float fb, float4 t)
{
    const float h00 = transfer_back(y00, t), h01 = transfer_back(y01, t);
    const float h10 = transfer_back(y10, t), h11 = transfer_back(y11, t);
    return (1.0f - fa) * ((1.0f - fb) * h00 + fb * h01) + fa * ((1.0f - fb) * h10 + fb * h11);
}

#ifdef SEGMENTS
/* The first min(count, cap) coefficients of each segment of texel tex at the pixel's directions,
 * each segment's products scaled by its weight and summed before the texel's value is taken back
 * (the transfer is of the texel's y, not of a band's), weight w, added to a0..a2. */
inline __attribute__((always_inline)) void shade_texel_capped(float *a0, float *a1, float *a2, int tex, float w, const pixel_t *px,
                                                              int cap, SHADE_TABLES)
{
    if (tex < 0) return;
    const int4 rec = records[tex];
    const float fa = px->fa, fb = px->fb;
    const float4 tr = transfer[px->o];
    const int lin = tr.w == 1.0f;
    float s0 = 0.0f, s1 = 0.0f, s2 = 0.0f;      /* linear: the interpolated value */
    float4 y0 = 0.0f, y1 = 0.0f, y2 = 0.0f;     /* else y at the corners (00, 01, 10, 11), per channel */
    for (int g = rec.x; g < rec.x + rec.y; ++g) {
        const int4 seg = segments[g];
        const float ws = as_float(seg.w);
        const int ex = seg.x, first = seg.y, end = seg.y + min(min(seg.z, MAXK), cap);
        __global const float *U0 = U + ex * M1 * M1 + px->i0 * M1;
        __global const float *U1 = U + ex * M1 * M1 + px->i1 * M1;
        __global const float *V0 = V + ex * M2 * M2 + px->j0 * M2;
        __global const float *V1 = V + ex * M2 * M2 + px->j1 * M2;
        for (int t = first; t < end; ++t) {
            const float4 cf = coefs[t];
            const uint rc = as_uint(cf.w);
            const int r = rc & 0xFFFFu, c = rc >> 16;
            if (lin) {
                const float ur = U0[r] + fa * (U1[r] - U0[r]), vc = V0[c] + fb * (V1[c] - V0[c]);
                const float gg = ws * ur * vc;
                s0 = fma(gg, cf.x, s0);
                s1 = fma(gg, cf.y, s1);
                s2 = fma(gg, cf.z, s2);
            } else {
                const float u0 = ws * U0[r], u1 = ws * U1[r], v0 = V0[c], v1 = V1[c];
                const float4 p = (float4)(u0, u0, u1, u1) * (float4)(v0, v1, v0, v1);
                y0 = fma(p, (float4)cf.x, y0);
                y1 = fma(p, (float4)cf.y, y1);
                y2 = fma(p, (float4)cf.z, y2);
            }
        }
    }
    if (lin) {
        *a0 = fma(w, s0, *a0);
        *a1 = fma(w, s1, *a1);
        *a2 = fma(w, s2, *a2);
        return;
    }
    *a0 += w * corners_back(y0.x, y0.y, y0.z, y0.w, fa, fb, tr);
#if NC == 3
    *a1 += w * corners_back(y1.x, y1.y, y1.z, y1.w, fa, fb, tr);
    *a2 += w * corners_back(y2.x, y2.y, y2.z, y2.w, fa, fb, tr);
#endif
}
#else
/* The first min(count, cap) coefficients of texel tex (stored in order of significance: a prefix is
 * a coarser code, the level of detail) at the pixel's directions, weight w, added to a0..a2. */
inline __attribute__((always_inline)) void shade_texel_capped(float *a0, float *a1, float *a2, int tex, float w, const pixel_t *px,
                                                              int cap, SHADE_TABLES)
{
    if (tex < 0) return;                        /* no texel: this shader runs scalar anyway (footprint.cl) */
    const int4 rec = records[tex];
    const int ex = rec.x, first = rec.y, end = rec.y + min(min(rec.z, MAXK), cap);
    const float fa = px->fa, fb = px->fb;
    __global const float *U0 = U + ex * M1 * M1 + px->i0 * M1;
    __global const float *U1 = U + ex * M1 * M1 + px->i1 * M1;
    __global const float *V0 = V + ex * M2 * M2 + px->j0 * M2;
    __global const float *V1 = V + ex * M2 * M2 + px->j1 * M2;
    const float4 tr = transfer[px->o];
    if (tr.w == 1.0f) {                         /* linear: separable interpolation, one product */
        float s0 = *a0, s1 = *a1, s2 = *a2;     /* scalar loop-carried accumulators */
        for (int t = first; t < end; ++t) {
            const float4 cf = coefs[t];
            const uint rc = as_uint(cf.w);
            const int r = rc & 0xFFFFu, c = rc >> 16;
            const float ur = U0[r] + fa * (U1[r] - U0[r]), vc = V0[c] + fb * (V1[c] - V0[c]);
            const float g = w * ur * vc;
            s0 = fma(g, cf.x, s0);
            s1 = fma(g, cf.y, s1);
            s2 = fma(g, cf.z, s2);
        }
        *a0 = s0; *a1 = s1; *a2 = s2;
        return;
    }
    float4 y0 = 0.0f, y1 = 0.0f, y2 = 0.0f;     /* y at the corners (00, 01, 10, 11), per channel */
    for (int t = first; t < end; ++t) {
        const float4 cf = coefs[t];
        const uint rc = as_uint(cf.w);
        const int r = rc & 0xFFFFu, c = rc >> 16;
        const float u0 = U0[r], u1 = U1[r], v0 = V0[c], v1 = V1[c];
        const float4 p = (float4)(u0, u0, u1, u1) * (float4)(v0, v1, v0, v1);
        y0 = fma(p, (float4)cf.x, y0);
        y1 = fma(p, (float4)cf.y, y1);
        y2 = fma(p, (float4)cf.z, y2);
    }
    *a0 += w * corners_back(y0.x, y0.y, y0.z, y0.w, fa, fb, tr);
#if NC == 3
    *a1 += w * corners_back(y1.x, y1.y, y1.z, y1.w, fa, fb, tr);
    *a2 += w * corners_back(y2.x, y2.y, y2.z, y2.w, fa, fb, tr);
#endif
}

#endif

inline __attribute__((always_inline)) void shade_texel(float *a0, float *a1, float *a2, int tex, float w, const pixel_t *px, SHADE_TABLES)
{
    shade_texel_capped(a0, a1, a2, tex, w, px, MAXK, SHADE_TABLE_ARGS);
}
