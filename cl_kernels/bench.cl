/* bench.cl — the memory floor of shading: read the G-buffer of the pixels the shaders shade (the
 * object pixels, footprint.cl's PIXELS), write them into a frame (tools/bench_render.py).
 * The G-buffer and the frame as the shaders read and write them (footprint.cl).
 * Compile-time constant: NC (channels). */
__kernel void gbuffer_copy(
    __global const int *pix_object, __global const float *pix_uv, __global const float *pix_dir,
    __global const int *pix_list, const int n_list, const int n_pix,
    __global float *out)
{
    const int g = get_global_id(0);
    if (g >= n_list) return;
    const int p = pix_list[g];
    const float v = (float)pix_object[p] + pix_uv[2 * p] + pix_uv[2 * p + 1] + pix_dir[3 * p] + pix_dir[3 * p + 1]
                    + pix_dir[3 * p + 2];
    for (int c = 0; c < NC; ++c) out[c * n_pix + p] = v;
}
