/* common.glsl — what every codec's fragment shader shares: the GLSL twin of cl_kernels/common.cl
 * (the equal-area concentric hemisphere map) and footprint.cl (a pixel's 2 x 2 texels and 2 x 2
 * direction cells), line for line, so the page shades what slfcl.render.Renderer shades.
 *
 * The page prepends "#version 300 es", the precisions and the constants M1, M2 (directions), NC
 * (channels), TEXW = 2^TEXW_SHIFT (elements per texture row), MAXK (the codec's bound on a
 * texel's list). Tables are textures of TEXW elements a row (slfcl/view/tables.py): element i is
 * texel (i % TEXW, i / TEXW), as bit operations (integer division measured about 1.5x slower in
 * SwiftShader), read with texelFetch (no filtering, exact values).
 */

#define SLFCL_PI 3.14159265358979323846
#define FETCH(tex, i) texelFetch(tex, ivec2((i) & (TEXW - 1), (i) >> TEXW_SHIFT), 0)

uniform highp isampler2D t_objects;   /* per object: rows, cols, first atlas entry, 0 */
uniform highp isampler2D t_atlas;     /* the concatenated atlas images: texel record or -1 */
uniform int u_cap;                    /* level of detail: at most u_cap coefficients per texel */

/* atan(z) for |z| <= 1: common.cl's slfcl_atan_unit (Cephes' atanf). */
float slfcl_atan_unit(float z)
{
    float a = abs(z);
    bool big = a > 0.41421356237;
    float x = big ? (a - 1.0) / (a + 1.0) : a;
    float x2 = x * x;
    float y = (((8.05374449538e-2 * x2 - 1.38776856032e-1) * x2 + 1.99777106478e-1) * x2
               - 3.33329491539e-1) * x2 * x + x;
    y += big ? 0.25 * SLFCL_PI : 0.0;
    return z < 0.0 ? -y : y;
}

/* Direction (z >= 0 expected; below the horizon folds onto it) -> the square [0,1]^2. */
vec2 slfcl_hemisphere_to_square(vec3 d)
{
    float n = sqrt(d.x * d.x + d.y * d.y + d.z * d.z);
    float inv = n > 0.0 ? 1.0 / n : 1.0;
    float wx = d.x * inv, wy = d.y * inv, wz = clamp(d.z * inv, 0.0, 1.0);
    float lxy = sqrt(wx * wx + wy * wy);
    float scale = lxy > 0.0 ? sqrt(max(1.0 - wz * wz, 0.0)) / lxy / sqrt(wz + 1.0) : 0.0;
    float px = wx * scale, py = wy * scale;
    bool q02 = abs(px) > abs(py);
    float r_sign = q02 ? px : py;
    float r = sqrt(px * px + py * py) * (r_sign < 0.0 ? -1.0 : 1.0);
    float sgn = r_sign < 0.0 ? -1.0 : 1.0;
    float num = (q02 ? py : px) * sgn, den = (q02 ? px : py) * sgn;
    float t = den > 0.0 ? 4.0 / SLFCL_PI * slfcl_atan_unit(num / den) * r : 0.0;
    return vec2(clamp(((q02 ? r : t) + 1.0) * 0.5, 0.0, 1.0), clamp(((q02 ? t : r) + 1.0) * 0.5, 0.0, 1.0));
}

/* footprint.cl's pixel_t: object slot, uv, the four direction cells and the fractions between. */
struct Pixel {
    int o;
    vec2 uv;
    int i, j;                         /* floor of the cell coordinates: -1 .. M - 1 */
    int i0, i1, j0, j1;
    float fa, fb;
};

Pixel pixel_prologue(int o, vec2 uv, vec3 d)
{
    Pixel px;
    px.o = o;
    px.uv = uv;
    vec2 s = slfcl_hemisphere_to_square(d);
    float a = s.x * float(M1) - 0.5, b = s.y * float(M2) - 0.5;
    float fla = floor(a), flb = floor(b);
    int i = int(fla), j = int(flb);
    px.i = i; px.j = j;
    px.i0 = clamp(i, 0, M1 - 1); px.i1 = clamp(i + 1, 0, M1 - 1);
    px.j0 = clamp(j, 0, M2 - 1); px.j1 = clamp(j + 1, 0, M2 - 1);
    px.fa = a - fla;
    px.fb = b - flb;
    return px;
}

/* Texel k (0..3) of the 2 x 2 around uv: its record, -1 outside the atlas, off the charts or of
 * zero weight; w its bilinear weight (0 where -1). footprint.cl's atlas_entry and texel_k. */
int texel_k(Pixel px, int k, out float w)
{
    w = 0.0;
    if (px.o < 0) return -1;
    ivec4 ob = FETCH(t_objects, px.o);
    int rows = ob.x, cols = ob.y, base = ob.z;
    float tx = px.uv.x * float(cols) - 0.5, ty = px.uv.y * float(rows) - 0.5;
    float fx0 = floor(tx), fy0 = floor(ty);
    float fx = tx - fx0, fy = ty - fy0;
    int dx = k & 1, dy = k >> 1;
    int x = int(fx0) + dx, y = int(fy0) + dy;
    float wk = (dx == 1 ? fx : 1.0 - fx) * (dy == 1 ? fy : 1.0 - fy);
    if (!(wk > 0.0 && x >= 0 && y >= 0 && x < cols && y < rows)) return -1;
    int tex = FETCH(t_atlas, base + y * cols + x).x;
    w = tex < 0 ? 0.0 : wk;
    return tex;
}

/* The bilinear interpolation between the four cells (00, 01, 10, 11). */
float bilerp(float x00, float x01, float x10, float x11, Pixel px)
{
    return (1.0 - px.fa) * ((1.0 - px.fb) * x00 + px.fb * x01) + px.fa * ((1.0 - px.fb) * x10 + px.fb * x11);
}

vec3 shade_texel(int tex, Pixel px);      /* the codec's file: what one texel adds (unweighted) */

/* The pixel's radiance: shade.cl's kernel body (renormalised over the valid texels, >= 0). */
vec3 shade_pixel(int o, vec2 uv, vec3 d)
{
    if (o < 0) return vec3(0.0);
    Pixel px = pixel_prologue(o, uv, d);
    vec3 acc = vec3(0.0);
    float wsum = 0.0;
    for (int k = 0; k < 4; ++k) {
        float w;
        int tex = texel_k(px, k, w);
        if (tex < 0) continue;
        wsum += w;
        acc += w * shade_texel(tex, px);
    }
    return max(acc * (wsum > 0.0 ? 1.0 / wsum : 0.0), 0.0);
}
