/* atlas_fs.glsl — the atlas preview: one object's UV atlas as an image, each pixel the light
 * field at its uv (row 0 of the atlas at the top) towards one direction u_dir (in the texels'
 * shading frames): a direction slice of the SLF, shaded as any G-buffer pixel. */

uniform int u_object;                 /* the object slot, -1: none */
uniform vec3 u_dir;
uniform ivec2 u_size;                 /* the canvas: the atlas' cols x rows times a scale */
out vec4 frag;

void main()
{
    ivec2 p = ivec2(gl_FragCoord.xy);
    int row = u_size.y - 1 - p.y;
    vec2 uv = vec2((float(p.x) + 0.5) / float(u_size.x), (float(row) + 0.5) / float(u_size.y));
    frag = vec4(shade_pixel(u_object, uv, u_dir), u_object >= 0 ? float(u_object + 1) : 0.0);
}
