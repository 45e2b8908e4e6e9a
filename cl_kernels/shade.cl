/* shade.cl — deferred shading of EOB-coded and of uncompressed surface light fields from a
 * G-buffer; the program is common.cl + footprint.cl (the texel and direction lookup every shader
 * shares, its header says the steps) + this file.
 *
 * Compile-time constants: M1, M2 (directions), NC (channels); for shade_eob MAXK (largest
 * coefficient count of the scene, a bound against damaged tables).
 *
 * EOB: the direction interpolation is separable, H(xi) = sum_t s_t * lerp(U[i0, r_t], U[i1, r_t])
 * * lerp(V[j0, c_t], V[j1, c_t]), the exact bilinear interpolation of the decoded HRDF at no extra
 * cost per coefficient.
 *
 * Memory layout, for cache-friendly reads: the G-buffer as three arrays of one type each (object
 * index, uv, direction), read once per pixel, coalesced; per texel one int4 record (exemplar,
 * first coefficient, count, -); per coefficient one 16-byte float4 (values of up to three
 * channels, and the packed index r | c << 16 in the last lane), so a coefficient is one load.
 * Neighbouring pixels hit the same or neighbouring texels, whose coefficients lie together,
 * and the exemplars of a cluster, shared by many texels, stay in cache.
 */

__kernel void shade_eob(
    __global const int *pix_object,     /* (P,) object slot, -1 background */
    __global const float2 *pix_uv,      /* (P,) */
    __global const float4 *pix_dir,     /* (P,) direction to the camera, shading frame (xyz) */
    __global const int4 *objects,       /* (n_objects,) rows, cols, first atlas entry, - */
    __global const int *atlas,          /* concatenated atlas images: texel record or -1 */
    __global const int4 *records,       /* (n_texels,) exemplar, first coefficient, count, - */
    __global const float4 *coefs,       /* (n_coefs,) values (NC of 3 lanes), index r | c << 16 */
    __global const float *U,            /* (n_exemplars, M1, M1) */
    __global const float *V,            /* (n_exemplars, M2, M2) */
    const int n_pix,
    __global float *out)                /* (P, NC) */
{
    const int p = get_global_id(0);
    if (p >= n_pix) return;
    float a0 = 0.0f, a1 = 0.0f, a2 = 0.0f, wsum = 0.0f;
    float2 uv, fr;
    int4 cell;
    const int o = pixel_prologue(pix_object, pix_uv, pix_dir, p, &uv, &cell, &fr);
    if (o >= 0) {
        const float fa = fr.x, fb = fr.y;                 /* scalars: see footprint.cl */
        const int u0 = cell.s0 * M1, u1 = cell.s1 * M1, v0 = cell.s2 * M2, v1 = cell.s3 * M2;
        for (int k = 0; k < 4; ++k) {
            const int2 tw = texel2(objects, atlas, o, uv, k);
            const int tex = tw.x;
            const float w = as_float(tw.y);
            if (tex < 0) continue;
            wsum += w;
            const int4 rec = records[tex];
            const int ex = rec.x, first = rec.y, end = rec.y + min(rec.z, MAXK);
            __global const float *U0 = U + ex * M1 * M1 + u0;
            __global const float *U1 = U + ex * M1 * M1 + u1;
            __global const float *V0 = V + ex * M2 * M2 + v0;
            __global const float *V1 = V + ex * M2 * M2 + v1;
            for (int t = first; t < end; ++t) {
                const float4 cf = coefs[t];
                const uint rc = as_uint(cf.w);
                const int r = rc & 0xFFFFu, c = rc >> 16;
                const float ur = U0[r] + fa * (U1[r] - U0[r]), vc = V0[c] + fb * (V1[c] - V0[c]);
                const float g = w * ur * vc;
                a0 = fma(g, cf.x, a0);
                a1 = fma(g, cf.y, a1);
                a2 = fma(g, cf.z, a2);
            }
        }
    }
    store(out, p, a0, a1, a2, wsum);
}

/* The same interpolation on uncompressed HRDFs (N, M1, M2, NC): the image error then splits into
 * capture/interpolation error (this shader against the path-traced frame) and codec error. */
__kernel void shade_raw(
    __global const int *pix_object, __global const float2 *pix_uv, __global const float4 *pix_dir,
    __global const int4 *objects, __global const int *atlas,
    __global const float *radiance,     /* concatenated (n_texels, M1, M2, NC) */
    const int n_pix, __global float *out)
{
    const int p = get_global_id(0);
    if (p >= n_pix) return;
    float a0 = 0.0f, a1 = 0.0f, a2 = 0.0f, wsum = 0.0f;
    float2 uv, fr;
    int4 cell;
    const int o = pixel_prologue(pix_object, pix_uv, pix_dir, p, &uv, &cell, &fr);
    if (o >= 0) {
        const float4 cw = cell_weights(fr);
        const int4 co = cell_offsets(cell);
        const float w00 = cw.s0, w01 = cw.s1, w10 = cw.s2, w11 = cw.s3;   /* scalars: see footprint.cl */
        const int c00 = co.s0, c01 = co.s1, c10 = co.s2, c11 = co.s3;
        for (int k = 0; k < 4; ++k) {
            const int2 tw = texel2(objects, atlas, o, uv, k);
            const int tex = tw.x;
            const float w = as_float(tw.y);
            if (tex < 0) continue;
            wsum += w;
            __global const float *H = radiance + tex * M1 * M2 * NC;
#if NC == 3
            const float4 h = w00 * (float4)(vload3(0, H + c00), 0.0f) + w01 * (float4)(vload3(0, H + c01), 0.0f)
                           + w10 * (float4)(vload3(0, H + c10), 0.0f) + w11 * (float4)(vload3(0, H + c11), 0.0f);
#else
            const float4 h = (float4)(w00 * H[c00] + w01 * H[c01] + w10 * H[c10] + w11 * H[c11], 0.0f, 0.0f, 0.0f);
#endif
            a0 = fma(w, h.x, a0);
            a1 = fma(w, h.y, a1);
            a2 = fma(w, h.z, a2);
        }
    }
    store(out, p, a0, a1, a2, wsum);
}
