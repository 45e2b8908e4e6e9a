/* common.cl — helpers shared by every slfcl kernel (joined first into each program).
 *
 *  - the equal-area concentric square <-> hemisphere map (Mitsuba 3's
 *    square_to_uniform_hemisphere and its inverse), float32 twin of slfcl/hemisphere.py;
 *  - compensated (Kahan) summation, so sums of many positive energies keep float32 accuracy;
 *  - energy_key: the bit pattern of a non-negative float, monotone in its value, which lets
 *    selection bisect over integers instead of sorting;
 *  - FW, FVEC, FVLOAD, FVSTORE: the widest float vector a built-in may take on this CPU.
 *
 * OpenCL C 1.2 only; no fp64, no half arithmetic.
 */

#define SLFCL_PI 3.14159265358979323846f

/* FW: the widest float vector (16, 8 or 4 lanes) that a built-in (vloadN, vstoreN, fma, fmax)
 * may take or return here without an ABI that depends on the CPU's extensions (clang's -Wpsabi,
 * which PoCL's build log reports): on x86-64, 512 bits need AVX-512, 256 bits AVX, 128 bits are
 * SSE's (every x86-64). FVEC is that vector, FVLOAD / FVSTORE its vloadN / vstoreN. Kernels
 * split a 16-lane vector into 16 / FW of them: per lane the same operations, the same bits. */
#ifndef FW   /* a program may set it lower (the tests run every width on one CPU) */
#if !defined(__x86_64__) || defined(__AVX512F__)
#define FW 16
#elif defined(__AVX__)
#define FW 8
#else
#define FW 4
#endif
#endif
#if FW == 16
#define FVEC float16
#define FVLOAD vload16
#define FVSTORE vstore16
#elif FW == 8
#define FVEC float8
#define FVLOAD vload8
#define FVSTORE vstore8
#else
#define FVEC float4
#define FVLOAD vload4
#define FVSTORE vstore4
#endif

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

/* atan(z) for |z| <= 1 (Cephes' atanf: one range reduction, a degree-9 odd polynomial, about one
 * float ulp): the inverse map needs no atan2, whose library call was the shader's costliest step. */
inline __attribute__((always_inline)) float slfcl_atan_unit(float z)
{
    const float a = fabs(z);
    const int big = a > 0.41421356237f;                       /* tan(pi / 8) */
    const float x = big ? (a - 1.0f) / (a + 1.0f) : a;
    const float x2 = x * x;
    float y = (((8.05374449538e-2f * x2 - 1.38776856032e-1f) * x2 + 1.99777106478e-1f) * x2
               - 3.33329491539e-1f) * x2 * x + x;
    y += big ? 0.25f * SLFCL_PI : 0.0f;
    return copysign(y, z);
}

/* Direction (x, y, z) (z >= 0 expected; below-horizon directions fold onto the horizon) -> the
 * square [0,1]^2 (*u, *v), written in scalars only: the per-pixel shaders call it, and PoCL
 * vectorises a kernel across work-items only while no value in it has a vector type (a float2
 * or float3 stops its loop vectoriser, and so does a pair of isomorphic scalar operations that
 * LLVM's SLP pass fuses into one: hence |py| as a select below, not a second fabs). */
inline __attribute__((always_inline)) void slfcl_hemisphere_to_square_xyz(float x, float y, float z, float *u, float *v)
{
    const float n = sqrt(x * x + y * y + z * z);
    const float inv = n > 0.0f ? 1.0f / n : 1.0f;
    const float wx = x * inv, wy = y * inv, wz = clamp(z * inv, 0.0f, 1.0f);
    /* onto the unit hemisphere (a folded direction keeps its azimuth), then the disk */
    const float lxy = sqrt(wx * wx + wy * wy);
    const float scale = lxy > 0.0f ? sqrt(fmax(1.0f - wz * wz, 0.0f)) / lxy / sqrt(wz + 1.0f) : 0.0f;
    const float px = wx * scale, py = wy * scale;
    /* the disk -> the square (Shirley-Chiu concentric map, inverted); t = 4/pi * the angle
       within the quadrant's octant pair, both ratios in [-1, 1] */
    const float ay = py < 0.0f ? -py : py;
    const int q02 = fabs(px) > ay;
    const float r_sign = q02 ? px : py;
    const float r = copysign(sqrt(px * px + py * py), r_sign);
    const float sgn = r_sign < 0.0f ? -1.0f : 1.0f;
    const float num = (q02 ? py : px) * sgn, den = (q02 ? px : py) * sgn;
    const float t = den > 0.0f ? 4.0f / SLFCL_PI * slfcl_atan_unit(num / den) * r : 0.0f;
    *u = clamp(((q02 ? r : t) + 1.0f) * 0.5f, 0.0f, 1.0f);
    *v = clamp(((q02 ? t : r) + 1.0f) * 0.5f, 0.0f, 1.0f);
}

inline float2 slfcl_hemisphere_to_square(float3 w)
{
    float u, v;
    slfcl_hemisphere_to_square_xyz(w.x, w.y, w.z, &u, &v);
    return (float2)(u, v);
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
