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

/* y at the four direction cells (00, 01, 10, 11) of each channel, taken back, then interpolated. */
vec3 corners_back(vec4 y0, vec4 y1, vec4 y2, vec4 tr, Pixel px)
{
    float h0 = bilerp(transfer_back(y0.x, tr), transfer_back(y0.y, tr), transfer_back(y0.z, tr), transfer_back(y0.w, tr), px);
#if NC == 3
    float h1 = bilerp(transfer_back(y1.x, tr), transfer_back(y1.y, tr), transfer_back(y1.z, tr), transfer_back(y1.w, tr), px);
    float h2 = bilerp(transfer_back(y2.x, tr), transfer_back(y2.y, tr), transfer_back(y2.z, tr), transfer_back(y2.w, tr), px);
    return vec3(h0, h1, h2);
#else
    return vec3(h0);
#endif
}

#ifdef SEGMENTS
/* A scene with files coded in blocks (cl_kernels/eob_shade.cl's SEGMENTS): a texel's record lists
 * its segments (its block's bands; a texel alone: its own row, weight 1), each an exemplar, first
 * coefficient, count and weight (float bits); y sums every segment's products times its weight
 * before the transfer back. */
uniform highp isampler2D t_segments;  /* per segment: exemplar, first coefficient, count, weight bits */

vec3 shade_texel(int tex, Pixel px)
{
    ivec4 rec = FETCH(t_records, tex);
    vec4 tr = FETCH(t_transfer, px.o);
    bool lin = tr.w == 1.0;
    vec3 s = vec3(0.0);
    vec4 y0 = vec4(0.0), y1 = vec4(0.0), y2 = vec4(0.0);     /* y at the cells 00, 01, 10, 11 */
    for (int g = rec.x; g < rec.x + rec.y; ++g) {
        ivec4 seg = FETCH(t_segments, g);
        float ws = intBitsToFloat(seg.w);
        int ex = seg.x, first = seg.y, end = seg.y + min(min(seg.z, MAXK), u_cap);
        int ub = ex * M1 * (M1 + 1) + px.i + 1, vb = ex * M2 * (M2 + 1) + px.j + 1;
        for (int t = first; t < end; ++t) {
            vec4 cf = FETCH(t_coefs, t);
            int idx = int(cf.w);
            int r = idx / M2, c = idx - (idx / M2) * M2;
            vec2 a = ws * FETCH(t_U, ub + r * (M1 + 1)).xy, b = FETCH(t_V, vb + c * (M2 + 1)).xy;
            if (lin) {
                float ur = a.x + px.fa * (a.y - a.x), vc = b.x + px.fb * (b.y - b.x);
                s += (ur * vc) * cf.xyz;
            } else {
                vec4 p = vec4(a.x, a.x, a.y, a.y) * vec4(b.x, b.y, b.x, b.y);
                y0 += p * cf.x;
                y1 += p * cf.y;
                y2 += p * cf.z;
            }
        }
    }
    if (lin) return s;
    return corners_back(y0, y1, y2, tr, px);
}
#else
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
    return corners_back(y0, y1, y2, tr, px);
}
#endif
