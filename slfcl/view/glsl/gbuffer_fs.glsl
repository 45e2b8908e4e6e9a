/* gbuffer_fs.glsl — the orbit view's first pass: per fragment of the scene's meshes the G-buffer
 * `slfcl gbuffer` would write: the point's shading frame as Mitsuba's si.sh_frame builds it (n
 * the normalised interpolated normal, s = dp/du made orthogonal to n, t = n x s), the direction to
 * the eye in it, the uv and the object slot (-2: a mesh without a light field). The second pass
 * (deferred_fs.glsl) shades each pixel once from it, as the deferred mode shades a G-buffer EXR. */

uniform vec3 u_eye;
uniform int u_slot;                   /* the mesh's object slot, -2: no light field */
in vec3 v_position;
in vec3 v_normal;
flat in vec3 v_dpdu;
in vec2 v_uv;
layout(location = 0) out vec4 gb0;    /* u, v, slot, 0 */
layout(location = 1) out vec4 gb1;    /* view direction in the shading frame, 0 */

void main()
{
    vec3 n = normalize(v_normal);
    vec3 s = normalize(v_dpdu - n * dot(n, v_dpdu));
    vec3 t = cross(n, s);
    vec3 wo = normalize(u_eye - v_position);
    gb0 = vec4(v_uv, float(u_slot), 0.0);
    gb1 = vec4(dot(wo, s), dot(wo, t), dot(wo, n), 0.0);
}
