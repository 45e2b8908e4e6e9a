/* cpca_shade.cl — deferred shading of CPCA-coded surface light fields (the baseline's shader,
 * for a fair speed comparison with shade.cl's shade_eob).
 *
 * The program is common.cl + footprint.cl + this file, so the texel footprint (texel2), the
 * direction lookup (pixel_prologue) and the final renormalised store are footprint.cl's, as for
 * shade.cl: the interpolation is the same by construction.
 * Compile-time constants: M1, M2, NC, and MAXQ (the scene's largest component count, a bound
 * against damaged tables).
 *
 * One work-item per pixel p of the G-buffer (object o, uv, view direction d), steps 1-3 and 5 as
 * footprint.cl says; step 4, per texel t (cluster k, weights w_t1..w_tq): the HRDF at each of the
 * four direction cells, H[cell] = mean_k[cell] + sum_j w_tj * component_kj[cell] (one accumulator
 * per cell and channel, so each component costs 4 * NC loads and FMAs), clamped at 0 per cell as
 * the decoder clamps the decoded HRDF, then bilinear between the cells.
 *
 * Tables (real units, float32, decoded once on the host from the file's float16 mantissas and
 * power-of-two exponents): per texel one int4 record (cluster, first weight, q, first component
 * row); weights one after the other per texel; means (K, M1, M2, NC) and components
 * (sum q_k, M1, M2, NC) in C order, so a cell's NC channels lie together. Plain scalar code
 * (scalar accumulators, int indices; see footprint.cl's note on PoCL's vectoriser); the host
 * keeps every table below 2^31 elements.
 */

#define CPCA_D (M1 * M2 * NC)

__kernel void shade_cpca(
    __global const int *pix_object,     /* (P,) object slot, -1 background */
    __global const float2 *pix_uv,      /* (P,) */
    __global const float4 *pix_dir,     /* (P,) direction to the camera, shading frame (xyz) */
    __global const int4 *objects,       /* (n_objects,) rows, cols, first atlas entry, - */
    __global const int *atlas,          /* concatenated atlas images: texel record or -1 */
    __global const int4 *records,       /* (n_texels,) cluster, first weight, q, first component */
    __global const float *weights,      /* (sum over texels of q,) */
    __global const float *means,        /* (n_clusters, CPCA_D) */
    __global const float *comps,        /* (n_components, CPCA_D) */
    const int n_pix,
    __global float *out)                /* (P, NC) */
{
    const int p = get_global_id(0);
    if (p >= n_pix) return;
    float a0 = 0.0f, a1 = 0.0f, a2 = 0.0f, wsum = 0.0f;
    float2 uv, fr;
    int4 cell;
    const int o = pixel_prologue(pix_object, pix_uv, pix_dir, p, &uv, &cell, &fr);
    if (o >= 0) {
        const float4 cw = cell_weights(fr);
        const int4 co = cell_offsets(cell);
        const float w00 = cw.s0, w01 = cw.s1, w10 = cw.s2, w11 = cw.s3;   /* scalars: see footprint.cl */
        const int c00 = co.s0, c01 = co.s1, c10 = co.s2, c11 = co.s3;
        for (int k = 0; k < 4; ++k) {
            const int2 tw = texel2(objects, atlas, o, uv, k);
            const int tex = tw.x;
            const float w = as_float(tw.y);
            if (tex < 0) continue;
            wsum += w;
            const int4 rec = records[tex];
            const int q = min(rec.z, MAXQ);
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
            a0 = fma(w, w00 * fmax(h00, 0.0f) + w01 * fmax(h01, 0.0f) + w10 * fmax(h10, 0.0f) + w11 * fmax(h11, 0.0f), a0);
#if NC == 3
            a1 = fma(w, w00 * fmax(g00, 0.0f) + w01 * fmax(g01, 0.0f) + w10 * fmax(g10, 0.0f) + w11 * fmax(g11, 0.0f), a1);
            a2 = fma(w, w00 * fmax(b00, 0.0f) + w01 * fmax(b01, 0.0f) + w10 * fmax(b10, 0.0f) + w11 * fmax(b11, 0.0f), a2);
#endif
        }
    }
    store(out, p, a0, a1, a2, wsum);
}
