/* cpca.glsl — what one texel of a CPCA-coded light field adds: cl_kernels/cpca_shade.cl. At each
 * of the four direction cells H = mean_k + sum_j w_j component_kj (the first min(q, MAXK, u_cap)
 * components: the level of detail), clamped at 0 per cell as the decoder clamps, then bilinear.
 * Means and components as M1 x M2 cells of NC channels, one fetch a cell (slfcl/view/tables.py). */

uniform highp isampler2D t_records;   /* per texel: cluster, first weight, q, first component */
uniform highp sampler2D t_weights;
uniform highp sampler2D t_means;      /* (n_clusters, M1, M2) x RGBA */
uniform highp sampler2D t_comps;      /* (n_components, M1, M2) x RGBA */

vec3 shade_texel(int tex, Pixel px)
{
    ivec4 rec = FETCH(t_records, tex);
    int q = min(min(rec.z, MAXK), u_cap);
    int c00 = px.i0 * M2 + px.j0, c01 = px.i0 * M2 + px.j1, c10 = px.i1 * M2 + px.j0, c11 = px.i1 * M2 + px.j1;
    int mu = rec.x * (M1 * M2);
    vec3 h00 = FETCH(t_means, mu + c00).rgb, h01 = FETCH(t_means, mu + c01).rgb;
    vec3 h10 = FETCH(t_means, mu + c10).rgb, h11 = FETCH(t_means, mu + c11).rgb;
    for (int j = 0; j < q; ++j) {
        float wj = FETCH(t_weights, rec.y + j).x;
        int r = (rec.w + j) * (M1 * M2);
        h00 += wj * FETCH(t_comps, r + c00).rgb;
        h01 += wj * FETCH(t_comps, r + c01).rgb;
        h10 += wj * FETCH(t_comps, r + c10).rgb;
        h11 += wj * FETCH(t_comps, r + c11).rgb;
    }
    vec3 h = (1.0 - px.fa) * ((1.0 - px.fb) * max(h00, 0.0) + px.fb * max(h01, 0.0))
           + px.fa * ((1.0 - px.fb) * max(h10, 0.0) + px.fb * max(h11, 0.0));
#if NC == 1
    h = vec3(h.x);
#endif
    return h;
}
