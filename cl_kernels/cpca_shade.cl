/* cpca_shade.cl — what one texel of a CPCA-coded light field adds (the baseline's shader, for a
 * fair speed comparison with EOB's; program: footprint.cl, this file, shade.cl, so the texel
 * footprint, the direction lookup and the renormalised store are the same by construction).
 * Compile-time constant MAXQ: the scene's largest component count, a bound against damaged tables.
 * cpca_cells.cl decodes a texel's cells for the renderer's cell cache (cells.cl).
 *
 * Per texel t (cluster k, weights w_t1..w_tq): the HRDF at each of the four direction cells,
 * H[cell] = mean_k[cell] + sum_j w_tj * component_kj[cell] (one accumulator per cell and channel,
 * so each component costs 4 * NC loads and FMAs), clamped at 0 per cell as the decoder clamps the
 * decoded HRDF, then bilinear between the cells.
 *
 * Tables (real units, float32, decoded once on the host from the file's float16 mantissas and
 * power-of-two exponents): per texel one int4 record (cluster, first weight, q, first component
 * row); weights one after the other per texel; means (K, M1, M2, NC) and components
 * (sum q_k, M1, M2, NC) in C order, so a cell's NC channels lie together. Plain scalar code
 * (scalar accumulators, int indices; see footprint.cl's note on PoCL's vectoriser); the host
 * keeps every table below 2^31 elements.
 */

#define CPCA_D (M1 * M2 * NC)

#define SHADE_TABLES \
    __global const int4 *records,       /* (n_texels,) cluster, first weight, q, first component */ \
    __global const float *weights,      /* (sum over texels of q,) */ \
    __global const float *means,        /* (n_clusters, CPCA_D) */ \
    __global const float *comps         /* (n_components, CPCA_D) */
#define SHADE_TABLE_ARGS records, weights, means, comps

/* The texel's first min(q, cap) components (the level of detail of cells.cl's callers; the
 * single pass takes the cap as MAXQ). */
inline __attribute__((always_inline)) void shade_texel_capped(float *a0, float *a1, float *a2, int tex, float w, const pixel_t *px,
                                                              int cap, SHADE_TABLES)
{
    const float w00 = px->w00, w01 = px->w01, w10 = px->w10, w11 = px->w11;
    if (tex < 0) return;                        /* no texel: this shader runs scalar anyway (footprint.cl) */
    const int c00 = px->c00 * NC, c01 = px->c01 * NC, c10 = px->c10 * NC, c11 = px->c11 * NC;
    const int4 rec = records[tex];
    const int q = min(min(rec.z, MAXQ), cap);
    __global const float *mu = means + rec.x * CPCA_D;
    __global const float *wt = weights + rec.y;
    __global const float *C = comps + rec.w * CPCA_D;
    float h00 = mu[c00], h01 = mu[c01], h10 = mu[c10], h11 = mu[c11];
#if NC == 3
    float g00 = mu[c00 + 1], g01 = mu[c01 + 1], g10 = mu[c10 + 1], g11 = mu[c11 + 1];
    float b00 = mu[c00 + 2], b01 = mu[c01 + 2], b10 = mu[c10 + 2], b11 = mu[c11 + 2];
#endif
    for (int j = 0; j < q; ++j) {
        const float wj = wt[j];
        const int r = j * CPCA_D;
        h00 = fma(wj, C[r + c00], h00);
        h01 = fma(wj, C[r + c01], h01);
        h10 = fma(wj, C[r + c10], h10);
        h11 = fma(wj, C[r + c11], h11);
#if NC == 3
        g00 = fma(wj, C[r + c00 + 1], g00);
        g01 = fma(wj, C[r + c01 + 1], g01);
        g10 = fma(wj, C[r + c10 + 1], g10);
        g11 = fma(wj, C[r + c11 + 1], g11);
        b00 = fma(wj, C[r + c00 + 2], b00);
        b01 = fma(wj, C[r + c01 + 2], b01);
        b10 = fma(wj, C[r + c10 + 2], b10);
        b11 = fma(wj, C[r + c11 + 2], b11);
#endif
    }
    *a0 = fma(w, w00 * fmax(h00, 0.0f) + w01 * fmax(h01, 0.0f) + w10 * fmax(h10, 0.0f) + w11 * fmax(h11, 0.0f), *a0);
#if NC == 3
    *a1 = fma(w, w00 * fmax(g00, 0.0f) + w01 * fmax(g01, 0.0f) + w10 * fmax(g10, 0.0f) + w11 * fmax(g11, 0.0f), *a1);
    *a2 = fma(w, w00 * fmax(b00, 0.0f) + w01 * fmax(b01, 0.0f) + w10 * fmax(b10, 0.0f) + w11 * fmax(b11, 0.0f), *a2);
#endif
}

inline __attribute__((always_inline)) void shade_texel(float *a0, float *a1, float *a2, int tex, float w, const pixel_t *px, SHADE_TABLES)
{
    shade_texel_capped(a0, a1, a2, tex, w, px, MAXQ, SHADE_TABLE_ARGS);
}
