/* raster_fs.glsl — the orbit view's fragments: the point's shading frame as Mitsuba's
 * si.sh_frame builds it (n the normalised interpolated normal, s = dp/du made orthogonal to n,
 * t = n x s), the direction to the eye in it, then the same shade_pixel as the deferred mode.
 * Out: linear radiance; alpha the object slot + 1 (0.5: a mesh without a light field). */

uniform vec3 u_eye;
uniform int u_slot;                   /* the mesh's object slot, -1: no light field */
in vec3 v_position;
in vec3 v_normal;
flat in vec3 v_dpdu;
in vec2 v_uv;
out vec4 frag;

void main()
{
    vec3 n = normalize(v_normal);
    vec3 s = normalize(v_dpdu - n * dot(n, v_dpdu));
    vec3 t = cross(n, s);
    vec3 wo = normalize(u_eye - v_position);
    vec3 d = vec3(dot(wo, s), dot(wo, t), dot(wo, n));
    frag = vec4(shade_pixel(u_slot, v_uv, d), u_slot >= 0 ? float(u_slot + 1) : 0.5);
}
