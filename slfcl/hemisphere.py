"""Equal-area concentric square <-> hemisphere map.

The same map as Mitsuba 3's ``warp.square_to_uniform_hemisphere`` (Shirley-Chiu concentric disk,
lifted to the hemisphere by z = 1 - r^2), so directions captured by Mitsuba and looked up by the
renderer agree bit for bit up to float rounding. An HRDF of shape (m1, m2) samples the square at
cell centres ((i + 0.5) / m1, (j + 0.5) / m2): every cell covers the same solid angle 2*pi/(m1*m2).

``cl_kernels/common.cl`` holds the float32 twin of both directions of the map.
"""
from __future__ import annotations

import numpy as np

MAPPINGS = ("concentric",)


def square_to_disk(u: np.ndarray) -> np.ndarray:
    """(..., 2) points of [0,1]^2 -> (..., 2) points of the unit disk (concentric map)."""
    u = np.asarray(u, dtype=np.float64)
    x = 2.0 * u[..., 0] - 1.0
    y = 2.0 * u[..., 1] - 1.0
    q13 = np.abs(x) < np.abs(y)
    r = np.where(q13, y, x)
    rp = np.where(q13, x, y)
    with np.errstate(divide="ignore", invalid="ignore"):
        phi = 0.25 * np.pi * rp / r
    phi = np.where(q13, 0.5 * np.pi - phi, phi)
    phi = np.where((x == 0) & (y == 0), 0.0, phi)
    return np.stack([r * np.cos(phi), r * np.sin(phi)], axis=-1)


def disk_to_square(p: np.ndarray) -> np.ndarray:
    """Inverse of :func:`square_to_disk`."""
    p = np.asarray(p, dtype=np.float64)
    px, py = p[..., 0], p[..., 1]
    q02 = np.abs(px) > np.abs(py)
    r_sign = np.where(q02, px, py)
    r = np.copysign(np.hypot(px, py), r_sign)
    sgn = np.where(r_sign < 0, -1.0, 1.0)  # mulsign: flip by the sign of r_sign
    phi = np.arctan2(py * sgn, px * sgn)
    t = 4.0 / np.pi * phi
    t = np.where(q02, t, 2.0 - t) * r
    a = np.where(q02, r, t)
    b = np.where(q02, t, r)
    return np.stack([(a + 1.0) * 0.5, (b + 1.0) * 0.5], axis=-1)


def square_to_hemisphere(u: np.ndarray) -> np.ndarray:
    """(..., 2) points of [0,1]^2 -> (..., 3) unit vectors with z >= 0 (equal-area)."""
    p = square_to_disk(u)
    z = 1.0 - np.sum(p * p, axis=-1)
    p = p * np.sqrt(np.maximum(z + 1.0, 0.0))[..., None]
    return np.concatenate([p, z[..., None]], axis=-1)


def hemisphere_to_square(w: np.ndarray) -> np.ndarray:
    """(..., 3) directions (z >= 0, need not be unit) -> (..., 2) points of [0,1]^2.

    Directions below the horizon are folded onto it (z clamped to 0): a G-buffer pixel seen at a
    grazing angle must still land inside the square.
    """
    w = np.asarray(w, dtype=np.float64)
    n = np.linalg.norm(w, axis=-1, keepdims=True)
    w = np.divide(w, n, out=np.zeros_like(w), where=n > 0)
    z = np.clip(w[..., 2], 0.0, 1.0)
    xy = w[..., :2]
    lxy = np.linalg.norm(xy, axis=-1, keepdims=True)
    # On the horizon |xy| must be 1 so that the disk radius sqrt(1 - z) is right.
    target = np.sqrt(np.maximum(1.0 - z * z, 0.0))[..., None]
    xy = np.divide(xy * target, lxy, out=np.zeros_like(xy), where=lxy > 0)
    p = xy / np.sqrt(z + 1.0)[..., None]
    return np.clip(disk_to_square(p), 0.0, 1.0)


def cell_centres(m1: int, m2: int) -> np.ndarray:
    """(m1, m2, 2) square coordinates of the direction cells' centres: ((i+.5)/m1, (j+.5)/m2)."""
    a = (np.arange(m1) + 0.5) / m1
    b = (np.arange(m2) + 0.5) / m2
    return np.stack(np.meshgrid(a, b, indexing="ij"), axis=-1)


def directions(m1: int, m2: int) -> np.ndarray:
    """(m1, m2, 3) unit directions at the cell centres of an m1 x m2 HRDF."""
    return square_to_hemisphere(cell_centres(m1, m2))
