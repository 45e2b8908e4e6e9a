/* eob_cells.cl — EOB's decode pass of the cell cache (cells.cl; program: footprint.cl,
 * eob_shade.cl, cells.cl, this file): each listed texel's window of direction cells, their coded
 * value y = sum_t U[i, r_t] s_t V[j, c_t] over the first min(count, cap) coefficients, taken back to
 * radiance (transfer_back; a linear file keeps y). Per cell the sum runs in the order of the
 * single-pass shader, with the same products; the interpolation differs from its corners_back by
 * float rounding only (footprint.cl's bilerp). docs/kernels.md has the variants measured.
 */

/* Per listed texel, row by row: one pass over the coefficients per window row i, each
 * coefficient's products with the row's cells as one vector, U[i, r] times the run of V's column
 * c over the window's columns (Vt holds V transposed: that run lies together), so a coefficient
 * costs two loads and three vector FMAs per row, not two loads and three FMAs per cell. The same
 * products in the same order as per cell: bit for bit the same cache. A work-item per texel,
 * scalar code with vector types: PoCL does not vectorise across texels here (loops of varying
 * length), the vector types do it within one. */
__kernel void eob_decode_cells(
    CELLS_LIST,                         /* cells.cl */
    __global const int *texel_object,   /* (n_texels,) object slot (its transfer) */
    __global const int4 *records,       /* eob_shade.cl's tables, but V transposed: */
    __global const float4 *coefs,
    __global const float *U,
    __global const float *Vt,           /* (n_exemplars, M2, M2) Vt[e, c, j] = V[e, j, c], then 16 values */
    __global const float4 *transfer,    /*   of padding: a vector load past the last row stays inside */
    CELLS_CACHE)
{
    CELLS_TEXEL;
    const int4 rec = records[tex];
    const int ex = rec.x, first = rec.y, end = rec.y + min(min(rec.z, MAXK), cap);
    const float4 tr = transfer[texel_object[tex]];
    const int lin = tr.w == 1.0f;
    __global float *H = cache + cr.x;
    for (int j0 = cr.z; j0 < cr.z + nj; j0 += 16) {          /* the window's columns, 16 at a time */
        const int b0 = j0 - cr.z, nb = min(16, nj - b0);
        for (int a = 0; a < ni; ++a) {
            __global const float *Ui = U + ex * M1 * M1 + (cr.y + a) * M1;
            /* 16 columns as 16 / FW vectors (common.cl: what a built-in may take on this CPU) */
            FVEC y0[16 / FW], y1[16 / FW], y2[16 / FW];
#pragma unroll
            for (int q = 0; q < 16 / FW; ++q) y0[q] = y1[q] = y2[q] = 0.0f;
            for (int t = first; t < end; ++t) {
                const float4 cf = coefs[t];
                const uint rc = as_uint(cf.w);
                const float u = Ui[rc & 0xFFFFu];
                /* lanes past the window read the next row (or the padding): computed, never stored */
                __global const float *v = Vt + (ex * M2 + (int)(rc >> 16)) * M2 + j0;
#pragma unroll
                for (int q = 0; q < 16 / FW; ++q) {
                    const FVEC pr = u * FVLOAD(q, v);
                    y0[q] = fma(pr, (FVEC)cf.x, y0[q]);
                    y1[q] = fma(pr, (FVEC)cf.y, y1[q]);
                    y2[q] = fma(pr, (FVEC)cf.z, y2[q]);
                }
            }
            float h0[16], h1[16], h2[16];
#pragma unroll
            for (int q = 0; q < 16 / FW; ++q) {
                FVSTORE(y0[q], q, h0);
                FVSTORE(y1[q], q, h1);
                FVSTORE(y2[q], q, h2);
            }
            for (int b = 0; b < nb; ++b) {
                const int c = a * nj + b0 + b;
                H[c] = lin ? h0[b] : transfer_back(h0[b], tr);
#if NC == 3
                H[ni * nj + c] = lin ? h1[b] : transfer_back(h1[b], tr);
                H[2 * ni * nj + c] = lin ? h2[b] : transfer_back(h2[b], tr);
#endif
            }
        }
    }
}
