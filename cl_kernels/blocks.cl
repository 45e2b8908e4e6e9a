/* blocks.cl — EOB's spatial mode taken back: the texels of each block from its bands.
 *
 * Compile-time constants: BB (texels of a block, b * b), D (values of a row: M1 * M2 * NC).
 *
 * Y[k, p, d] = sum_q P[p, q] Z[k, q, d] for block k (slfcl.eob.blocks). One work-item per
 * (block, value): it loads the block's BB band values of its d once and writes the BB texels'.
 * Consecutive work-items take consecutive d, so loads and stores are contiguous across a group.
 */

__kernel void unblock(
    __global const float *P,            /* (BB, BB): column q is band q */
    __global const float *Z,            /* (n, BB, D): the bands of n blocks */
    const int n,
    __global float *Y)                  /* (n, BB, D): their texels */
{
    const size_t gid = get_global_id(0);
    if (gid >= (size_t)n * D) return;
    const size_t k = gid / D, d = gid % D;
    __global const float *z = Z + k * BB * D + d;
    float band[BB];
    for (int q = 0; q < BB; ++q) band[q] = z[(size_t)q * D];
    __global float *y = Y + k * BB * D + d;
    for (int p = 0; p < BB; ++p) {
        float acc = 0.0f;
        for (int q = 0; q < BB; ++q) acc = fma(P[p * BB + q], band[q], acc);
        y[(size_t)p * D] = acc;
    }
}
