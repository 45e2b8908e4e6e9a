/* sh.cl — decode per-texel real spherical-harmonic (SH) codes back to whole HRDFs.
 *
 * Compile-time constants: M1, M2 (directions), NC (channels).
 *
 * Real SH without the Condon-Shortley phase, index j = l*l + l + m:
 *   Y_l0 = p_l0(cos t),  Y_lm = sqrt2 p_lm(cos t) cos(m phi),  Y_l,-m = sqrt2 p_lm(cos t) sin(m phi)
 * with p_lm = K_lm P_l^m the orthonormalised associated Legendre functions.
 *
 * One work-item per output direction (texel h, cell x, y):
 *  1. the cell centre's direction w = square_to_hemisphere(((x+.5)/M1, (y+.5)/M2)) (common.cl,
 *     the same map the encoder fitted on);
 *  2. for m = 0 .. L_h: p_mm = sqrt((2m+1)/(2m)) sin t p_m-1,m-1 (p_00 = 1/sqrt(4 pi)),
 *     cos/sin(m phi) by angle addition, then for l = m+1 .. L_h the stable three-term recurrence
 *     p_lm = a_lm (cos t p_l-1,m - b_lm p_l-2,m), each basis value multiplied into the
 *     accumulators as soon as it is known (no table: L_h varies per texel);
 *  3. out[c] = ldexp(sum_j Y_j coef[j][c], expo[h]) (float16 mantissas, per-texel power of two).
 */

#define MM (M1 * M2)

__kernel void sh_decode(
    __global const uchar *order,        /* (n,) L of each texel */
    __global const int *offset,         /* (n + 1,) first basis function of each texel, batch-relative */
    __global const half *coef,          /* (total, NC) mantissas */
    __global const char *expo,          /* (n,) */
    const int n,
    __global float *out)                /* (n, M1, M2, NC) */
{
    const size_t gid = get_global_id(0);
    if (gid >= (size_t)n * MM) return;
    const int h = (int)(gid / MM);
    const int xy = (int)(gid % MM);
    const int x = xy / M2, y = xy % M2;
    const float3 w = slfcl_square_to_hemisphere((float2)((x + 0.5f) / M1, (y + 0.5f) / M2));
    const float ct = clamp(w.z, -1.0f, 1.0f);
    const float st = sqrt(fmax(1.0f - ct * ct, 0.0f));
    const float rxy = length(w.xy);
    const float cp = rxy > 0.0f ? w.x / rxy : 1.0f, sp = rxy > 0.0f ? w.y / rxy : 0.0f;
    const int L = order[h];
    __global const half *cf = coef + (size_t)offset[h] * NC;
    float acc[NC];
    for (int c = 0; c < NC; ++c) acc[c] = 0.0f;
    float pmm = 0.28209479177387814f;   /* 1 / sqrt(4 pi) */
    float cm = 1.0f, sm = 0.0f;         /* cos(m phi), sin(m phi) */
    for (int m = 0; m <= L; ++m) {
        if (m > 0) {
            pmm *= sqrt((2.0f * m + 1.0f) / (2.0f * m)) * st;
            const float c2 = cm * cp - sm * sp;
            sm = sm * cp + cm * sp;
            cm = c2;
        }
        float p1 = 0.0f, p = pmm;       /* p_{l-1,m}, p_{l,m} */
        for (int l = m; l <= L; ++l) {
            if (l > m) {
                const float fl = (float)l, fm = (float)m;
                const float a = sqrt((4.0f * fl * fl - 1.0f) / (fl * fl - fm * fm));
                const float b = (l - 1 > m)
                    ? sqrt(((fl - 1.0f) * (fl - 1.0f) - fm * fm) / (4.0f * (fl - 1.0f) * (fl - 1.0f) - 1.0f)) : 0.0f;
                const float pn = a * (ct * p - b * p1);
                p1 = p;
                p = pn;
            }
            const int j0 = l * l + l;
            if (m == 0) {
                for (int c = 0; c < NC; ++c) acc[c] = fma(p, vload_half(j0 * NC + c, cf), acc[c]);
            } else {
                const float yc = 1.41421356237309505f * p * cm, ys = 1.41421356237309505f * p * sm;
                for (int c = 0; c < NC; ++c) {
                    acc[c] = fma(yc, vload_half((j0 + m) * NC + c, cf), acc[c]);
                    acc[c] = fma(ys, vload_half((j0 - m) * NC + c, cf), acc[c]);
                }
            }
        }
    }
    const int e = expo[h];
    for (int c = 0; c < NC; ++c) out[gid * NC + c] = ldexp(acc[c], e);
}
