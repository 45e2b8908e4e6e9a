/* reconstruct.cl — decode whole HRDFs from their sparse codes.
 *
 * Compile-time constants: M1, M2 (directions), NC (channels).
 *
 * H[x, y, c] = sum_t U_a[x, r_t] * s_t,c * V_a[y, c_t] with (r_t, c_t) = divmod(idx_t, M2).
 * One work-item per output row (h, x): for each coefficient it adds u = U_a[x, r_t] s_t,c times
 * the column c_t of V_a to its M2 x NC private accumulators. The bases come transposed
 * (Vt[a][c][y] = V_a[y][c]) so that column is contiguous and the inner loop over y vectorises;
 * consecutive work-items (rows of one HRDF) share the coefficient list and the bases, which stay
 * in cache because every HRDF of a cluster uses the same ones. Rows are written whole.
 */

#define MM (M1 * M2)

__kernel void reconstruct(
    __global const float *U,            /* (n_exemplars, M1, M1) */
    __global const float *Vt,           /* (n_exemplars, M2, M2), transposed */
    __global const int *exemplar,       /* (n,) exemplar of each HRDF */
    __global const int *offset,         /* (n + 1,) first coefficient of each HRDF */
    __global const ushort *coef_idx,    /* (total,) packed r * M2 + c */
    __global const float *coef_val,     /* (total, NC) */
    const int n,
    __global float *out)                /* (n, M1, M2, NC) */
{
    const size_t gid = get_global_id(0);
    if (gid >= (size_t)n * M1) return;
    const int h = (int)(gid / M1);
    const int x = (int)(gid % M1);
    const int a = exemplar[h];
    __global const float *Ux = U + (size_t)a * M1 * M1 + x * M1;
    __global const float *Va = Vt + (size_t)a * M2 * M2;
    float acc[NC][M2];
    for (int c = 0; c < NC; ++c)
        for (int y = 0; y < M2; ++y) acc[c][y] = 0.0f;
    const int end = offset[h + 1];
    for (int t = offset[h]; t < end; ++t) {
        const int k = coef_idx[t];
        const float u = Ux[k / M2];
        __global const float *col = Va + (k % M2) * M2;
        for (int c = 0; c < NC; ++c) {
            const float w = u * coef_val[(size_t)t * NC + c];
            for (int y = 0; y < M2; ++y) acc[c][y] = fma(w, col[y], acc[c][y]);
        }
    }
    __global float *row = out + gid * M2 * NC;
    for (int y = 0; y < M2; ++y)
        for (int c = 0; c < NC; ++c) row[y * NC + c] = acc[c][y];
}
