/* ksvd.cl — decode sparse dictionary codes (the K-SVD baseline) back to whole HRDFs.
 *
 * Compile-time constants: M1, M2 (directions), NC (channels). An HRDF is a vector of
 * D = M1*M2*NC values in C order (direction x*M2 + y, then channel), as the dictionary's atoms.
 *
 * One work-item per output value (texel i, value d):
 *  1. the texel's code is the (atom, value) pairs offset[i] .. offset[i+1]-1;
 *  2. acc = sum_t dict[atom_t][d] * value_t  (float16 storage read with vload_half, float32
 *     arithmetic; consecutive work-items read consecutive values of the same atom row);
 *  3. out = ldexp(acc, expo[i]): values are float16 mantissas under a per-texel power of two.
 * A texel with no pairs (black) decodes to zero.
 */

#define D (M1 * M2 * NC)

__kernel void ksvd_decode(
    __global const half *dict,          /* (n_atoms, D) */
    __global const int *offset,         /* (n + 1,) batch-relative */
    __global const ushort *atom,        /* (total,) */
    __global const half *value,         /* (total,) mantissas */
    __global const char *expo,          /* (n,) */
    const int n,
    __global float *out)                /* (n, D) */
{
    const size_t gid = get_global_id(0);
    if (gid >= (size_t)n * D) return;
    const int i = (int)(gid / D);
    const int d = (int)(gid % D);
    float acc = 0.0f;
    const int end = offset[i + 1];
    for (int t = offset[i]; t < end; ++t)
        acc = fma(vload_half((size_t)atom[t] * D + d, dict), vload_half(t, value), acc);
    out[gid] = ldexp(acc, (int)expo[i]);
}
