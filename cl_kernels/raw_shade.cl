/* raw_shade.cl — what one texel of an uncompressed light field (N, M1, M2, NC) adds (program:
 * footprint.cl, this file, shade.cl): the same interpolation as the codecs' shaders on raw
 * radiance, so the image error splits into capture/interpolation error (this shader against the
 * path-traced frame) and codec error. */

#define SHADE_TABLES __global const float *radiance     /* concatenated (n_texels, M1, M2, NC) */
#define SHADE_TABLE_ARGS radiance

inline void shade_texel(float *a0, float *a1, float *a2, int tex, float w, const pixel_t *px, SHADE_TABLES)
{
    __global const float *H = radiance + tex * M1 * M2 * NC;
#if NC == 3
    const float4 h = px->w00 * (float4)(vload3(0, H + px->c00), 0.0f) + px->w01 * (float4)(vload3(0, H + px->c01), 0.0f)
                   + px->w10 * (float4)(vload3(0, H + px->c10), 0.0f) + px->w11 * (float4)(vload3(0, H + px->c11), 0.0f);
#else
    const float4 h = (float4)(px->w00 * H[px->c00] + px->w01 * H[px->c01] + px->w10 * H[px->c10]
                              + px->w11 * H[px->c11], 0.0f, 0.0f, 0.0f);
#endif
    *a0 = fma(w, h.x, *a0);
    *a1 = fma(w, h.y, *a1);
    *a2 = fma(w, h.z, *a2);
}
