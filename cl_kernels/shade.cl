/* shade.cl — the one deferred-shading kernel, listed last in every shading program: common.cl +
 * footprint.cl (the pixel's texels and direction cells; its header says the steps) + one codec's
 * texel file, which defines SHADE_TABLES (its table parameters), SHADE_TABLE_ARGS (their names)
 * and shade_texel (what one texel of weight w adds at the pixel's directions):
 * eob_shade.cl, raw_shade.cl, cpca_shade.cl.
 *
 * Memory layout, for cache-friendly reads: the G-buffer as three arrays of one type each (object
 * index, uv, direction), read once per pixel, coalesced; then the objects (rows, cols, first atlas
 * entry) and the concatenated atlas images (texel record or -1), then the codec's tables.
 */

__kernel void shade(
    __global const int *pix_object,     /* (P,) object slot, -1 background */
    __global const float2 *pix_uv,      /* (P,) */
    __global const float4 *pix_dir,     /* (P,) direction to the camera, shading frame (xyz) */
    __global const int4 *objects,       /* (n_objects,) rows, cols, first atlas entry, - */
    __global const int *atlas,          /* concatenated atlas images: texel record or -1 */
    SHADE_TABLES,
    const int n_pix,
    __global float *out)                /* (P, NC) */
{
    const int p = get_global_id(0);
    if (p >= n_pix) return;
    float a0 = 0.0f, a1 = 0.0f, a2 = 0.0f, wsum = 0.0f;
    const pixel_t px = pixel_prologue(pix_object, pix_uv, pix_dir, p);
    if (px.o >= 0) {
        for (int k = 0; k < 4; ++k) {
            const int2 tw = texel2(objects, atlas, px.o, px.uv, k);
            const int tex = tw.x;
            const float w = as_float(tw.y);
            if (tex < 0) continue;
            wsum += w;
            shade_texel(&a0, &a1, &a2, tex, w, &px, SHADE_TABLE_ARGS);
        }
    }
    store(out, p, a0, a1, a2, wsum);
}
