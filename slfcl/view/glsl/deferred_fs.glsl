/* deferred_fs.glsl — the deferred mode: per pixel of a given G-buffer (the input of `slfcl
 * render`), its object slot, uv and view direction (in the texel's shading frame) read from two
 * RGBA32F textures, shaded by the codec's shade_texel. Out: linear radiance; alpha the object slot + 1 (0: background). */

uniform highp sampler2D t_gb0;        /* u, v, object slot (-1 background), 0; row 0 = the image's top */
uniform highp sampler2D t_gb1;        /* view direction x, y, z, 0 */
uniform int u_height;
out vec4 frag;

void main()
{
    ivec2 p = ivec2(gl_FragCoord.xy);
    p.y = u_height - 1 - p.y;
    vec4 g0 = texelFetch(t_gb0, p, 0), g1 = texelFetch(t_gb1, p, 0);
    int o = int(g0.z);
    frag = vec4(shade_pixel(o, g0.xy, g1.xyz), o >= 0 ? float(o + 1) : 0.0);
}
