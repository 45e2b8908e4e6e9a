#!/usr/bin/env python
"""How well the capture's recorded variance predicts its real error.

A built-in scene is captured twice with independent seeds, at --low and --high spp. Per HRDF the
real squared error Σ (low − high)² is compared with what the two captures' variances predict,
Σ (var_low + var_high) (the high capture is noisy too). Figures last as `name: value`: per object
the median, 10 % and 90 % quantiles of real / predicted over its valid texels (1 is perfect).
Usage: python tools/bench_variance.py [--scene builtin:spheres] [--texels 8] [--angular 8x8]
       [--low 16] [--high 256]
"""
import argparse

import numpy as np


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scene", default="builtin:spheres")
    ap.add_argument("--texels", type=int, default=8)
    ap.add_argument("--angular", default="8x8")
    ap.add_argument("--low", type=int, default=16)
    ap.add_argument("--high", type=int, default=256)
    a = ap.parse_args(argv)
    from slfcl.capture import capture_slf, load_scene
    from slfcl.capture.trace import _check_angular
    ang = _check_angular(a.angular)
    scene = load_scene(a.scene, texels=a.texels)
    low = capture_slf(scene, angular=ang, spp=a.low, seed=1, progress=False)
    high = capture_slf(scene, angular=ang, spp=a.high, seed=2, progress=False)
    print(f"{a.scene}, texels {a.texels}, {ang[0]}x{ang[1]} directions, {a.low} vs {a.high} spp")
    for k in low:
        m = low[k].mask
        real = ((low[k].radiance[m].astype(np.float64) - high[k].radiance[m]) ** 2).sum((1, 2, 3))
        pred = (low[k].variance[m].astype(np.float64) + high[k].variance[m]).sum((1, 2, 3))
        r = real / np.maximum(pred, 1e-30)
        q10, q50, q90 = np.quantile(r, [0.1, 0.5, 0.9])
        print(f"{k}_texels: {int(m.sum())}")
        print(f"{k}_error_over_variance_median: {q50:.3f}")
        print(f"{k}_error_over_variance_q10_q90: {q10:.3f} {q90:.3f}")


if __name__ == "__main__":
    main()
