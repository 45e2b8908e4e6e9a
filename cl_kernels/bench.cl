/* bench.cl — the memory floor of shading: read the G-buffer, write a frame (tools/bench_render.py).
 * The G-buffer and the frame in planes, as the shaders read and write them (footprint.cl).
 * Compile-time constant: NC (channels). */
__kernel void gbuffer_copy(
    __global const int *pix_object, __global const float *pix, const int n_pix, __global float *out)
{
    const int p = get_global_id(0);
    if (p >= n_pix) return;
    const float v = (float)pix_object[p] + pix[p] + pix[n_pix + p] + pix[2 * n_pix + p] + pix[3 * n_pix + p]
                    + pix[4 * n_pix + p];
    for (int c = 0; c < NC; ++c) out[c * n_pix + p] = v;
}
