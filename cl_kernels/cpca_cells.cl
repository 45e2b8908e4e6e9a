/* cpca_cells.cl — CPCA's decode pass of the cell cache (cells.cl; program: footprint.cl,
 * cpca_shade.cl, cells.cl, this file): each listed texel's window of direction cells decoded as
 * the single pass decodes a cell, H = mean_k + sum_j w_j component_kj over the first min(q, cap)
 * components, in the same order with the same FMAs (the same cell values), clamped at 0 per cell
 * as the decoder clamps.
 *
 * A window row's cells lie together in the means and components ((i, j, channel) in C order), so
 * per row and component one run of nj * NC values is read 16 at a time (16 / FW vectors,
 * common.cl) and summed lane by lane (a work-item per texel: PoCL does not vectorise across
 * texels here, loops of varying length; the vector types do it within one), then scattered to
 * the cache's NC planes. */

__kernel void cpca_decode_cells(
    CELLS_LIST,                         /* cells.cl */
    __global const int4 *records,       /* cpca_shade.cl's tables, means and components each */
    __global const float *weights,      /*   followed by 16 values of padding: a vector load */
    __global const float *means,        /*   past the last row stays inside */
    __global const float *comps,
    CELLS_CACHE)
{
    CELLS_TEXEL;
    const int plane = ni * nj;
    const int4 rec = records[tex];
    const int q = min(min(rec.z, MAXQ), cap);
    __global const float *wt = weights + rec.y;
    __global float *H = cache + cr.x;
    const int run = nj * NC;
    for (int a = 0; a < ni; ++a) {
        const int row = ((cr.y + a) * M2 + cr.z) * NC;          /* the run's first value in a cell table */
        __global const float *mu = means + rec.x * CPCA_D + row;
        __global const float *C = comps + rec.w * CPCA_D + row;
        for (int o = 0; o < run; o += 16) {
            /* 16 values as 16 / FW vectors (common.cl: what a built-in may take on this CPU) */
            FVEC h[16 / FW];
#pragma unroll
            for (int p = 0; p < 16 / FW; ++p) h[p] = FVLOAD(p, mu + o);
            for (int j = 0; j < q; ++j) {
                __global const float *c = C + j * CPCA_D + o;
#pragma unroll
                for (int p = 0; p < 16 / FW; ++p) h[p] = fma((FVEC)wt[j], FVLOAD(p, c), h[p]);
            }
            float v[16];
#pragma unroll
            for (int p = 0; p < 16 / FW; ++p) FVSTORE(fmax(h[p], (FVEC)0.0f), p, v);
            const int nb = min(16, run - o);
            for (int b = 0; b < nb; ++b) {
                const int cell = (o + b) / NC, ch = (o + b) - cell * NC;
                H[ch * plane + a * nj + cell] = v[b];
            }
        }
    }
}
