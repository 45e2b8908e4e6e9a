/* eob.glsl — what one texel of an EOB-coded light field adds: cl_kernels/eob_shade.cl's
 * shade_texel_capped. H at the pixel's directions = sum_t U[i, r_t] s_t V[j, c_t] over the
 * texel's first min(count, MAXK, u_cap) coefficients (stored in order of significance: a prefix is
 * the level of detail's coarser code). Linear files interpolate U and V rows (separable, exact);
 * a file coded through a transfer (g < 1) takes y at the four direction cells back to radiance,
 * (max(y, 0) + e^g)^(1/g) - e, then interpolates bilinearly (the decoded HRDF's interpolation). */

uniform highp isampler2D t_records;   /* per texel: exemplar, first coefficient, count, 0 */
uniform highp sampler2D t_coefs;      /* per coefficient: values (NC of 3), direction index r * M2 + c */
uniform highp sampler2D t_U;          /* (n_exemplars, M1 columns, M1 + 1 cells): rows clamp(i), clamp(i + 1) */
uniform highp sampler2D t_V;          /* likewise for V, M2 */
uniform highp sampler2D t_transfer;   /* per object: 1/g, e^g, e, g */

float transfer_back(float y, vec4 t)
{
    float x = max(y, 0.0) + t.y;
    float h = t.x == 3.0 ? x * x * x : t.x == 2.0 ? x * x : pow(x, t.x);
    return max(h - t.z, 0.0);
}

vec3 shade_texel(int tex, Pixel px)
{
    ivec4 rec = FETCH(t_records, tex);
    int ex = rec.x, first = rec.y, end = rec.y + min(min(rec.z, MAXK), u_cap);
    int ub = ex * M1 * (M1 + 1) + px.i + 1, vb = ex * M2 * (M2 + 1) + px.j + 1;
    vec4 tr = FETCH(t_transfer, px.o);
    if (tr.w == 1.0) {
        vec3 s = vec3(0.0);
        for (int t = first; t < end; ++t) {
            vec4 cf = FETCH(t_coefs, t);
            int idx = int(cf.w);
            int r = idx / M2, c = idx - (idx / M2) * M2;
            vec2 a = FETCH(t_U, ub + r * (M1 + 1)).xy, b = FETCH(t_V, vb + c * (M2 + 1)).xy;
            float ur = a.x + px.fa * (a.y - a.x), vc = b.x + px.fb * (b.y - b.x);
            s += (ur * vc) * cf.xyz;
        }
        return s;
    }
    vec4 y0 = vec4(0.0), y1 = vec4(0.0), y2 = vec4(0.0);     /* y at the cells 00, 01, 10, 11 */
    for (int t = first; t < end; ++t) {
        vec4 cf = FETCH(t_coefs, t);
        int idx = int(cf.w);
        int r = idx / M2, c = idx - (idx / M2) * M2;
        vec2 a = FETCH(t_U, ub + r * (M1 + 1)).xy, b = FETCH(t_V, vb + c * (M2 + 1)).xy;
        vec4 p = vec4(a.x, a.x, a.y, a.y) * vec4(b.x, b.y, b.x, b.y);
        y0 += p * cf.x;
        y1 += p * cf.y;
        y2 += p * cf.z;
    }
    float h0 = bilerp(transfer_back(y0.x, tr), transfer_back(y0.y, tr), transfer_back(y0.z, tr), transfer_back(y0.w, tr), px);
#if NC == 3
    float h1 = bilerp(transfer_back(y1.x, tr), transfer_back(y1.y, tr), transfer_back(y1.z, tr), transfer_back(y1.w, tr), px);
    float h2 = bilerp(transfer_back(y2.x, tr), transfer_back(y2.y, tr), transfer_back(y2.z, tr), transfer_back(y2.w, tr), px);
    return vec3(h0, h1, h2);
#else
    return vec3(h0);
#endif
}
