"""Cameras, G-buffers and path-traced reference frames of the same view.

G-buffer pixel (row y, col x) is the camera ray through the pixel centre ((x + 0.5) / W,
(y + 0.5) / H) of the film (row 0 at the top, as in the reference frame ``mi.render`` returns):
the object index, ``si.uv`` and ``si.to_local(-ray.d)`` (the shading frame, as the capture).
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from ..gbuffer import GBuffer
from ._mitsuba import is_jit, mitsuba


@dataclass
class Camera:
    """A pinhole camera; ``fov`` is the horizontal field of view in degrees."""

    origin: tuple = (0.0, -5.0, 2.0)
    target: tuple = (0.0, 0.0, 0.0)
    up: tuple = (0.0, 0.0, 1.0)
    fov: float = 40.0
    width: int = 320
    height: int = 240

    def __post_init__(self):
        for k in ("origin", "target", "up"):
            v = np.asarray(getattr(self, k), np.float64)
            if v.shape != (3,) or not np.all(np.isfinite(v)):
                raise ValueError(f"camera {k} must be 3 finite numbers, got {getattr(self, k)!r}")
            setattr(self, k, tuple(float(x) for x in v))
        fwd = np.subtract(self.target, self.origin)
        if np.linalg.norm(fwd) == 0:
            raise ValueError("camera origin and target coincide")
        if np.linalg.norm(np.cross(fwd, self.up)) <= 1e-9 * np.linalg.norm(fwd) * np.linalg.norm(self.up):
            raise ValueError(f"camera up {self.up} is parallel to the view direction (or zero)")
        if not (0 < float(self.fov) < 180):
            raise ValueError(f"camera fov must be in (0, 180) degrees, got {self.fov}")
        self.fov = float(self.fov)
        for k in ("width", "height"):
            v = getattr(self, k)
            if isinstance(v, bool) or int(v) != v or v < 1:
                raise ValueError(f"camera {k} must be an integer >= 1, got {v!r}")
            setattr(self, k, int(v))

    def to_dict(self) -> dict:
        return asdict(self)

    def sensor(self):
        mi = mitsuba()
        return mi.load_dict({
            "type": "perspective", "fov": self.fov, "fov_axis": "x",
            "to_world": mi.ScalarTransform4f().look_at(origin=list(self.origin), target=list(self.target), up=list(self.up)),
            "film": {"type": "hdrfilm", "width": self.width, "height": self.height, "rfilter": {"type": "box"},
                     "pixel_format": "rgb"}})

    @classmethod
    def from_scene(cls, scene, index: int = 0) -> "Camera":
        """The scene's own sensor (a perspective camera) as a Camera."""
        mi = mitsuba()
        sensors = scene.mi_scene.sensors()
        if not sensors or index >= len(sensors):
            raise ValueError(f"{scene.source} has no sensor {index}")
        sen = sensors[index]
        params = mi.traverse(sen)
        if "x_fov" not in params.keys():
            raise ValueError(f"sensor {index} of {scene.source} is not a perspective camera")
        m = np.array(sen.world_transform().matrix, np.float64).reshape(4, 4)
        o = m[:3, 3]
        fwd = m[:3, 2]
        up = m[:3, 1]
        w, h = (int(x) for x in np.array(sen.film().size()).ravel()[:2])
        fov = float(np.array(params["x_fov"]).ravel()[0])
        # Mitsuba's look_at flips x: a left-handed camera frame; the up vector is the frame's y.
        return cls(tuple(o), tuple(o + fwd), tuple(up), fov, w, h)


def _pixel_rays(cam):
    xs = (np.arange(cam.width) + 0.5) / cam.width
    ys = (np.arange(cam.height) + 0.5) / cam.height
    X, Y = np.meshgrid(xs, ys)
    return X.ravel(), Y.ravel()


def capture_gbuffer(scene, camera: Camera, objects=None) -> GBuffer:
    """Per pixel: index into ``objects`` (default: every capturable object, in scene order; pass
    ``list(slfs)`` to match a capture), uv, and the direction to the camera in the shading frame."""
    import drjit as dr
    mi = mitsuba()
    objects = scene.check_objects(objects)
    if not isinstance(camera, Camera):
        raise ValueError(f"camera must be a Camera, got {type(camera).__name__}")
    sensor = camera.sensor()
    X, Y = _pixel_rays(camera)
    n = len(X)
    idx = np.full(n, -1, np.int32)
    uv = np.zeros((n, 2), np.float32)
    wd = np.zeros((n, 3), np.float32)
    if is_jit(mi):
        keys = {int(np.array(dr.reinterpret_array(mi.UInt32, mi.ShapePtr(scene.shapes[o]))).ravel()[0]): i
                for i, o in enumerate(objects)}
        step = 1 << 20
        for s in range(0, n, step):
            ray, _ = sensor.sample_ray(0.0, 0.0, mi.Point2f(mi.Float(X[s:s + step]), mi.Float(Y[s:s + step])),
                                       mi.Point2f(0.5, 0.5))
            si = scene.mi_scene.ray_intersect(ray)
            valid = np.array(si.is_valid(), bool)
            key = np.array(dr.reinterpret_array(mi.UInt32, si.shape), np.int64)
            loc = np.array(si.to_local(-ray.d), np.float64).reshape(3, -1).T
            suv = np.array(si.uv, np.float64).reshape(2, -1).T
            sel = np.array([keys.get(int(k), -1) for k in key], np.int32)
            sel[~valid] = -1
            idx[s:s + step] = sel
            uv[s:s + step] = np.where(sel[:, None] >= 0, suv, 0)
            wd[s:s + step] = np.where(sel[:, None] >= 0, loc, 0)
    else:
        names = {o: i for i, o in enumerate(objects)}
        for i in range(n):
            ray, _ = sensor.sample_ray(0.0, 0.0, mi.Point2f(float(X[i]), float(Y[i])), mi.Point2f(0.5, 0.5))
            si = scene.mi_scene.ray_intersect(ray)
            if si.is_valid() and si.shape.id() in names:
                idx[i] = names[si.shape.id()]
                uv[i] = np.array(si.uv).ravel()[:2]
                wd[i] = np.array(si.to_local(-ray.d)).ravel()[:3]
    nrm = np.linalg.norm(wd, axis=1, keepdims=True)
    wd = np.divide(wd, nrm, out=np.zeros_like(wd), where=nrm > 0)
    h, w = camera.height, camera.width
    return GBuffer(idx.reshape(h, w), uv.reshape(h, w, 2), wd.reshape(h, w, 3), list(objects),
                   {**camera.to_dict(), "scene": scene.source,
                    "texels": scene.texels if not isinstance(scene.texels, tuple) else list(scene.texels),
                    "atlases": {o: [int(v) for v in scene.atlas_shapes[o]] for o in objects}})


def render_reference(scene, camera: Camera, spp: int = 64, seed: int = 0) -> np.ndarray:
    """(H, W, 3) float32 path-traced frame of the camera's view (box filter, the scene's integrator)."""
    mi = mitsuba()
    if not isinstance(camera, Camera):
        raise ValueError(f"camera must be a Camera, got {type(camera).__name__}")
    if isinstance(spp, bool) or not isinstance(spp, (int, np.integer)) or spp < 1:
        raise ValueError(f"spp must be an integer >= 1, got {spp!r}")
    img = mi.render(scene.mi_scene, sensor=camera.sensor(), integrator=scene.integrator, spp=int(spp), seed=int(seed))
    return np.array(img, np.float32)[..., :3]


def orbit_cameras(scene, n: int = 8, objects=None, elevation: float = 25.0, fov: float = 50.0,
                  width: int = 320, height: int = 240, distance: float | None = None, margin: float = 1.1) -> list:
    """``n`` cameras on a circle around the objects' bounding box (z up), looking at its centre,
    far enough for the bounding sphere to fit the view (kept inside closed built-in rooms)."""
    if isinstance(n, bool) or int(n) != n or n < 1:
        raise ValueError(f"orbit needs n >= 1 cameras, got {n!r}")
    lo, hi = scene.bbox(objects)
    c = (lo + hi) / 2
    r = float(np.linalg.norm(hi - lo) / 2)
    half = np.radians(min(fov, fov * height / width) / 2)
    d = float(distance) if distance is not None else margin * r / np.sin(half)
    el = np.radians(elevation)
    cams = []
    for k in range(int(n)):
        az = 2 * np.pi * k / n - np.pi / 2
        direction = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        dk = d
        if scene.inside is not None and distance is None:
            blo, bhi = (np.asarray(x) for x in scene.inside)
            # Largest t keeping c + t * direction 5 % inside the room.
            lim = [((bhi[i] - (bhi[i] - blo[i]) * 0.05 - c[i]) / direction[i]) if direction[i] > 1e-9 else
                   ((blo[i] + (bhi[i] - blo[i]) * 0.05 - c[i]) / direction[i]) if direction[i] < -1e-9 else np.inf
                   for i in range(3)]
            dk = min(d, min(lim))
        cams.append(Camera(tuple(c + dk * direction), tuple(c), scene.up, fov, width, height))
    return cams
