/* bench.cl — the memory floor of shading: read the G-buffer, write a frame (tools/bench_render.py).
 * Compile-time constant: NC (channels). */
__kernel void gbuffer_copy(
    __global const int *pix_object, __global const float2 *pix_uv, __global const float4 *pix_dir,
    const int n_pix, __global float *out)
{
    const int p = get_global_id(0);
    if (p >= n_pix) return;
    const float2 uv = pix_uv[p];
    const float4 d = pix_dir[p];
    const float v = (float)pix_object[p] + uv.x + uv.y + d.x + d.y + d.z;
    for (int c = 0; c < NC; ++c) out[p * NC + c] = v;
}
