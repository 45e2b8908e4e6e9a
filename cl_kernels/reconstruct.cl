/* reconstruct.cl — decode whole HRDFs from their sparse codes.
 *
 * Compile-time constants: M1, M2 (directions), NC (channels), VW (vector width: the widest of
 * 16, 8, 4, 2, 1 that divides M2; the vectors are at most FW wide, common.cl).
 *
 * H[x, y, c] = sum_t U_a[x, r_t] * s_t,c * V_a[y, c_t] with (r_t, c_t) = divmod(idx_t, M2).
 * One work-item per output row (h, x): for each coefficient it adds u = U_a[x, r_t] s_t,c times
 * the column c_t of V_a to its NC x M2 accumulators, held as explicit floatVL vectors. The bases
 * come transposed (Vt[a][c][y] = V_a[y][c]) so that column is contiguous (vloadVL); consecutive
 * work-items (rows of one HRDF) share the coefficient list and the bases, which stay in cache
 * because every HRDF of a cluster uses the same ones. Rows are written whole.
 *
 * The accumulators are explicit vectors: loops over private arrays vectorise worse. One row a
 * work-item: more rows were slower (register pressure). The host reuses the output buffer
 * (slfcl.cl Runtime.scratch), so batches do not pay page faults. docs/kernels.md has the figures.
 */

#define MM (M1 * M2)
#ifndef VW
#define VW 1   /* scalar unless the host says a row holds whole vectors */
#endif
#define VL (VW < FW ? VW : FW)   /* lanes per vector: at most what a built-in may take here (common.cl) */
#if VL == 16
#define VEC float16
#define VLOAD vload16
#define VSTORE vstore16
#elif VL == 8
#define VEC float8
#define VLOAD vload8
#define VSTORE vstore8
#elif VL == 4
#define VEC float4
#define VLOAD vload4
#define VSTORE vstore4
#elif VL == 2
#define VEC float2
#define VLOAD vload2
#define VSTORE vstore2
#else
#define VEC float
#define VLOAD(i, p) ((p)[i])
#define VSTORE(v, i, p) ((p)[i] = (v))
#endif
#define NV (M2 / VL)   /* vectors per row */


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
    VEC acc[NC][NV];
#pragma unroll
    for (int c = 0; c < NC; ++c)
#pragma unroll
        for (int v = 0; v < NV; ++v) acc[c][v] = (VEC)(0.0f);
    const int end = offset[h + 1];
    for (int t = offset[h]; t < end; ++t) {
        const int k = coef_idx[t];
        const int r = k / M2;
        const float u = Ux[r];
        __global const float *col = Va + (k - r * M2) * M2;
        VEC cv[NV];
#pragma unroll
        for (int v = 0; v < NV; ++v) cv[v] = VLOAD(v, col);
#pragma unroll
        for (int c = 0; c < NC; ++c) {
            const VEC w = (VEC)(u * coef_val[(size_t)t * NC + c]);
#pragma unroll
            for (int v = 0; v < NV; ++v) acc[c][v] = fma(w, cv[v], acc[c][v]);
        }
    }
    float a_[NC][M2];   /* to interleave the channels on the way out */
#pragma unroll
    for (int c = 0; c < NC; ++c)
#pragma unroll
        for (int v = 0; v < NV; ++v) VSTORE(acc[c][v], v, a_[c]);
    __global float *row = out + gid * M2 * NC;
#pragma unroll
    for (int y = 0; y < M2; ++y)
#pragma unroll
        for (int c = 0; c < NC; ++c) row[y * NC + c] = a_[c][y];
}
