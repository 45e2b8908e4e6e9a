/* project.cl — project HRDFs onto exemplar bases and select their largest coefficients.
 *
 * Compile-time constants: M1, M2 (directions), NC (channels); KW (the widest of 16, 8, 4, 2, 1
 * dividing M1*M2); WRITE_COEFFS to also emit the kept coefficients (coding) instead of only
 * residual and count (training, exemplar choice).
 *
 * One work-item per (HRDF h, exemplar a) pair:
 *  1. H = hrdf[h] * 2^shift[h] (power-of-two scaling to max|H| in [0.5, 1): exact, and keeps
 *     energies of 1e-40 .. 1e38 radiance inside float32 range), as two multiplications by
 *     normal powers of two (PoCL's ldexp is a library call per value);
 *  2. B = H V_a, then S = U_a^T B, per channel, one output row at a time: the NC x M2
 *     accumulators of a row stay in registers and every inner loop is a broadcast scalar times
 *     a contiguous row (vectorises); S itself is kept only with WRITE_COEFFS;
 *  3. e_j = sum_c S_j,c^2: one support shared by the channels, selected by channel-summed energy;
 *  4. keep the fewest largest e_j whose dropped energy is <= thr2[h], but at most kmax of them:
 *     bisection over the bit patterns of the energies (no sort), stopped as soon as the bracket
 *     holds one key (threshold) or the count above mid is exactly kmax (cap); ties at the cut
 *     are broken by index, lowest first. Passes sum energies as 64-bit fixed point (2^-40
 *     units; |H|^2 <= M1*M2*NC < 2^18 so nothing overflows): integer sums are exact and
 *     associative, so the compiler vectorises them;
 *  5. residual = sum of the dropped e_j (positive terms: no cancellation of |H|^2 - sum kept^2)
 *     from one vectorised pass (keys below the cut, plus the dropped ties, which all have the
 *     cut's energy), or a compensated float sum where that is too small for 1e-6 relative
 *     accuracy; count = number kept; with WRITE_COEFFS the kept (index r*M2 + c, value per
 *     channel) in increasing index order.
 * docs/kernels.md has the variants measured.
 */

#define MM (M1 * M2)
#define FIX_ONE 1099511627776.0f   /* 2^40 */

/* The selection passes run over KW keys at a time as explicit vectors (KW: the widest of 16, 8,
 * 4, 2, 1 dividing MM); a vector comparison gives -1 where true. No built-in function is called
 * with a vector (vloadN, vstoreN, convert_*): a call passing a 256- or 512-bit vector by value has
 * an ABI that depends on the CPU's extensions (clang warns "AVX vector argument ... without
 * 'avx512f' enabled changes the ABI" on an AVX2 CPU). The keys are read as vectors through a union,
 * conversions are clang's __builtin_convertvector (convert_* elsewhere, where that ABI question
 * does not arise), and the lanes are summed through a union. */
#ifndef KW
#define KW 1
#endif
#if KW == 16
#define KUVEC uint16
#define KIVEC int16
#define KFVEC float16
#define KLVEC long16
#define AS_KFVEC as_float16
#elif KW == 8
#define KUVEC uint8
#define KIVEC int8
#define KFVEC float8
#define KLVEC long8
#define AS_KFVEC as_float8
#elif KW == 4
#define KUVEC uint4
#define KIVEC int4
#define KFVEC float4
#define KLVEC long4
#define AS_KFVEC as_float4
#elif KW == 2
#define KUVEC uint2
#define KIVEC int2
#define KFVEC float2
#define KLVEC long2
#define AS_KFVEC as_float2
#else
#define KUVEC uint
#endif
#if KW > 1
#if defined(__clang__)
#define TO_KLVEC(x) __builtin_convertvector((x), KLVEC)   /* float: toward zero, as C casts */
#elif KW == 16
#define TO_KLVEC(x) convert_long16_rtz(x)
#elif KW == 8
#define TO_KLVEC(x) convert_long8_rtz(x)
#elif KW == 4
#define TO_KLVEC(x) convert_long4_rtz(x)
#else
#define TO_KLVEC(x) convert_long2_rtz(x)
#endif
#endif

/* The energy keys of one pair, as scalars (s) and as KW-wide vectors (v). */
typedef union { uint s[MM]; KUVEC v[MM / KW]; } keys_t;

#if KW == 1
inline long dropped_le(const keys_t *keys, uint t, int *n)
{
    long s = 0;
    int c = 0;
    for (int j = 0; j < MM; ++j) {
        const int le = keys->s[j] <= t;
        s += le ? (long)(as_float(keys->s[j]) * FIX_ONE) : 0;
        c += le;
    }
    *n = c;
    return s;
}

inline int count_above(const keys_t *keys, uint t)
{
    int c = 0;
    for (int j = 0; j < MM; ++j) c += keys->s[j] > t;
    return c;
}
#else
inline long dropped_le(const keys_t *keys, uint t, int *n)
{
    KLVEC s = (KLVEC)(0);
    KIVEC c = (KIVEC)(0);
    for (int j = 0; j < MM / KW; ++j) {
        const KUVEC k = keys->v[j];
        const KIVEC le = k <= (KUVEC)(t);          /* -1 where true */
        s += TO_KLVEC(AS_KFVEC(k) * FIX_ONE) & TO_KLVEC(le);
        c -= le;
    }
    union { KLVEC v; long a[KW]; } sl;
    union { KIVEC v; int a[KW]; } cl;
    sl.v = s;
    cl.v = c;
    long ss = 0;
    int cc = 0;
    for (int i = 0; i < KW; ++i) { ss += sl.a[i]; cc += cl.a[i]; }
    *n = cc;
    return ss;
}

inline int count_above(const keys_t *keys, uint t)
{
    KIVEC c = (KIVEC)(0);
    for (int j = 0; j < MM / KW; ++j) c -= keys->v[j] > (KUVEC)(t);
    union { KIVEC v; int a[KW]; } cl;
    cl.v = c;
    int cc = 0;
    for (int i = 0; i < KW; ++i) cc += cl.a[i];
    return cc;
}
#endif

__kernel void project(
    __global const float *hrdf,          /* (n_hrdf, M1, M2, NC) */
    __global const int *shift,           /* (n_hrdf,) */
    __global const float *U,             /* (n_exemplars, M1, M1), row-major */
    __global const float *V,             /* (n_exemplars, M2, M2) */
    __global const int *pair_hrdf,       /* (n_pairs,) */
    __global const int *pair_exemplar,   /* (n_pairs,) */
    __global const float *thr2,          /* (n_hrdf,) allowed dropped energy, scaled units */
    const int kmax,
    const int n_pairs,
    __global float *residual,            /* (n_pairs,) scaled units */
    __global int *count                  /* (n_pairs,) */
#ifdef WRITE_COEFFS
    , __global ushort *coef_idx          /* (n_pairs, kmax) */
    , __global float *coef_val           /* (n_pairs, kmax, NC) scaled units */
#endif
    )
{
    const int p = get_global_id(0);
    if (p >= n_pairs) return;
    const int h = pair_hrdf[p];
    const int a = pair_exemplar[p];
    const int sh = shift[h];
    __global const float *Hg = hrdf + (size_t)h * MM * NC;
    __global const float *Ua = U + (size_t)a * M1 * M1;
    __global const float *Va = V + (size_t)a * M2 * M2;
    const float s1 = as_float((uint)(127 + sh / 2) << 23), s2 = as_float((uint)(127 + sh - sh / 2) << 23);

    /* B = H V per channel, row by row: accumulators of one row stay in registers. */
    float B[NC][M1][M2];
    for (int i = 0; i < M1; ++i) {
        float acc[NC][M2] = {{0.0f}};      /* one output row's accumulators, in registers */
        for (int j = 0; j < M2; ++j) {
            __global const float *Vj = Va + j * M2;
#pragma unroll
            for (int c = 0; c < NC; ++c) {
                const float hv = Hg[(i * M2 + j) * NC + c] * s1 * s2;
#pragma unroll
                for (int q = 0; q < M2; ++q) acc[c][q] = fma(hv, Vj[q], acc[c][q]);
            }
        }
#pragma unroll
        for (int c = 0; c < NC; ++c)
#pragma unroll
            for (int q = 0; q < M2; ++q) B[c][i][q] = acc[c][q];
    }
#ifdef WRITE_COEFFS
    float S[NC][MM];
#endif
    keys_t keys;
    long total = 0;
    int n_zero = 0;
    for (int r = 0; r < M1; ++r) {
        float acc[NC][M2] = {{0.0f}};      /* one output row's accumulators, in registers */
        for (int i = 0; i < M1; ++i) {
            const float u = Ua[i * M1 + r];
#pragma unroll
            for (int c = 0; c < NC; ++c)
#pragma unroll
                for (int q = 0; q < M2; ++q) acc[c][q] = fma(u, B[c][i][q], acc[c][q]);
        }
#pragma unroll
        for (int q = 0; q < M2; ++q) {
            float en = 0.0f;
#pragma unroll
            for (int c = 0; c < NC; ++c) en = fma(acc[c][q], acc[c][q], en);
            keys.s[r * M2 + q] = energy_key(en);
            total += (long)(en * FIX_ONE);
            n_zero += en == 0.0f;
#ifdef WRITE_COEFFS
#pragma unroll
            for (int c = 0; c < NC; ++c) S[c][r * M2 + q] = acc[c][q];
#endif
        }
    }

    const float budget_f = thr2[h];
    const long budget = budget_f >= 4.0e18f / FIX_ONE ? (long)4e18 : (long)(budget_f * FIX_ONE);
    uint cut = 0x7F800000u;
    int keep_ties = 0;
    int kept;
    if (total <= budget) {
        kept = 0;
    } else if (budget_f <= 0.0f) {
        cut = 0u;
        kept = MM - n_zero;   /* = count_above(&keys, 0), counted with the energies */
    } else {
        /* dropped(lo) <= budget < dropped(hi); n_lo, n_hi: keys <= lo, <= hi. */
        uint lo = 0u, hi = 0x7F800000u;
        long d_lo = 0;             /* zeros' fixed-point energy */
        int n_lo = n_zero, n_hi = MM;
        while (hi - lo > 1u) {
            if (n_hi - n_lo == 1) {   /* one key in (lo, hi]: it is the cut */
                uint k = hi;
                for (int j = 0; j < MM; ++j) k = keys.s[j] > lo ? min(k, keys.s[j]) : k;
                hi = k;
                break;
            }
            const uint mid = lo + (hi - lo) / 2u;
            int n_mid;
            const long d = dropped_le(&keys, mid, &n_mid);
            if (d <= budget) { lo = mid; d_lo = d; n_lo = n_mid; } else { hi = mid; n_hi = n_mid; }
        }
        const long room = budget - d_lo;
        const long v = (long)(as_float(hi) * FIX_ONE);
        const int n_eq = n_hi - n_lo;
        const int drop = (int)clamp(room / max(v, 1L), 0L, (long)(n_eq - 1));
        cut = hi;
        keep_ties = n_eq - drop;
        kept = (MM - n_hi) + keep_ties;
    }
    if (kept > kmax) {
        uint lo = 0u, hi = 0x7F800000u;
        int c_hi = 0;
        while (hi - lo > 1u) {
            const uint mid = lo + (hi - lo) / 2u;
            const int c = count_above(&keys, mid);
            if (c > kmax) lo = mid; else {
                hi = mid; c_hi = c;
                if (c == kmax) break;   /* no key in the rest of (lo, hi]: hi cuts exactly */
            }
        }
        cut = hi;
        keep_ties = kmax - c_hi;
        kept = kmax;
    }

    /* Residual: keys below the cut and the dropped ties at it (all ties have the same energy). */
    int n_dummy;
    const float e_cut = cut < 0x7F800000u ? as_float(cut) : 0.0f;   /* no cut: every key is dropped */
    const long res = dropped_le(&keys, cut, &n_dummy) - (long)keep_ties * (long)(e_cut * FIX_ONE);
    float residual_f = (float)res / FIX_ONE;
    if (res < ((long)MM << 20)) {   /* too few fixed-point units for 1e-6: compensated float sum */
        float2 acc = (float2)(0.0f, 0.0f);
        int n_eq = 0;
        for (int j = 0; j < MM; ++j) {
            if (keys.s[j] < cut) acc = kahan_add(acc, as_float(keys.s[j]));
            n_eq += keys.s[j] == cut;
        }
        residual_f = kahan_add(acc, (float)(n_eq - keep_ties) * e_cut).x;
    }
    residual[p] = residual_f;
    count[p] = kept;
#ifdef WRITE_COEFFS
    int ties = 0, t = 0;
    for (int j = 0; j < MM; ++j) {
        int keep = keys.s[j] > cut;
        if (keys.s[j] == cut) { keep = ties < keep_ties; ++ties; }
        if (!keep) continue;
        coef_idx[(size_t)p * kmax + t] = (ushort)j;
        for (int c = 0; c < NC; ++c) coef_val[((size_t)p * kmax + t) * NC + c] = S[c][j];
        ++t;
    }
#endif
}
