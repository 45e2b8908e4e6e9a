/* raw_shade.cl — what one texel of an uncompressed light field adds (program: footprint.cl, this
 * file, shade.cl): the same interpolation as the codecs' shaders on raw radiance, so the image
 * error splits into capture/interpolation error (this shader against the path-traced frame) and
 * codec error. Each texel's HRDF comes as NC planes of M1 x M2 cells (the host transposes it:
 * a channel's cell and the next channel's are not neighbours, footprint.cl's note), each channel
 * interpolated in its own form (bilerp): branch-free scalar code, vectorised across pixels. */

#define SHADE_TABLES __global const float *radiance     /* (n_texels, NC, M1, M2): the valid texels */
#define SHADE_TABLE_ARGS radiance

inline __attribute__((always_inline)) void shade_texel(float *a0, float *a1, float *a2, int tex, float w, const pixel_t *px, SHADE_TABLES)
{
    __global const float *H = radiance + (tex < 0 ? 0 : tex) * (NC * M1 * M2);    /* texel 0 stands in, masked */
    const float h0 = bilerp(0, H[px->c00], H[px->c01], H[px->c10], H[px->c11], px);
    *a0 = tex < 0 ? *a0 : fma(w, h0, *a0);
#if NC == 3
    __global const float *G = H + M1 * M2, *B = H + 2 * M1 * M2;
    const float h1 = bilerp(1, G[px->c00], G[px->c01], G[px->c10], G[px->c11], px);
    const float h2 = bilerp(2, B[px->c00], B[px->c01], B[px->c10], B[px->c11], px);
    *a1 = tex < 0 ? *a1 : fma(w, h1, *a1);
    *a2 = tex < 0 ? *a2 : fma(w, h2, *a2);
#endif
}
