/* common.cl — helpers shared by every slfcl kernel (joined first into each program).
 *
 *  - the equal-area concentric square <-> hemisphere map (Mitsuba 3's
 *    square_to_uniform_hemisphere and its inverse), float32 twin of slfcl/hemisphere.py;
 *  - compensated (Kahan) summation, so sums of many positive energies keep float32 accuracy;
 *  - energy_key: the bit pattern of a non-negative float, monotone in its value, which lets
 *    selection bisect over integers instead of sorting.
 *
 * OpenCL C 1.2 only; no fp64, no half arithmetic.
 */

#define SLFCL_PI 3.14159265358979323846f

inline float2 slfcl_square_to_disk(float2 u)
{
    float x = 2.0f * u.x - 1.0f, y = 2.0f * u.y - 1.0f;
    int q13 = fabs(x) < fabs(y);
    float r = q13 ? y : x, rp = q13 ? x : y;
    float phi = (r != 0.0f) ? 0.25f * SLFCL_PI * rp / r : 0.0f;
    if (q13) phi = 0.5f * SLFCL_PI - phi;
    if (x == 0.0f && y == 0.0f) phi = 0.0f;
    return (float2)(r * cos(phi), r * sin(phi));
}

inline float3 slfcl_square_to_hemisphere(float2 u)
{
    float2 p = slfcl_square_to_disk(u);
    float z = 1.0f - dot(p, p);
    p *= sqrt(fmax(z + 1.0f, 0.0f));
    return (float3)(p.x, p.y, z);
}

inline float2 slfcl_disk_to_square(float2 p)
{
    int q02 = fabs(p.x) > fabs(p.y);
    float r_sign = q02 ? p.x : p.y;
    float r = copysign(length(p), r_sign);
    float sgn = r_sign < 0.0f ? -1.0f : 1.0f;
    float phi = atan2(p.y * sgn, p.x * sgn);
    float t = 4.0f / SLFCL_PI * phi;
    t = (q02 ? t : 2.0f - t) * r;
    float a = q02 ? r : t, b = q02 ? t : r;
    return (float2)((a + 1.0f) * 0.5f, (b + 1.0f) * 0.5f);
}

/* Direction (z >= 0 expected; below-horizon directions fold onto the horizon) -> [0,1]^2. */
inline float2 slfcl_hemisphere_to_square(float3 w)
{
    float n = length(w);
    if (n > 0.0f) w /= n;
    float z = clamp(w.z, 0.0f, 1.0f);
    float2 xy = w.xy;
    float lxy = length(xy);
    float target = sqrt(fmax(1.0f - z * z, 0.0f));
    xy = (lxy > 0.0f) ? xy * (target / lxy) : (float2)(0.0f, 0.0f);
    float2 u = slfcl_disk_to_square(xy / sqrt(z + 1.0f));
    return clamp(u, 0.0f, 1.0f);
}

/* Kahan summation: s.x is the running sum, s.y the lost low-order part. */
inline float2 kahan_add(float2 s, float v)
{
    float y = v - s.y;
    float t = s.x + y;
    s.y = (t - s.x) - y;
    s.x = t;
    return s;
}

inline uint energy_key(float e) { return as_uint(e); }  /* e >= 0: order of keys = order of values */
