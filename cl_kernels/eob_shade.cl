/* eob_shade.cl — what one texel of an EOB-coded light field adds (program: footprint.cl, this
 * file, shade.cl). Compile-time constant MAXK: the scene's largest coefficient count, a bound
 * against damaged tables.
 *
 * The direction interpolation is separable, H(xi) = sum_t s_t * lerp(U[i0, r_t], U[i1, r_t])
 * * lerp(V[j0, c_t], V[j1, c_t]), the exact bilinear interpolation of the decoded HRDF at no extra
 * cost per coefficient. Per texel one int4 record (exemplar, first coefficient, count, -); per
 * coefficient one 16-byte float4 (values of up to three channels, and the packed index
 * r | c << 16 in the last lane), so a coefficient is one load. Neighbouring pixels hit the same or
 * neighbouring texels, whose coefficients lie together, and the exemplars of a cluster, shared by
 * many texels, stay in cache.
 */

#define SHADE_TABLES \
    __global const int4 *records,       /* (n_texels,) exemplar, first coefficient, count, - */ \
    __global const float4 *coefs,       /* (n_coefs,) values (NC of 3 lanes), index r | c << 16 */ \
    __global const float *U,            /* (n_exemplars, M1, M1) */ \
    __global const float *V,            /* (n_exemplars, M2, M2) */ \
    __global const float4 *transfer     /* (n_objects,) 1/g, e^g, e, g of each object's coded values */
#define SHADE_TABLE_ARGS records, coefs, U, V, transfer
#define SHADE_FINISH 1

inline __attribute__((always_inline)) void shade_texel(float *a0, float *a1, float *a2, int tex, float w, const pixel_t *px, SHADE_TABLES)
{
    const int4 rec = records[tex];
    const int ex = rec.x, first = rec.y, end = rec.y + min(rec.z, MAXK);
    const float fa = px->fa, fb = px->fb;
    __global const float *U0 = U + ex * M1 * M1 + px->i0 * M1;
    __global const float *U1 = U + ex * M1 * M1 + px->i1 * M1;
    __global const float *V0 = V + ex * M2 * M2 + px->j0 * M2;
    __global const float *V1 = V + ex * M2 * M2 + px->j1 * M2;
    float s0 = *a0, s1 = *a1, s2 = *a2;        /* scalar loop-carried accumulators */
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
}

/* The pixel's coded value y, interpolated over texels and directions, back to radiance:
 * H = (max(y, 0) + e^g)^(1/g) - e (slfcl.transfer); g = 1 (linear files): y itself. */
inline float transfer_back(float y, float4 t)
{
    return fmax(pow(fmax(y, 0.0f) + t.y, t.x) - t.z, 0.0f);
}

inline __attribute__((always_inline)) void shade_finish(float *a0, float *a1, float *a2, int o, SHADE_TABLES)
{
    const float4 t = transfer[o];
    if (t.w == 1.0f) return;
    *a0 = transfer_back(*a0, t);
#if NC == 3
    *a1 = transfer_back(*a1, t);
    *a2 = transfer_back(*a2, t);
#endif
}
