"""The viewer's folder: the page (index.html, viewer.js, the GLSL) and its data, ready for any
static server (``python -m http.server`` in it, then ``index.html``; ``?hud=0`` shows only the
canvas). Layout:

  index.html viewer.js glsl/*.glsl     the page (package data of slfcl.view, nothing fetched
                                       from elsewhere)
  data/view.json                       what the page loads: the panes (one per file), the
                                       G-buffer, the geometry, the camera
  data/pane{k}/{table}.bin             pane k's GPU tables (slfcl/view/tables.py)
  data/gbuffer.bin                     float32 (H, W, 8): u, v, object index, 0, view x, y, z, 0
  data/geometry.glb                    every mesh (slfcl/view/gltf.py)

The folder is written under a temporary name and renamed: nothing half-written is left.
"""
from __future__ import annotations

import json
import os
import shutil
import tempfile
from importlib import resources
from pathlib import Path

import numpy as np

from .._version import __version__
from ..gbuffer import GBuffer
from . import tables as gpu_tables

PAGE_FILES = ("index.html", "viewer.js", "gltf.js")
SLF_SUFFIXES = (".exr", ".npz", ".npy")          # uncompressed SLF files (slfcl.io)


def page_files() -> dict:
    """{relative path: bytes} of the page itself."""
    root = resources.files("slfcl.view")
    out = {name: root.joinpath("static", name).read_bytes() for name in PAGE_FILES}
    for f in root.joinpath("glsl").iterdir():
        if f.name.endswith(".glsl"):
            out[f"glsl/{f.name}"] = f.read_bytes()
    return out


def gbuffer_array(gb: GBuffer) -> np.ndarray:
    """(H, W, 8) float32: u, v, object index (-1 background), 0, view direction x, y, z, 0."""
    h, w = gb.shape
    a = np.zeros((h, w, 8), np.float32)
    a[..., 0:2] = gb.uv
    a[..., 2] = gb.object_index
    a[..., 4:7] = gb.view_dir
    a[gb.object_index < 0] = np.array([0, 0, -1, 0, 0, 0, 0, 0], np.float32)
    return a


def build(panes: list, gbuffer: GBuffer | None = None, glb: bytes | None = None, camera: dict | None = None,
          title: str = "slfcl view") -> dict:
    """{relative path: bytes} of the whole folder. ``panes``: [(label, {name: .slfc bytes or
    SurfaceLightField}, file size in bytes or None)], shown side by side at the same camera."""
    if not panes:
        raise ValueError("the viewer needs at least one file")
    if gbuffer is None and glb is None:
        raise ValueError("the viewer needs a G-buffer (deferred view) or a scene's geometry (orbit view)")
    files = page_files()
    manifest = {"slfcl_version": __version__, "title": title, "panes": [], "gbuffer": None, "geometry": None,
                "camera": camera}
    for k, (label, objects, nbytes) in enumerate(panes):
        desc, arrays = gpu_tables.scene_tables(objects)
        for name, a in arrays.items():
            path = f"data/pane{k}/{name}.bin"
            files[path] = a.astype(a.dtype.newbyteorder("<"), copy=False).tobytes()
            desc["tables"][name]["file"] = path
        desc.update(label=str(label), bytes=None if nbytes is None else int(nbytes))
        manifest["panes"].append(desc)
    if gbuffer is not None:
        h, w = gbuffer.shape
        files["data/gbuffer.bin"] = gbuffer_array(gbuffer).astype("<f4").tobytes()
        manifest["gbuffer"] = {"file": "data/gbuffer.bin", "width": int(w), "height": int(h),
                               "objects": list(gbuffer.objects)}
        if camera is None and gbuffer.camera:
            manifest["camera"] = {k: gbuffer.camera[k] for k in ("origin", "target", "up", "fov") if k in gbuffer.camera}
    if glb is not None:
        files["data/geometry.glb"] = bytes(glb)
        manifest["geometry"] = "data/geometry.glb"
    files["data/view.json"] = json.dumps(manifest, indent=1).encode()
    return files


def write_folder(path, files: dict) -> Path:
    """``files`` written into the folder ``path`` (created, or replaced if it holds an earlier
    export: its data/view.json), atomically by a rename."""
    path = Path(path)
    if path.exists():
        if not path.is_dir():
            raise ValueError(f"{path} exists and is not a folder")
        if any(path.iterdir()) and not (path / "data" / "view.json").is_file():
            raise ValueError(f"{path} is a folder that holds other files: export into a new or empty folder")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", dir=path.parent))
    try:
        for rel, data in files.items():
            p = tmp / rel
            p.parent.mkdir(parents=True, exist_ok=True)
            p.write_bytes(data)
        os.chmod(tmp, 0o755)
        if path.exists():
            old = path.with_name(f".{path.name}.old")
            shutil.rmtree(old, ignore_errors=True)
            path.rename(old)
            tmp.rename(path)
            shutil.rmtree(old, ignore_errors=True)
        else:
            tmp.rename(path)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return path


def check_atlases(panes: list, atlas_shapes: dict, source) -> None:
    """Each object's atlas in the files must be the one the scene's meshes were given (their uv
    index it): a scene loaded at another --texels than the capture's lays its charts out otherwise."""
    from ..render import shading_tables
    for label, objects, _ in panes:
        for name, obj in objects.items():
            if name not in atlas_shapes:
                raise ValueError(f"{label}: object {name!r} is not a mesh of {source} "
                                 f"(its meshes: {', '.join(atlas_shapes) or 'none'})")
            if atlas_shapes[name] is None:            # a plain mesh file: its uv are the atlas, any size
                continue
            geo = shading_tables(name, obj)[1]["geometry"]
            have, want = tuple(geo["atlas_shape"]), tuple(atlas_shapes[name])
            if have != want:
                raise ValueError(f"{label}: object {name!r} was captured on a {have[0]}x{have[1]} atlas, "
                                 f"{source} gives it {want[0]}x{want[1]}: load the scene with the capture's --texels")


def load_geometry(source, texels=None, names=()) -> tuple[dict, dict, dict | None]:
    """(meshes {name: arrays}, atlas shapes {name: (rows, cols) or None}, the scene camera or None)
    of a built-in scene, a Mitsuba XML file or a plain .obj / .ply mesh (needs the capture extra)."""
    from . import gltf
    from ..capture import DEFAULT_TEXELS, Camera, load_scene
    from ..capture._mitsuba import mitsuba
    src = str(source)
    if src.lower().endswith((".obj", ".ply")):
        mi = mitsuba()
        d = gltf.mesh_file_scene(src)
        stem = next(k for k in d if k != "type")
        try:
            shape = mi.load_dict(d[stem])
        except Exception as e:
            msg = str(e).strip().splitlines()
            raise ValueError(f"mesh file {src} could not be loaded: {msg[-1] if msg else type(e).__name__}") from None
        from ..capture.scenes import mesh_arrays
        arrays = mesh_arrays(shape)
        name = names[0] if len(names) == 1 else stem
        meshes = {name: arrays}
        gltf.check_uvs(meshes, [name], src)
        return meshes, {name: None}, None
    scene = load_scene(source, texels=DEFAULT_TEXELS if texels is None else texels)
    meshes = gltf.scene_meshes(scene)
    gltf.check_uvs(meshes, names, src)
    try:
        cam = Camera.from_scene(scene).to_dict()
    except ValueError:
        cam = None
    return meshes, {k: scene.atlas_shapes.get(k) for k in meshes}, cam


def view_files(inputs: list, scene=None, texels=None, gbuffer=None, camera: dict | None = None) -> dict:
    """The viewer's folder ({relative path: bytes}) for .slfc files (paths; each a pane: a single
    object's file or a scene file; an uncompressed SLF file, .exr / .npz / .npy, shows raw), a scene (``scene``: its meshes for the orbit view) and/or a
    G-buffer (a path or a GBuffer: the deferred view)."""
    from .. import container, io
    from ..codecs import codec_class, decode
    from ..scene import unpack_scene
    from . import gltf
    if not inputs:
        raise ValueError("give at least one .slfc file")
    if scene is None and gbuffer is None:
        raise ValueError("give --scene (the orbit view) or --gbuffer (the deferred view), or both")
    panes = []
    for f in inputs:
        if str(f).lower().endswith(SLF_SUFFIXES):        # an uncompressed SLF: shaded raw
            objects = io.load_slfs(f)
            panes.append((Path(f).name, objects, sum(s.nbytes for s in objects.values())))
            continue
        data = container.load(f)
        objects = unpack_scene(data)
        label = Path(f).name
        headers = [container.unpack(b)[0] for b in objects.values()]
        shaderless = sorted({codec_class(h).codec_id for h in headers if not codec_class(h).shades_codes(h)})
        if shaderless:                # SH, K-SVD (no shader of their own), CPCA in a transfer: shown decoded, raw
            objects = {k: decode(b) for k, b in objects.items()}
            label += f" ({', '.join(shaderless)}, decoded)"
        panes.append((label, objects, len(data)))
    gb = gbuffer if gbuffer is None or isinstance(gbuffer, GBuffer) else io.load_gbuffer(gbuffer)
    glb = None
    if scene is not None:
        names = list(dict.fromkeys(n for _, objs, _ in panes for n in objs))
        meshes, atlases, scene_cam = load_geometry(scene, texels, names)
        if len(meshes) == 1 and len(names) == 1 and names[0] not in meshes:
            meshes = {names[0]: next(iter(meshes.values()))}         # one mesh, one object: a plain mesh file
            atlases = {names[0]: next(iter(atlases.values()))}
        check_atlases(panes, atlases, scene)
        glb = gltf.glb_bytes(meshes)
        if camera is None and (gb is None or not gb.camera) and scene_cam is not None:
            camera = {k: scene_cam[k] for k in ("origin", "target", "up", "fov")}
    title = "slfcl view: " + " | ".join(label for label, _, _ in panes)
    return build(panes, gbuffer=gb, glb=glb, camera=camera, title=title)
