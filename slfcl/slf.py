"""SurfaceLightField: per texel of an object's UV atlas, an m1 x m2 image of outgoing radiance
over the hemisphere of view directions (an HRDF), with C colour channels.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .hemisphere import MAPPINGS


def _first_bad(mask: np.ndarray) -> tuple:
    """Index tuple of the first True entry of ``mask`` (C order)."""
    return tuple(int(i) for i in np.unravel_index(int(np.argmax(mask)), mask.shape))


@dataclass(eq=False)
class SurfaceLightField:
    """Radiance ``(N, m1, m2, C)`` float32 for N texels, m1 x m2 directions, C = 1 or 3 channels.

    ``texels`` (N, 2) int gives each HRDF's (row, col) in an atlas of shape ``atlas_shape``
    (rows, cols); without it the texels form one row. ``mask`` (N,) bool marks the valid texels
    (on a chart); invalid ones carry no data, are never stored by a codec and decode to zero.
    ``mapping`` names the square <-> hemisphere map of the directions. ``variance``, optional,
    has radiance's shape: per texel, direction cell and channel, the variance of the Monte-Carlo
    mean that ``radiance`` holds (what a capture knows of its own noise; codecs may code down to it).
    """

    radiance: np.ndarray
    texels: np.ndarray | None = None
    atlas_shape: tuple[int, int] | None = None
    mask: np.ndarray | None = None
    mapping: str = "concentric"
    name: str = ""
    meta: dict = field(default_factory=dict)
    variance: np.ndarray | None = None

    def __post_init__(self):
        r = self.radiance
        if not isinstance(r, np.ndarray):
            raise TypeError(f"radiance must be a numpy array, got {type(r).__name__}")
        if r.ndim != 4:
            raise ValueError(f"radiance must have shape (N, m1, m2, C), got rank {r.ndim} shape {r.shape}")
        if r.dtype != np.float32:
            raise ValueError(f"radiance must be float32, got {r.dtype}")
        n, m1, m2, c = r.shape
        if n < 1 or m1 < 1 or m2 < 1:
            raise ValueError(f"radiance shape {r.shape} is empty")
        if c not in (1, 3):
            raise ValueError(f"radiance must have C = 1 or 3 channels, got {c}")
        if m1 * m2 > 65536:
            raise ValueError(f"m1 * m2 = {m1 * m2} directions exceed 65536 (indices are 16-bit)")
        if self.mapping not in MAPPINGS:
            raise ValueError(f"unknown hemisphere mapping {self.mapping!r}; known: {', '.join(MAPPINGS)}")
        if self.mask is None:
            self.mask = np.ones(n, dtype=bool)
        else:
            self.mask = np.asarray(self.mask)
            if self.mask.shape != (n,) or self.mask.dtype != np.bool_:
                raise ValueError(f"mask must be bool of shape ({n},), got {self.mask.dtype} {self.mask.shape}")
        if self.texels is None:
            # Without coordinates the texels fill the atlas in row-major order (one row by default).
            rows, cols = (1, n) if self.atlas_shape is None else self.atlas_shape
            if rows * cols != n:
                raise ValueError(f"without texels, atlas_shape {self.atlas_shape} must hold exactly N = {n} texels")
            self.texels = np.stack(np.divmod(np.arange(n), cols), axis=1).astype(np.int32)
            self.atlas_shape = (rows, cols)
        self.texels = np.asarray(self.texels)
        if self.texels.shape != (n, 2) or not np.issubdtype(self.texels.dtype, np.integer):
            raise ValueError(f"texels must be integer (row, col) of shape ({n}, 2), got {self.texels.dtype} {self.texels.shape}")
        self.texels = self.texels.astype(np.int32, copy=False)
        if self.atlas_shape is None:
            self.atlas_shape = (int(self.texels[:, 0].max()) + 1, int(self.texels[:, 1].max()) + 1)
        self.atlas_shape = tuple(int(s) for s in self.atlas_shape)
        if len(self.atlas_shape) != 2 or min(self.atlas_shape) < 1:
            raise ValueError(f"atlas_shape must be (rows, cols) >= 1, got {self.atlas_shape}")
        out = (self.texels < 0) | (self.texels >= np.array(self.atlas_shape))
        if out.any():
            i, k = _first_bad(out)
            raise ValueError(f"texel {i} has {('row', 'col')[k]} {int(self.texels[i, k])} outside the atlas {self.atlas_shape}")
        self._check_values()
        self._check_variance()

    def validate(self) -> "SurfaceLightField":
        """Check everything again (an SLF's arrays may have been changed since it was made):
        ValueError naming the first bad texel, field or value; returns self."""
        self.__post_init__()
        return self

    def _check_values(self):
        r = self.radiance[self.mask]
        index = np.flatnonzero(self.mask)
        for what, bad in (("NaN", np.isnan), ("infinite", np.isinf), ("negative", lambda a: a < 0)):
            m = bad(r)
            if m.any():
                i, a, b, c = _first_bad(m)
                raise ValueError(
                    f"radiance is {what} at texel {int(index[i])} (atlas row/col {tuple(self.texels[index[i]])}), "
                    f"direction ({a}, {b}), channel {c}: {r[i, a, b, c]!r}")

    def _check_variance(self):
        v = self.variance
        if v is None:
            return
        if not isinstance(v, np.ndarray) or v.dtype != np.float32 or v.shape != self.radiance.shape:
            got = f"{v.dtype} {v.shape}" if isinstance(v, np.ndarray) else type(v).__name__
            raise ValueError(f"variance must be float32 of radiance's shape {self.radiance.shape}, got {got}")
        r = v[self.mask]
        index = np.flatnonzero(self.mask)
        m = ~np.isfinite(r) | (r < 0)
        if m.any():
            i, a, b, c = _first_bad(m)
            raise ValueError(f"variance is negative or not finite at texel {int(index[i])}, direction ({a}, {b}), "
                             f"channel {c}: {r[i, a, b, c]!r}")

    # Shapes -----------------------------------------------------------------------------------
    @property
    def n_texels(self) -> int:
        return self.radiance.shape[0]

    @property
    def angular_shape(self) -> tuple[int, int]:
        return self.radiance.shape[1], self.radiance.shape[2]

    @property
    def channels(self) -> int:
        return self.radiance.shape[3]

    @property
    def n_valid(self) -> int:
        return int(self.mask.sum())

    @property
    def nbytes(self) -> int:
        """Bytes of the raw float32 radiance of the valid texels (what compression ratios divide)."""
        return self.n_valid * int(np.prod(self.radiance.shape[1:])) * 4

    def atlas_index(self) -> np.ndarray:
        """(rows, cols) int32 image: the HRDF index of each atlas texel, -1 where none is valid."""
        return atlas_image(self.texels, self.mask, self.atlas_shape, np.flatnonzero(self.mask))

    def with_radiance(self, radiance: np.ndarray, variance: np.ndarray | None = None) -> "SurfaceLightField":
        """The same texels and mapping with other radiance (e.g. a decoded or denoised one); the
        variance is not carried over (it described the old radiance's noise)."""
        return SurfaceLightField(radiance, self.texels.copy(), self.atlas_shape, self.mask.copy(),
                                 self.mapping, self.name, dict(self.meta), variance)

    def __repr__(self):
        n, m1, m2, c = self.radiance.shape
        return (f"SurfaceLightField({self.name + ', ' if self.name else ''}{self.n_valid}/{n} valid texels, "
                f"{m1}x{m2} directions, C={c}, atlas {self.atlas_shape[0]}x{self.atlas_shape[1]}, {self.mapping})")


def atlas_image(texels, mask, atlas_shape, values) -> np.ndarray:
    """(rows, cols) int32 image of ``values`` (one per valid texel) at the valid texels' atlas
    positions, -1 elsewhere; ``texels`` None means the atlas in row-major order."""
    rows, cols = atlas_shape
    img = np.full(rows * cols, -1, np.int32)
    valid = np.flatnonzero(mask)
    pos = valid if texels is None else texels[valid, 0] * cols + texels[valid, 1]
    img[pos] = values
    return img.reshape(rows, cols)
