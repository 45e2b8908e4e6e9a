/* pixels.cl — the pixels a frame's per-pixel passes run over (footprint.cl's PIXELS): the object
 * pixels (pix_object >= 0) of every stride-th row and every stride-th column (stride 1: all of
 * them; the cell cache's sampling grid: its need_stride), listed on the device so the host neither
 * builds nor uploads a list.
 *
 * One work-item per run of RUN pixels of one row (of the grid): it counts its run's object pixels,
 * reserves their places with one atomic_add on *count and writes their numbers in raster order.
 * The runs land in the order their atomics come, so the list's order varies between frames and is
 * of no account: each pass writes a pixel's values at its number, or at its place in the list for
 * a later pass of the same frame that reads the same list. The host counts the pixels itself (the
 * launch sizes) and zeroes *count; the numpy twin is slfcl.reference.list_pixels.
 * Compile-time constant: RUN (slfcl.kernels.LIST_RUN). */

__kernel void list_pixels(
    __global const int *pix_object,     /* (height, width) object slot, -1 background */
    const int width, const int height, const int stride,
    __global int *count,                /* places taken so far (0 before) */
    __global int *list)                 /* the pixels' numbers y * width + x */
{
    const int cols = (width + stride - 1) / stride, runs = (cols + RUN - 1) / RUN;
    const int g = get_global_id(0);
    if (g >= ((height + stride - 1) / stride) * runs) return;
    const int y = (g / runs) * stride, c0 = (g % runs) * RUN, c1 = min(c0 + RUN, cols);
    __global const int *row = pix_object + y * width;
    int n = 0;
    for (int c = c0; c < c1; ++c)
        n += row[c * stride] >= 0;
    if (n == 0) return;
    int at = atomic_add(count, n);
    for (int c = c0; c < c1; ++c)
        if (row[c * stride] >= 0) list[at++] = y * width + c * stride;
}
