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
/* One segment's products with window row a (its coefficients [first, end), U's row a of its
 * exemplar times the run of V's column over 16 columns from j0, scaled by ws) added to y0..y2. */
inline __attribute__((always_inline)) void cells_add_row(FVEC *y0, FVEC *y1, FVEC *y2, __global const float4 *coefs,
                                                         __global const float *Ui, __global const float *Vt, int ex,
                                                         int first, int end, int j0, float ws)
{
    for (int t = first; t < end; ++t) {
        const float4 cf = coefs[t];
        const uint rc = as_uint(cf.w);
        const float u = ws * Ui[rc & 0xFFFFu];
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
}

/* Window row a's nb cells from column b0 of y0..y2, taken back (a linear file keeps y), stored. */
inline __attribute__((always_inline)) void cells_store_row(const FVEC *y0, const FVEC *y1, const FVEC *y2,
                                                           __global float *H, int a, int b0, int nb, int ni, int nj,
                                                           float4 tr)
{
    const int lin = tr.w == 1.0f;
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

/* A texel's coded rows into its window of cells: its record's one row or, in a scene with block
 * files (eob_shade.cl's SEGMENTS), its segments, each scaled by its weight, summed into one y per
 * cell before the transfer back. */
__kernel void eob_decode_cells(
    CELLS_LIST,                         /* cells.cl */
    __global const int *texel_object,   /* (n_texels,) object slot (its transfer) */
    __global const int4 *records,       /* eob_shade.cl's tables (SEGMENTS: and segments), but V transposed: */
#ifdef SEGMENTS
    __global const int4 *segments,
#endif
    __global const float4 *coefs,
    __global const float *U,
    __global const float *Vt,           /* (n_exemplars, M2, M2) Vt[e, c, j] = V[e, j, c], then 16 values */
    __global const float4 *transfer,    /*   of padding: a vector load past the last row stays inside */
    CELLS_CACHE)
{
    CELLS_TEXEL;
    const int4 rec = records[tex];
    const float4 tr = transfer[texel_object[tex]];
    __global float *H = cache + cr.x;
    for (int j0 = cr.z; j0 < cr.z + nj; j0 += 16) {          /* the window's columns, 16 at a time */
        for (int a = 0; a < ni; ++a) {
            /* 16 columns as 16 / FW vectors (common.cl: what a built-in may take on this CPU) */
            FVEC y0[16 / FW], y1[16 / FW], y2[16 / FW];
#pragma unroll
            for (int q = 0; q < 16 / FW; ++q) y0[q] = y1[q] = y2[q] = 0.0f;
#ifdef SEGMENTS
            for (int g = rec.x; g < rec.x + rec.y; ++g) {
                const int4 seg = segments[g];             /* (exemplar, first, count, weight bits) */
#else
            {
                const int4 seg = (int4)(rec.x, rec.y, rec.z, as_int(1.0f));    /* the record: one row */
#endif
                const int end = seg.y + min(min(seg.z, MAXK), cap);
                cells_add_row(y0, y1, y2, coefs, U + seg.x * M1 * M1 + (cr.y + a) * M1, Vt, seg.x, seg.y, end, j0,
                              as_float(seg.w));
            }
            cells_store_row(y0, y1, y2, H, a, j0 - cr.z, min(16, nj - (j0 - cr.z)), ni, nj, tr);
        }
    }
}
