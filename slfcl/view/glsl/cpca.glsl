/* cpca.glsl — what one texel of a CPCA-coded light field adds: cl_kernels/cpca_shade.cl. At each
 * of the four direction cells H = mean_k + sum_j w_j component_kj (the first min(q, MAXK, u_cap)
 * components: the level of detail), clamped at 0 per cell as the decoder clamps, then bilinear. */

#define CPCA_D (M1 * M2 * NC)

uniform highp isampler2D t_records;   /* per texel: cluster, first weight, q, first component */
uniform highp sampler2D t_weights;
uniform highp sampler2D t_means;      /* (n_clusters, CPCA_D), a cell's NC channels together */
uniform highp sampler2D t_comps;      /* (n_components, CPCA_D) */

vec3 shade_texel(int tex, Pixel px)
{
    ivec4 rec = FETCH(t_records, tex);
    int q = min(min(rec.z, MAXK), u_cap);
    int c00 = (px.i0 * M2 + px.j0) * NC, c01 = (px.i0 * M2 + px.j1) * NC;
    int c10 = (px.i1 * M2 + px.j0) * NC, c11 = (px.i1 * M2 + px.j1) * NC;
    vec3 h;
    for (int ch = 0; ch < NC; ++ch) {
        int mu = rec.x * CPCA_D + ch;
        float h00 = FETCH(t_means, mu + c00).x, h01 = FETCH(t_means, mu + c01).x;
        float h10 = FETCH(t_means, mu + c10).x, h11 = FETCH(t_means, mu + c11).x;
        for (int j = 0; j < q; ++j) {
            float wj = FETCH(t_weights, rec.y + j).x;
            int r = (rec.w + j) * CPCA_D + ch;
            h00 += wj * FETCH(t_comps, r + c00).x;
            h01 += wj * FETCH(t_comps, r + c01).x;
            h10 += wj * FETCH(t_comps, r + c10).x;
            h11 += wj * FETCH(t_comps, r + c11).x;
        }
        h[ch] = bilerp(max(h00, 0.0), max(h01, 0.0), max(h10, 0.0), max(h11, 0.0), px);
    }
#if NC == 1
    h = vec3(h.x);
#endif
    return h;
}
