/* raw.glsl — what one texel of an uncompressed light field adds: cl_kernels/raw_shade.cl, the
 * codecs' interpolation on raw radiance (each texel's HRDF as NC planes of M1 x M2 cells). */

uniform highp sampler2D t_radiance;   /* (n_texels, NC, M1, M2) */

vec3 shade_texel(int tex, Pixel px)
{
    int base = tex * (NC * M1 * M2);
    int c00 = px.i0 * M2 + px.j0, c01 = px.i0 * M2 + px.j1, c10 = px.i1 * M2 + px.j0, c11 = px.i1 * M2 + px.j1;
    vec3 h;
    for (int ch = 0; ch < NC; ++ch) {
        int b = base + ch * M1 * M2;
        h[ch] = bilerp(FETCH(t_radiance, b + c00).x, FETCH(t_radiance, b + c01).x,
                       FETCH(t_radiance, b + c10).x, FETCH(t_radiance, b + c11).x, px);
    }
#if NC == 1
    h = vec3(h.x);
#endif
    return h;
}
