/* bench.cl — the memory floor of shading: read the G-buffer, write a frame (tools/bench_render.py).
 * The G-buffer and the frame as the shaders read and write them (footprint.cl).
 * Compile-time constant: NC (channels). */
__kernel void gbuffer_copy(
    __global const int *pix_object, __global const float *pix_uv, __global const float *pix_dir, const int n_pix,
    __global float *out)
{
    const int p = get_global_id(0);
    if (p >= n_pix) return;
    const float v = (float)pix_object[p] + pix_uv[2 * p] + pix_uv[2 * p + 1] + pix_dir[3 * p] + pix_dir[3 * p + 1]
                    + pix_dir[3 * p + 2];
    for (int c = 0; c < NC; ++c) out[c * n_pix + p] = v;
}
