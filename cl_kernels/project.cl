/* project.cl — project HRDFs onto exemplar bases and select their largest coefficients.
 *
 * Compile-time constants: M1, M2 (directions), NC (channels); WRITE_COEFFS to also emit the
 * kept coefficients (coding) instead of only residual and count (training, exemplar choice).
 *
 * One work-item per (HRDF h, exemplar a) pair:
 *  1. load H = ldexp(hrdf[h], shift[h]) (power-of-two scaling to max|H| ~ 1: exact, and keeps
 *     energies of 1e-40 .. 1e7 radiance inside float32 range);
 *  2. S = U_a^T H V_a per channel, one row of S at a time (A_r = U_a[:, r]^T H, S_r = A_r V_a);
 *  3. e_j = sum_c S_j,c^2: one support shared by the channels, selected by channel-summed energy;
 *  4. keep the fewest largest e_j whose dropped energy is <= thr2[h], but at most kmax of them:
 *     bisection over the bit patterns of the energies (31 passes over M1*M2 values, no sort);
 *     ties at the cut are broken by index, lowest first;
 *  5. residual = sum of the dropped e_j (compensated sum of positive terms: no cancellation of
 *     |H|^2 - sum kept^2), count = number kept; with WRITE_COEFFS the kept (index r*M2 + c,
 *     value per channel) in increasing index order.
 */

#define MM (M1 * M2)

/* Sum of the energies whose key is <= t. */
inline float dropped_at_or_below(const float *e, uint t)
{
    float2 s = (float2)(0.0f, 0.0f);
    for (int j = 0; j < MM; ++j)
        if (energy_key(e[j]) <= t) s = kahan_add(s, e[j]);
    return s.x;
}

inline int count_above(const float *e, uint t)
{
    int c = 0;
    for (int j = 0; j < MM; ++j) c += energy_key(e[j]) > t;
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

    float H[MM * NC];
    for (int j = 0; j < MM * NC; ++j) H[j] = ldexp(Hg[j], sh);

    float S[MM * NC];
    float e[MM];
    float2 total = (float2)(0.0f, 0.0f);
    for (int r = 0; r < M1; ++r) {
        float A[M2 * NC];
        for (int j = 0; j < M2 * NC; ++j) A[j] = 0.0f;
        for (int i = 0; i < M1; ++i) {
            const float u = Ua[i * M1 + r];
            for (int j = 0; j < M2 * NC; ++j) A[j] = fma(u, H[i * M2 * NC + j], A[j]);
        }
        for (int q = 0; q < M2; ++q) {
            float s[NC];
            for (int c = 0; c < NC; ++c) s[c] = 0.0f;
            for (int j = 0; j < M2; ++j) {
                const float v = Va[j * M2 + q];
                for (int c = 0; c < NC; ++c) s[c] = fma(A[j * NC + c], v, s[c]);
            }
            float en = 0.0f;
            for (int c = 0; c < NC; ++c) { S[(r * M2 + q) * NC + c] = s[c]; en = fma(s[c], s[c], en); }
            e[r * M2 + q] = en;
            total = kahan_add(total, en);
        }
    }

    /* Step 4: find the cut key and how many coefficients exactly at the cut are kept. */
    const float budget = thr2[h];
    uint cut = 0x7F800000u;   /* keep every key above this ... */
    int keep_ties = 0;        /* ... and this many keys equal to it */
    int kept;
    if (total.x <= budget) {
        kept = 0;             /* the empty code is good enough (all-zero HRDFs cost nothing) */
    } else if (budget <= 0.0f) {
        cut = 0u;             /* drop only exact zeros */
        kept = count_above(e, 0u);
    } else {
        uint lo = 0u, hi = 0x7F800000u;   /* dropped(lo) <= budget < dropped(hi) */
        while (hi - lo > 1u) {
            uint mid = lo + (hi - lo) / 2u;
            if (dropped_at_or_below(e, mid) <= budget) lo = mid; else hi = mid;
        }
        /* Keys equal to hi: drop as many as still fit the budget (never all of them). */
        const float room = budget - dropped_at_or_below(e, lo);
        const float v = as_float(hi);
        const int n_eq = count_above(e, lo) - count_above(e, hi);
        int drop = (int)floor(room / v);
        drop = clamp(drop, 0, n_eq - 1);
        cut = hi;
        keep_ties = n_eq - drop;
        kept = count_above(e, hi) + keep_ties;
    }
    if (kept > kmax) {
        uint lo = 0u, hi = 0x7F800000u;   /* count_above(lo) > kmax >= count_above(hi) */
        while (hi - lo > 1u) {
            uint mid = lo + (hi - lo) / 2u;
            if (count_above(e, mid) > kmax) lo = mid; else hi = mid;
        }
        cut = hi;
        keep_ties = kmax - count_above(e, hi);
        kept = kmax;
    }

    /* Step 5: one pass emits the kept coefficients and sums the dropped energy. */
    float2 res = (float2)(0.0f, 0.0f);
    int ties = 0, t = 0;
    for (int j = 0; j < MM; ++j) {
        const uint k = energy_key(e[j]);
        int keep = k > cut;
        if (k == cut) { keep = ties < keep_ties; ++ties; }
        if (!keep) { res = kahan_add(res, e[j]); continue; }
#ifdef WRITE_COEFFS
        coef_idx[(size_t)p * kmax + t] = (ushort)j;
        for (int c = 0; c < NC; ++c) coef_val[((size_t)p * kmax + t) * NC + c] = S[j * NC + c];
#endif
        ++t;
    }
    residual[p] = res.x;
    count[p] = t;
}
