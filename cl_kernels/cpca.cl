/* cpca.cl — decode clustered-PCA (CPCA; Sloan et al. 2003) codes back to whole HRDFs.
 *
 * Compile-time constants: M1, M2 (directions), NC (channels). An HRDF is a vector of
 * D = M1*M2*NC values in C order (direction x*M2 + y, then channel), as the encoder saw it.
 *
 * One work-item per output value (texel i, value d): consecutive work-items write consecutive
 * values of one HRDF and read consecutive values of the same mean and component rows.
 *  1. k = cluster[i]; its components are rows comp_off[k] .. comp_off[k+1]-1 of comp;
 *  2. acc = sum_j comp[comp_off[k] + j][d] * w[w_off[i] + j]  (float16 storage read with
 *     vload_half, float32 arithmetic, the texel's q_k weights in component order);
 *  3. out = ldexp(mean[k][d], mean_exp[k]) + ldexp(acc, w_exp[i]): the stored values are float16
 *     mantissas under power-of-two scales (exact, and HDR radiance above 65504 cannot overflow).
 */

#define D (M1 * M2 * NC)

__kernel void cpca_decode(
    __global const half *mean,          /* (K, D) mantissas */
    __global const char *mean_exp,      /* (K,) */
    __global const half *comp,          /* (sum q_k, D) */
    __global const int *comp_off,       /* (K + 1,) */
    __global const int *cluster,        /* (n,) */
    __global const half *weight,        /* (sum over texels of q_k,) mantissas */
    __global const int *w_off,          /* (n + 1,) first weight of each texel, batch-relative */
    __global const char *w_exp,         /* (n,) */
    const int n,
    __global float *out)                /* (n, D) */
{
    const size_t gid = get_global_id(0);
    if (gid >= (size_t)n * D) return;
    const int i = (int)(gid / D);
    const int d = (int)(gid % D);
    const int k = cluster[i];
    const int c0 = comp_off[k], q = comp_off[k + 1] - c0;
    const int w0 = w_off[i];
    float acc = 0.0f;
    for (int j = 0; j < q; ++j)
        acc = fma(vload_half((size_t)(c0 + j) * D + d, comp), vload_half(w0 + j, weight), acc);
    out[gid] = ldexp(vload_half((size_t)k * D + d, mean), (int)mean_exp[k]) + ldexp(acc, (int)w_exp[i]);
}
