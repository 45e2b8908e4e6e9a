/* raster_vs.glsl — the orbit view's vertices (world space, slfcl/view/gltf.py): position, normal,
 * the triangle's dp/du and the capture's uv, passed on for the fragment's shading frame. */

in vec3 a_position;
in vec3 a_normal;
in vec3 a_dpdu;
in vec2 a_uv;
uniform mat4 u_viewproj;
out vec3 v_position;
out vec3 v_normal;
flat out vec3 v_dpdu;
out vec2 v_uv;

void main()
{
    v_position = a_position;
    v_normal = a_normal;
    v_dpdu = a_dpdu;
    v_uv = a_uv;
    gl_Position = u_viewproj * vec4(a_position, 1.0);
}
