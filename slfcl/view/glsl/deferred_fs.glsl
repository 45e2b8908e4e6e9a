/* deferred_fs.glsl — shading a G-buffer: per pixel its object slot, uv and view direction (in the
 * texel's shading frame) read from two RGBA32F textures, shaded by the codec's shade_texel. The
 * G-buffer is a given one (the deferred mode: the input of `slfcl render`, row 0 the image's top,
 * u_flip = 1) or the orbit view's rasterised first pass (gbuffer_fs.glsl, u_flip = 0).
 * Out: linear radiance; alpha the object slot + 1 (0.5: a mesh without a light field, 0: nothing). */

uniform highp sampler2D t_gb0;        /* u, v, object slot (-1 nothing, -2 a mesh without a light field), 0 */
uniform highp sampler2D t_gb1;        /* view direction x, y, z, 0 */
uniform int u_height;
uniform int u_flip;
out vec4 frag;

void main()
{
    ivec2 p = ivec2(gl_FragCoord.xy);
    if (u_flip == 1) p.y = u_height - 1 - p.y;
    vec4 g0 = texelFetch(t_gb0, p, 0), g1 = texelFetch(t_gb1, p, 0);
    int o = int(g0.z);
    frag = vec4(shade_pixel(o, g0.xy, g1.xyz), o >= 0 ? float(o + 1) : o == -2 ? 0.5 : 0.0);
}
