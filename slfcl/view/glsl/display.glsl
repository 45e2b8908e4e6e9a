/* display.glsl — the canvas: the frame's linear radiance times the exposure, clipped to [0, 1],
 * sRGB-encoded (slfcl.metrics.tonemap); the background and the meshes without a light field in
 * flat greys. */

uniform highp sampler2D t_frame;
uniform float u_exposure;
out vec4 frag;

void main()
{
    vec4 c = texelFetch(t_frame, ivec2(gl_FragCoord.xy), 0);
    vec3 x = clamp(c.rgb * u_exposure, 0.0, 1.0);
    vec3 srgb = mix(12.92 * x, 1.055 * pow(x, vec3(1.0 / 2.4)) - 0.055, step(vec3(0.0031308), x));
    frag = vec4(c.a >= 1.0 ? srgb : c.a > 0.0 ? vec3(0.16) : vec3(0.08, 0.08, 0.09), 1.0);
}
