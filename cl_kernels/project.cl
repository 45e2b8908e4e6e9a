/* project.cl — project HRDFs onto exemplar bases and select their largest coefficients.
 *
 * Compile-time constants: M1, M2 (directions), NC (channels); WRITE_COEFFS to also emit the
 * kept coefficients (coding) instead of only residual and count (training, exemplar choice).
 *
 * One work-item per (HRDF h, exemplar a) pair:
 *  1. load H = ldexp(hrdf[h], shift[h]) (power-of-two scaling to max|H| in [0.5, 1): exact, and
 *     keeps energies of 1e-40 .. 1e38 radiance inside float32 range), channel-major in private
 *     memory so that every inner loop below runs over contiguous directions (vectorisable);
 *  2. S = U_a^T H V_a per channel, one row of S at a time (A_r = U_a[:, r]^T H, S_r = A_r V_a);
 *  3. e_j = sum_c S_j,c^2: one support shared by the channels, selected by channel-summed energy;
 *  4. keep the fewest largest e_j whose dropped energy is <= thr2[h], but at most kmax of them:
 *     bisection over the bit patterns of the energies (31 passes over M1*M2 values, no sort);
 *     ties at the cut are broken by index, lowest first. The passes sum energies as 64-bit
 *     fixed point (2^-40 units; |H|^2 <= M1*M2*NC < 2^18 so nothing overflows): integer sums are
 *     exact and associative, so the compiler may vectorise them;
 *  5. residual = sum of the dropped e_j (sum of positive terms: no cancellation of
 *     |H|^2 - sum kept^2), from the fixed-point sum, or a compensated float sum where that is too
 *     small for 1e-6 relative accuracy; count = number kept; with WRITE_COEFFS the kept
 *     (index r*M2 + c, value per channel) in increasing index order.
 */

#define MM (M1 * M2)
#define FIX_ONE 1099511627776.0f   /* 2^40 */

/* Fixed-point sum of the energies whose key is <= t. */
inline long dropped_at_or_below(const uint *key, const long *efix, uint t)
{
    long s = 0;
    for (int j = 0; j < MM; ++j) s += key[j] <= t ? efix[j] : 0;
    return s;
}

inline int count_above(const uint *key, uint t)
{
    int c = 0;
    for (int j = 0; j < MM; ++j) c += key[j] > t;
    return c;
}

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

    float H[NC][M1][M2];
    for (int i = 0; i < M1; ++i)
        for (int j = 0; j < M2; ++j)
            for (int c = 0; c < NC; ++c) H[c][i][j] = ldexp(Hg[(i * M2 + j) * NC + c], sh);

    float S[NC][MM];
    for (int r = 0; r < M1; ++r) {
        float A[NC][M2];
        for (int c = 0; c < NC; ++c)
            for (int j = 0; j < M2; ++j) A[c][j] = 0.0f;
        for (int i = 0; i < M1; ++i) {
            const float u = Ua[i * M1 + r];
            for (int c = 0; c < NC; ++c)
                for (int j = 0; j < M2; ++j) A[c][j] = fma(u, H[c][i][j], A[c][j]);
        }
        for (int c = 0; c < NC; ++c)
            for (int q = 0; q < M2; ++q) S[c][r * M2 + q] = 0.0f;
        for (int j = 0; j < M2; ++j) {
            __global const float *Vj = Va + j * M2;
            for (int c = 0; c < NC; ++c) {
                const float a = A[c][j];
                for (int q = 0; q < M2; ++q) S[c][r * M2 + q] = fma(a, Vj[q], S[c][r * M2 + q]);
            }
        }
    }
    float e[MM];
    uint key[MM];
    long efix[MM];
    long total = 0;
    for (int j = 0; j < MM; ++j) {
        float en = 0.0f;
        for (int c = 0; c < NC; ++c) en = fma(S[c][j], S[c][j], en);
        e[j] = en;
        key[j] = energy_key(en);
        efix[j] = (long)(en * FIX_ONE);
        total += efix[j];
    }

    /* Step 4: find the cut key and how many coefficients exactly at the cut are kept. */
    const float budget_f = thr2[h];
    const long budget = budget_f >= 4.0e18f / FIX_ONE ? (long)4e18 : (long)(budget_f * FIX_ONE);
    uint cut = 0x7F800000u;   /* keep every key above this ... */
    int keep_ties = 0;        /* ... and this many keys equal to it */
    int kept;
    if (total <= budget) {
        kept = 0;             /* the empty code is good enough (all-zero HRDFs cost nothing) */
    } else if (budget_f <= 0.0f) {
        cut = 0u;             /* drop only exact zeros */
        kept = count_above(key, 0u);
    } else {
        uint lo = 0u, hi = 0x7F800000u;   /* dropped(lo) <= budget < dropped(hi) */
        while (hi - lo > 1u) {
            uint mid = lo + (hi - lo) / 2u;
            if (dropped_at_or_below(key, efix, mid) <= budget) lo = mid; else hi = mid;
        }
        /* Keys equal to hi: drop as many as still fit the budget (never all of them). */
        const long room = budget - dropped_at_or_below(key, efix, lo);
        const long v = (long)(as_float(hi) * FIX_ONE);   /* > 0, else dropped(hi) would fit */
        const int n_eq = count_above(key, lo) - count_above(key, hi);
        const int drop = (int)clamp(room / max(v, 1L), 0L, (long)(n_eq - 1));
        cut = hi;
        keep_ties = n_eq - drop;
        kept = count_above(key, hi) + keep_ties;
    }
    if (kept > kmax) {
        uint lo = 0u, hi = 0x7F800000u;   /* count_above(lo) > kmax >= count_above(hi) */
        while (hi - lo > 1u) {
            uint mid = lo + (hi - lo) / 2u;
            if (count_above(key, mid) > kmax) lo = mid; else hi = mid;
        }
        cut = hi;
        keep_ties = kmax - count_above(key, hi);
        kept = kmax;
    }

    /* Step 5: one pass emits the kept coefficients and sums the dropped energy. */
    long res = 0;
    int ties = 0, t = 0;
    for (int j = 0; j < MM; ++j) {
        int keep = key[j] > cut;
        if (key[j] == cut) { keep = ties < keep_ties; ++ties; }
        if (!keep) { res += efix[j]; key[j] = 0u; continue; }
        key[j] = 1u;   /* from here on key marks the kept coefficients */
#ifdef WRITE_COEFFS
        coef_idx[(size_t)p * kmax + t] = (ushort)j;
        for (int c = 0; c < NC; ++c) coef_val[((size_t)p * kmax + t) * NC + c] = S[c][j];
#endif
        ++t;
    }
    float residual_f = (float)res / FIX_ONE;
    if (res < ((long)MM << 20)) {   /* too few fixed-point units for 1e-6: sum the floats */
        float2 acc = (float2)(0.0f, 0.0f);
        for (int j = 0; j < MM; ++j) if (key[j] == 0u) acc = kahan_add(acc, e[j]);
        residual_f = acc.x;
    }
    residual[p] = residual_f;
    count[p] = t;
}
