"""A synthetic but realistic surface light field: the built-in data of ``slfcl demo --synthetic``,
the benchmarks and the tests, needing no renderer.

Each texel of a rows x cols atlas sees one area light and a dimmer fill light. Its HRDF is a
diffuse term (albedo varying smoothly over the atlas, shadowed in places) plus glossy lobes
(an isotropic Gaussian-in-angle lobe of varying roughness around each light's mirror direction,
which moves smoothly across the atlas as the normal of a curved surface would), so neighbouring
texels are similar, the dynamic range is high, and some lobes are sharper than a cell. Like a
real capture, each value is the average over its direction cell (``supersample``^2 stratified
directions per cell), so sharp lobes are filtered, not aliased.
"""
from __future__ import annotations

import numpy as np

from .hemisphere import square_to_hemisphere
from .slf import SurfaceLightField


def glossy_slf(rows: int = 32, cols: int = 32, m1: int = 16, m2: int = 16, channels: int = 3,
               seed: int = 0, roughness: tuple[float, float] = (0.08, 0.4), highlight: float = 50.0,
               black_fraction: float = 0.02, invalid_fraction: float = 0.0, supersample: int = 3) -> SurfaceLightField:
    rng = np.random.default_rng(seed)
    n = rows * cols
    y, x = np.meshgrid(np.linspace(0, 1, rows), np.linspace(0, 1, cols), indexing="ij")
    y, x = y.ravel(), x.ravel()

    def smooth(freq=3.0):  # a smooth random field over the atlas, in [0, 1]
        a, b, p, q = rng.uniform(0.5, freq, 4)
        ph = rng.uniform(0, 2 * np.pi, 2)
        return 0.5 + 0.25 * (np.sin(a * 2 * np.pi * x + ph[0]) * np.cos(b * 2 * np.pi * y)
                             + np.sin(p * 2 * np.pi * y + ph[1]) * np.cos(q * np.pi * x))

    ss = max(1, int(supersample))
    sub = (np.arange(ss) + 0.5) / ss
    albedo = np.stack([0.15 + 0.7 * smooth() for _ in range(channels)], axis=1)   # (n, C)
    shadow = np.clip(3.0 * (smooth(2.0) - 0.2), 0.05, 1.0)         # soft shadows
    rough = roughness[0] + (roughness[1] - roughness[0]) * smooth(2.0)
    lights = []
    for k, (power, colour) in enumerate([(highlight, np.ones(channels)),
                                        (0.15 * highlight, np.linspace(0.6, 1.0, channels))]):
        # The light's direction in each texel's frame tilts smoothly across the atlas.
        th = 0.15 + 0.9 * (x if k == 0 else 1 - y) * 0.9
        ph = 2 * np.pi * (0.3 * k + 0.6 * (y if k == 0 else x))
        l = np.stack([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)], axis=1)
        lights.append((power, colour, l, l * np.array([-1, -1, 1]), shadow if k == 0 else np.ones(n)))
    H = np.zeros((n, m1 * m2, channels))
    for a in sub:
        for b in sub:
            u = np.stack(np.meshgrid((np.arange(m1) + a) / m1, (np.arange(m2) + b) / m2, indexing="ij"), -1)
            w = square_to_hemisphere(u).reshape(-1, 3)          # (M, 3) one direction per cell
            for power, colour, l, r, vis in lights:
                ang = np.arccos(np.clip(r @ w.T, -1, 1))         # (n, M) angle to the mirror direction
                lobe = np.exp(-0.5 * (ang / rough[:, None]) ** 2) / (2 * np.pi * rough[:, None] ** 2)
                diffuse = np.clip(l[:, 2], 0, 1)[:, None] / np.pi * (power / 20.0)
                H += vis[:, None, None] * (diffuse[:, :, None] * albedo[:, None, :]
                                           + 0.3 * (power / 20.0) * lobe[:, :, None] * colour[None, None, :])
    H /= ss * ss
    H = H.reshape(n, m1, m2, channels)
    H[rng.random(n) < black_fraction] = 0.0
    mask = rng.random(n) >= invalid_fraction
    H[~mask] = 0.0
    return SurfaceLightField(H.astype(np.float32), atlas_shape=(rows, cols), mask=mask, name="synthetic")
