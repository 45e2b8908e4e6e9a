"""GBuffer: what a deferred shader needs per pixel of a view.

Per pixel: the index of the object seen (into ``objects``; -1 = background), its uv (the same
uv convention as :mod:`slfcl.capture`: texel (row, col) of an atlas (rows, cols) is centred at
uv = ((col + 0.5) / cols, (row + 0.5) / rows)), and the unit direction towards the camera in
that object's shading frame (``si.sh_frame`` in Mitsuba; z = shading normal).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(eq=False)
class GBuffer:
    object_index: np.ndarray  # (H, W) int32, -1 background
    uv: np.ndarray  # (H, W, 2) float32
    view_dir: np.ndarray  # (H, W, 3) float32, unit on object pixels, 0 on background
    objects: list = field(default_factory=list)
    camera: dict = field(default_factory=dict)  # JSON-safe camera description (optional)

    def __post_init__(self):
        oi = np.asarray(self.object_index)
        if oi.ndim != 2 or oi.size == 0:
            raise ValueError(f"object_index must be a non-empty (H, W) array, got shape {oi.shape}")
        if not np.issubdtype(oi.dtype, np.integer):
            if not np.all(np.isfinite(oi)) or not np.all(oi == np.round(oi)):
                raise ValueError(f"object_index must hold integers, got {oi.dtype} with fractional values")
        self.object_index = oi.astype(np.int32)
        h, w = oi.shape
        self.uv = np.asarray(self.uv, dtype=np.float32)
        self.view_dir = np.asarray(self.view_dir, dtype=np.float32)
        if self.uv.shape != (h, w, 2):
            raise ValueError(f"uv must have shape ({h}, {w}, 2), got {self.uv.shape}")
        if self.view_dir.shape != (h, w, 3):
            raise ValueError(f"view_dir must have shape ({h}, {w}, 3), got {self.view_dir.shape}")
        objs = self.objects
        if isinstance(objs, (str, bytes, dict)) or not isinstance(objs, (list, tuple, np.ndarray)) \
                or np.ndim(objs) != 1:
            raise TypeError(f"objects must be a list of object names, got {type(objs).__name__} {objs!r:.60}")
        if not all(isinstance(o, (str, np.str_)) and o for o in objs):
            raise TypeError(f"objects must be non-empty strings, got {list(objs)!r:.80}")
        self.objects = [str(o) for o in objs]
        if len(set(self.objects)) != len(self.objects):
            raise ValueError(f"object names must be unique, got {self.objects}")
        n = len(self.objects)
        bad = (self.object_index < -1) | (self.object_index >= n)
        if bad.any():
            y, x = np.argwhere(bad)[0]
            raise ValueError(f"object_index {int(self.object_index[y, x])} at pixel (row {y}, col {x}) "
                             f"is outside [-1, {n - 1}] ({n} objects)")
        fg = self.object_index >= 0
        for name, a in (("uv", self.uv), ("view_dir", self.view_dir)):
            bad = fg & ~np.all(np.isfinite(a), axis=-1)
            if bad.any():
                y, x = np.argwhere(bad)[0]
                raise ValueError(f"{name} is not finite at object pixel (row {y}, col {x}): {a[y, x]}")
        # Unit view directions on object pixels: a vector of any other finite, non-zero length is
        # normalised (in float64: a 1e38-long vector squared overflows float32); zero is refused.
        with np.errstate(over="ignore", invalid="ignore"):
            length = np.sqrt(np.sum(self.view_dir.astype(np.float64) ** 2, axis=-1))
        bad = fg & ~(length > 0)
        if bad.any():
            y, x = np.argwhere(bad)[0]
            raise ValueError(f"view_dir is zero at object pixel (row {y}, col {x})")
        off = fg & (np.abs(length - 1.0) > 1e-6)
        if off.any():
            v = self.view_dir.copy()
            v[off] = (self.view_dir[off].astype(np.float64) / length[off][:, None]).astype(np.float32)
            self.view_dir = v
        if not isinstance(self.camera, dict):
            raise TypeError(f"camera must be a dict, got {type(self.camera).__name__}")

    @property
    def shape(self) -> tuple[int, int]:
        return self.object_index.shape

    @property
    def coverage(self) -> float:
        """Fraction of pixels that see an object."""
        return float(np.mean(self.object_index >= 0))

    def __repr__(self):
        h, w = self.shape
        return f"GBuffer({w}x{h}, objects={self.objects}, coverage={self.coverage:.2f})"


def check_matches(gb: GBuffer, atlases: dict, where: str = "G-buffer") -> None:
    """ValueError when ``gb`` was not made for the objects ``atlases`` ({name: (rows, cols)}, what
    the files to shade hold): an object the G-buffer sees has no light field there, none of them
    has, or the atlas the G-buffer's uv refer to (its camera's "atlases", recorded by
    slfcl.capture.capture_gbuffer) is not the file's."""
    seen = np.unique(gb.object_index[gb.object_index >= 0])
    visible = [gb.objects[int(i)] for i in seen]
    if not visible:
        return
    missing = [o for o in visible if o not in atlases]
    if missing:
        raise ValueError(f"{where} sees objects {missing} that the files do not hold (they hold "
                         f"{', '.join(atlases) or 'none'}): a G-buffer of another scene?")
    recorded = gb.camera.get("atlases") if isinstance(gb.camera, dict) else None
    if isinstance(recorded, dict):
        for o in visible:
            shape = recorded.get(o)
            if shape is not None and [int(v) for v in np.ravel(shape)] != [int(v) for v in atlases[o]]:
                raise ValueError(f"{where} was made for a {shape[0]}x{shape[1]} atlas of {o!r}; the file's is "
                                 f"{atlases[o][0]}x{atlases[o][1]} (capture the G-buffer with the SLF's --texels)")
