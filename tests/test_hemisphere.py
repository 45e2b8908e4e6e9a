"""The square <-> hemisphere map in Python and in common.cl."""
import numpy as np

from slfcl import hemisphere as hs
from slfcl.cl import _source


def test_round_trip_and_equal_area(rng):
    u = rng.random((5000, 2))
    w = hs.square_to_hemisphere(u)
    assert np.allclose(np.linalg.norm(w, axis=-1), 1.0, atol=1e-12)
    assert np.all(w[:, 2] >= 0)
    assert np.allclose(hs.hemisphere_to_square(w), u, atol=1e-9)
    # Equal area: uniform square samples give a uniform hemisphere, so E[z] = 1/2, E[z^2] = 1/3.
    w = hs.square_to_hemisphere(rng.random((200000, 2)))
    assert abs(w[:, 2].mean() - 0.5) < 5e-3 and abs((w[:, 2] ** 2).mean() - 1 / 3) < 5e-3


def test_cell_centres_and_special_points():
    c = hs.cell_centres(7, 13)
    assert c.shape == (7, 13, 2)
    assert np.allclose(c[3, 0], (3.5 / 7, 0.5 / 13))
    assert np.allclose(hs.square_to_hemisphere(np.array([0.5, 0.5])), (0, 0, 1))
    # Below-horizon directions fold onto the horizon, and the map stays inside the square.
    u = hs.hemisphere_to_square(np.array([[1.0, 0.0, -0.3], [0.0, 0.0, 0.0]]))
    assert np.all((u >= 0) & (u <= 1))
    assert np.allclose(hs.square_to_hemisphere(u[0])[2], 0.0, atol=1e-12)


def test_matches_mitsuba(mitsuba_extra):
    from slfcl.capture._mitsuba import mitsuba
    mi = mitsuba()       # the variant slfcl chose: setting another here would leak into later tests
    rng = np.random.default_rng(0)
    u = rng.random((200, 2))
    for ui in u:
        wi = np.array(mi.warp.square_to_uniform_hemisphere(mi.Point2f(float(ui[0]), float(ui[1])))).ravel()
        assert np.allclose(wi, hs.square_to_hemisphere(ui), atol=2e-6)
        back = np.array(mi.warp.uniform_hemisphere_to_square(mi.Vector3f(*[float(x) for x in wi]))).ravel()
        assert np.allclose(back, hs.hemisphere_to_square(wi), atol=2e-5)


MAP_TEST_KERNEL = """
__kernel void maps(__global const float2 *u, __global const float *w_in, __global float *w_out,
                   __global float2 *u_out, const int n)
{
    int i = get_global_id(0);
    if (i >= n) return;
    float3 w = slfcl_square_to_hemisphere(u[i]);
    w_out[3 * i] = w.x; w_out[3 * i + 1] = w.y; w_out[3 * i + 2] = w.z;
    u_out[i] = slfcl_hemisphere_to_square((float3)(w_in[3 * i], w_in[3 * i + 1], w_in[3 * i + 2]));
}
"""


def test_common_cl_matches_python(runtime, rng):
    cl = runtime.cl
    prg = cl.Program(runtime.context, _source("common.cl") + MAP_TEST_KERNEL).build()
    n = 1009
    u = rng.random((n, 2)).astype(np.float32)
    u[:4] = [[0.5, 0.5], [0, 0], [1, 1], [0.5, 0]]
    w_in = rng.normal(size=(n, 3)).astype(np.float32)
    w_in[:, 2] = np.abs(w_in[:, 2])
    w_in[5] = (1, 0, 0)                           # on the horizon
    w_out = np.empty((n, 3), np.float32)
    u_out = np.empty((n, 2), np.float32)
    d = [runtime.to_device(u), runtime.to_device(w_in), runtime.empty(w_out.nbytes), runtime.empty(u_out.nbytes)]
    prg.maps(runtime.queue, (n,), None, *d, np.int32(n))
    cl.enqueue_copy(runtime.queue, w_out, d[2])
    cl.enqueue_copy(runtime.queue, u_out, d[3])
    assert np.max(np.abs(w_out - hs.square_to_hemisphere(u))) < 2e-6
    assert np.max(np.abs(u_out - hs.hemisphere_to_square(w_in))) < 2e-5
