"""trimesh + open3d adapter: every trimesh and open3d call of the package lives here (STYLE.md 6).

- `load_mesh(path)`: a `.ply`, `.obj`, `.glb` or `.gltf` file -> `MeshPart`s, one per geometry of the
  file's scene graph, each in the file's frame (its node transform applied), with its colour source:
  per-vertex colours, per-face colours, or texture coordinates with the texture image ([H, W, 3]
  uint8); a textured part whose image cannot be found keeps its UVs with `missing_texture` set.
- `export_mesh(path, scene)`: a scene's arrays as a `trimesh.Trimesh` written by trimesh (format by
  suffix; a textured `.obj` writes its `.mtl` and texture PNG beside it).
- `Raycaster`: triangles added once to an `open3d.t.geometry.RaycastingScene` (Embree), rays cast with
  `nthreads`; results come back as numpy arrays.

Texture coordinates follow trimesh's convention (OpenGL's: v = 0 at the BOTTOM row of the image);
trimesh flips glTF's top-left origin on load and back on export.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import open3d as o3d
import trimesh

from ..errors import SceneError

log = logging.getLogger(__name__)

MESH_SUFFIXES = (".ply", ".obj", ".glb", ".gltf")
INVALID_ID = int(o3d.t.geometry.RaycastingScene.INVALID_ID)  # primitive id of a ray that hits nothing
DEFAULT_RGB = (160, 160, 160)  # faces of a mesh that carries no colour at all


@dataclass(frozen=True)
class MeshPart:
    """One geometry of a mesh file, in the file's frame (metres as stored), node transform applied."""

    name: str
    vertices: np.ndarray  # [V, 3] float64
    faces: np.ndarray  # [F, 3] int64
    vertex_rgb: np.ndarray | None = None  # [V, 3] uint8
    face_rgb: np.ndarray | None = None  # [F, 3] uint8
    uv: np.ndarray | None = None  # [V, 2] float64, v = 0 at the image's bottom row
    texture: np.ndarray | None = None  # [H, W, 3] uint8, row 0 at the top
    flat_rgb: tuple[int, int, int] = DEFAULT_RGB  # the material's main colour: used where nothing else is
    missing_texture: bool = False  # texture coordinates but no readable image


def _rgb(img: Any) -> np.ndarray | None:
    """A PIL image (any mode) -> [H, W, 3] uint8, None for None."""
    if img is None:
        return None
    return np.ascontiguousarray(np.asarray(img.convert("RGB"), dtype=np.uint8))


def _part(name: str, mesh: trimesh.Trimesh, transform: np.ndarray) -> MeshPart:
    v = np.asarray(mesh.vertices, dtype=np.float64)
    v = v @ transform[:3, :3].T + transform[:3, 3]
    f = np.asarray(mesh.faces, dtype=np.int64).reshape(-1, 3)
    vis = mesh.visual
    kind = getattr(vis, "kind", None)
    if kind == "vertex":
        return MeshPart(name, v, f, vertex_rgb=np.asarray(vis.vertex_colors, dtype=np.uint8)[:, :3].copy())
    if kind == "face":
        return MeshPart(name, v, f, face_rgb=np.asarray(vis.face_colors, dtype=np.uint8)[:, :3].copy())
    if isinstance(vis, trimesh.visual.TextureVisuals):
        mat = vis.material
        main = getattr(mat, "main_color", None)
        flat = tuple(int(c) for c in np.asarray(main, dtype=np.uint8)[:3]) if main is not None else DEFAULT_RGB
        img = getattr(mat, "image", None)  # SimpleMaterial (OBJ)
        if img is None:
            img = getattr(mat, "baseColorTexture", None)  # PBRMaterial (glTF)
        uv = None if vis.uv is None else np.asarray(vis.uv, dtype=np.float64).reshape(-1, 2)
        if uv is not None and len(uv) != len(v):
            uv = None
        if uv is None:
            return MeshPart(name, v, f, flat_rgb=flat)  # a material colour only
        tex = _rgb(img)
        return MeshPart(name, v, f, uv=uv, texture=tex, flat_rgb=flat, missing_texture=tex is None)
    return MeshPart(name, v, f)


def load_mesh(path: Path) -> list[MeshPart]:
    """The triangle geometries of a mesh file, scene graph flattened (point clouds and lines dropped).

    Raises `SceneError` for a missing file, an unsupported suffix, or a file trimesh cannot parse. A
    file that parses but holds no triangles returns parts with no faces (or none): the caller decides.
    """
    path = Path(path)
    if path.suffix.lower() not in MESH_SUFFIXES:
        raise SceneError(path, None, f"unsupported mesh format '{path.suffix}'", f"give one of {', '.join(MESH_SUFFIXES)}")
    if not path.is_file():
        raise SceneError(path, None, "mesh file missing")
    try:
        loaded = trimesh.load(str(path), force="scene", process=False)
    except Exception as exc:  # trimesh raises whatever its parsers raise (ValueError, KeyError, struct.error ...)
        raise SceneError(path, None, f"trimesh cannot read it: {type(exc).__name__}: {exc}") from exc
    parts = []
    for node in sorted(loaded.graph.nodes_geometry):  # sorted: a stable part order, whatever the file's dict order
        transform, geom_name = loaded.graph[node]
        geom = loaded.geometry.get(geom_name)
        if isinstance(geom, trimesh.Trimesh) and len(geom.faces):
            parts.append(_part(str(node), geom, np.asarray(transform, dtype=np.float64)))
    return parts


def export_mesh(path: Path, scene: Any) -> Path:
    """Write a scene's geometry (`vertices`, `faces` and its colour: `uv` + `texture`, else `vertex_rgb`,
    else `face_rgb`) with trimesh, format by suffix; returns `path`. Ground textures of map scenes are
    not baked: the ground exports as its flat face colour."""
    import PIL.Image  # trimesh's texture images are PIL images

    path = Path(path)
    kw: dict[str, Any] = {}
    if scene.uv is not None and scene.texture is not None:
        kw["visual"] = trimesh.visual.TextureVisuals(uv=np.asarray(scene.uv, dtype=np.float64),
                                                     image=PIL.Image.fromarray(np.ascontiguousarray(scene.texture)))
    elif scene.vertex_rgb is not None:
        kw["vertex_colors"] = np.asarray(scene.vertex_rgb, dtype=np.uint8)
    elif scene.face_rgb is not None:
        kw["face_colors"] = np.asarray(scene.face_rgb, dtype=np.uint8)
    mesh = trimesh.Trimesh(np.asarray(scene.vertices, dtype=np.float64), np.asarray(scene.faces, dtype=np.int64),
                           process=False, **kw)
    path.parent.mkdir(parents=True, exist_ok=True)
    mesh.export(str(path))
    return path


class Raycaster:
    """Triangles in an open3d `RaycastingScene`, built once; `cast` is the hot path of the renderer.

    Args:
        vertices: [V, 3] float (converted to float32), world metres.
        faces: [F, 3] integer vertex indices (converted to uint32); F >= 1.
        threads: threads for building and casting (0: open3d's choice, all cores).
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, threads: int = 0) -> None:
        self.threads = int(threads)
        self._scene = o3d.t.geometry.RaycastingScene(nthreads=self.threads)
        v = o3d.core.Tensor(np.ascontiguousarray(vertices, dtype=np.float32))
        f = o3d.core.Tensor(np.ascontiguousarray(faces, dtype=np.uint32))
        self._scene.add_triangles(v, f)

    def cast(self, rays: np.ndarray) -> dict[str, np.ndarray]:
        """First hits of [..., 6] float32 rays (origin xyz, direction xyz; directions need not be unit).

        Returns numpy arrays shaped like the rays' leading dims: `t_hit` float32 (in units of each
        direction's length; inf where nothing is hit), `primitive_ids` uint32 (the face index;
        `INVALID_ID` where nothing is hit), `primitive_uvs` [..., 2] float32 barycentric (u, v) (the hit
        is (1 - u - v) * p0 + u * p1 + v * p2 of the face's vertices), `primitive_normals` [..., 3]
        float32 (the face's unit normal by its winding, right hand).
        """
        rays = np.ascontiguousarray(rays, dtype=np.float32)
        out = self._scene.cast_rays(o3d.core.Tensor.from_numpy(rays), nthreads=self.threads)
        return {k: out[k].numpy() for k in ("t_hit", "primitive_ids", "primitive_uvs", "primitive_normals")}

    def list_intersections(self, rays: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Every hit along [N, 6] float32 rays: (ray index [K] int64, t_hit [K] float32), in ray order."""
        rays = np.ascontiguousarray(rays, dtype=np.float32).reshape(-1, 6)
        out = self._scene.list_intersections(o3d.core.Tensor.from_numpy(rays), nthreads=self.threads)
        splits = out["ray_splits"].numpy().astype(np.int64)
        ray_ids = np.repeat(np.arange(len(rays), dtype=np.int64), np.diff(splits))
        return ray_ids, out["t_hit"].numpy().astype(np.float32)
