/* shade.cl — the one deferred-shading kernel, listed last in every shading program: common.cl +
 * footprint.cl (the pixel's texels and direction cells; its header says the steps) + one codec's
 * texel file, which defines SHADE_TABLES (its table parameters), SHADE_TABLE_ARGS (their names)
 * and shade_texel (what one texel of record tex and weight w adds at the pixel's directions;
 * tex < 0 adds nothing): eob_shade.cl, raw_shade.cl, cpca_shade.cl.
 *
 * Memory layout, for cache-friendly reads: the G-buffer as the GBuffer holds it (object index, uv
 * pairs, direction triples), read once per listed object pixel; then the objects (rows,
 * cols, first atlas entry) and the concatenated atlas images (texel record or -1), then the
 * codec's tables. The frame is written in NC planes of n_pix values, at the listed pixels.
 */

__kernel void shade(
    GBUFFER,                            /* footprint.cl */
    PIXELS,                             /* footprint.cl: the object pixels */
    SHADE_TABLES,
    const int n_pix,
    __global float *out)                /* (NC, P); the background's zeros written by the host's fill */
{
    const int g = get_global_id(0);
    if (g >= n_list) return;
    const int p = pix_list[g];
    float a0 = 0.0f, a1 = 0.0f, a2 = 0.0f, wsum = 0.0f;
    const pixel_t px = pixel_prologue(pix_object, pix_uv, pix_dir, p);
#pragma unroll                          /* an inner loop would keep the work-item loop from vectorising */
    for (int k = 0; k < 4; ++k) {
        float w;
        const int tex = texel_k(objects, n_objects, atlas, &px, k, &w);
        wsum += w;
        shade_texel(&a0, &a1, &a2, tex, w, &px, SHADE_TABLE_ARGS);
    }
    store(out, p, n_pix, a0, a1, a2, wsum);
}
