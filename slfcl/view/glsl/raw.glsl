/* raw.glsl — what one texel of an uncompressed light field adds: cl_kernels/raw_shade.cl, the
 * codecs' interpolation on raw radiance (each texel's HRDF as M1 x M2 cells of NC channels, one
 * fetch a cell: slfcl/view/tables.py). */

uniform highp sampler2D t_radiance;   /* (n_texels, M1, M2) x RGBA */

vec3 shade_texel(int tex, Pixel px)
{
    int base = tex * (M1 * M2);
    vec3 h00 = FETCH(t_radiance, base + px.i0 * M2 + px.j0).rgb, h01 = FETCH(t_radiance, base + px.i0 * M2 + px.j1).rgb;
    vec3 h10 = FETCH(t_radiance, base + px.i1 * M2 + px.j0).rgb, h11 = FETCH(t_radiance, base + px.i1 * M2 + px.j1).rgb;
    vec3 h = (1.0 - px.fa) * ((1.0 - px.fb) * h00 + px.fb * h01) + px.fa * ((1.0 - px.fb) * h10 + px.fb * h11);
#if NC == 1
    h = vec3(h.x);
#endif
    return h;
}
