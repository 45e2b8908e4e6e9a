/* reconstruct.cl — decode whole HRDFs from their sparse codes.
 *
 * Compile-time constants: M1, M2 (directions), NC (channels).
 *
 * H[x, y, c] = sum_t U_a[x, r_t] * s_t,c * V_a[y, c_t] with (r_t, c_t) = divmod(idx_t, M2).
 * One work-item per output direction (h, x, y): consecutive work-items write consecutive
 * directions of one HRDF (coalesced stores) and read the same coefficient list (broadcast loads);
 * U and V rows are gathered, and stay in cache because every HRDF of a cluster shares them.
 */

#define MM (M1 * M2)

__kernel void reconstruct(
    __global const float *U,            /* (n_exemplars, M1, M1) */
    __global const float *V,            /* (n_exemplars, M2, M2) */
    __global const int *exemplar,       /* (n,) exemplar of each HRDF */
    __global const int *offset,         /* (n + 1,) first coefficient of each HRDF */
    __global const ushort *coef_idx,    /* (total,) packed r * M2 + c */
    __global const float *coef_val,     /* (total, NC) */
    const int n,
    __global float *out)                /* (n, M1, M2, NC) */
{
    const size_t gid = get_global_id(0);
    if (gid >= (size_t)n * MM) return;
    const int h = (int)(gid / MM);
    const int xy = (int)(gid % MM);
    const int x = xy / M2, y = xy % M2;
    const int a = exemplar[h];
    __global const float *Ux = U + (size_t)a * M1 * M1 + x * M1;
    __global const float *Vy = V + (size_t)a * M2 * M2 + y * M2;
    float acc[NC];
    for (int c = 0; c < NC; ++c) acc[c] = 0.0f;
    const int end = offset[h + 1];
    for (int t = offset[h]; t < end; ++t) {
        const int k = coef_idx[t];
        const float w = Ux[k / M2] * Vy[k % M2];
        for (int c = 0; c < NC; ++c) acc[c] = fma(w, coef_val[(size_t)t * NC + c], acc[c]);
    }
    for (int c = 0; c < NC; ++c) out[gid * NC + c] = acc[c];
}
