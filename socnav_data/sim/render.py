"""CPU ray-casting renderer: a pinhole camera in a `Scene` -> RGB, metric depth, class ids, instance ids.

Camera: OpenCV's pixel convention (integer coordinates are pixel centres). The ray of pixel (u, v) has
camera-frame direction (forward 1, left -(u - cx) / fx, up -(v - cy) / fy) (x forward, y left, z up),
turned by the pitch (a right-handed rotation about +y, the left axis: pitch > 0 looks down), then by
the yaw (counter-clockwise about +z from the map's +x), from (x, y, floor_z + mount_height). Since the
forward component is 1 before the rotations, open3d's `t_hit` (in units of the direction's length) is
the depth along the optical axis itself.

Colour: the face's colour (flat; vertex colours at the hit's barycentric coordinates; or the texture's
nearest texel at the interpolated UV, repeating), or for the raster faces of map scenes (ground, box
tops) the ground raster's texel under the hit, times Lambert shading with a fixed sun: ambient + diffuse
* max(0, n . sun), n the face normal turned towards the camera (map scenes, whose faces all wind
outward, skip the turn). Misses show the sky gradient. With `supersample` s > 1, RGB is the mean of
s x s rays per pixel on a regular sub-grid; depth, class and instance come from the pixel-centre rays
(odd s: the sub-grid's centre ray, whose direction is computed to the same bits; even s: one extra
ray per pixel), so they equal those of s = 1 exactly.

Speed (numpy, no per-pixel Python): camera-frame directions are computed once per camera and turned per
pose by one complex product written into a reused ray buffer; faces' shaded colours and class ids are
packed into one uint32 per face (and per ground texel), so one gather gives both; the ground texel
of every hit is an affine function of its depth; only pixels on vertex-coloured or textured faces take
the slower per-pixel path. No BLAS call: OpenBLAS's spinning threads slow open3d's own.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Annotated

import numpy as np
from annotated_types import Interval

from ..config import NonNegativeFloat, PositiveFloat, PositiveInt, raise_problems
from ..io.meshes import INVALID_ID, Raycaster
from . import classes
from .scene import FLAT, TEXTURE, VERTEX, Scene

Degrees = Annotated[float, Interval(gt=-90.0, lt=90.0)]


@dataclass(frozen=True)
class CameraSpec:
    """A pinhole camera: image size, intrinsics (from `hfov_deg` unless given), mount height, pitch."""

    width: PositiveInt = 224
    height: PositiveInt = 160
    hfov_deg: Annotated[float, Interval(gt=0.0, lt=180.0)] = 90.0  # used when fx is None: fx = fy = (W / 2) / tan(hfov / 2)
    fx: PositiveFloat | None = None
    fy: PositiveFloat | None = None  # None: fx
    cx: float | None = None  # None: (width - 1) / 2
    cy: float | None = None  # None: (height - 1) / 2
    mount_height_m: PositiveFloat = 1.5  # camera centre above the floor
    pitch_deg: Degrees = 0.0  # > 0 looks down (right-handed rotation about +y, the left axis)
    supersample: Annotated[int, Interval(ge=1, le=8)] = 1  # s x s rays per pixel for RGB (area-averaged)

    def __post_init__(self) -> None:
        problems = []
        if self.width < 1 or self.height < 1:
            problems.append(("width/height", f"{self.width}x{self.height}: need at least 1x1 pixels"))
        if not 0 < self.hfov_deg < 180:
            problems.append(("hfov_deg", f"{self.hfov_deg}: need 0 < hfov_deg < 180"))
        for name in ("fx", "fy"):
            v = getattr(self, name)
            if v is not None and not (math.isfinite(v) and v > 0):
                problems.append((name, f"{v}: need a positive focal length in pixels"))
        for name in ("cx", "cy"):
            v = getattr(self, name)
            if v is not None and not math.isfinite(v):
                problems.append((name, f"{v}: need a finite principal point in pixels"))
        if not (math.isfinite(self.mount_height_m) and self.mount_height_m > 0):
            problems.append(("mount_height_m", f"{self.mount_height_m}: need a positive height in metres"))
        if not -90 < self.pitch_deg < 90:
            problems.append(("pitch_deg", f"{self.pitch_deg}: need -90 < pitch_deg < 90"))
        if not 1 <= self.supersample <= 8:
            problems.append(("supersample", f"{self.supersample}: need 1..8 rays per pixel side"))
        raise_problems(problems)

    def intrinsics(self) -> tuple[float, float, float, float]:
        """(fx, fy, cx, cy) in pixels."""
        fx = self.fx if self.fx is not None else (self.width / 2) / math.tan(math.radians(self.hfov_deg) / 2)
        fy = self.fy if self.fy is not None else fx
        cx = self.cx if self.cx is not None else (self.width - 1) / 2
        cy = self.cy if self.cy is not None else (self.height - 1) / 2
        return float(fx), float(fy), float(cx), float(cy)


# Presets. "person": a walking person's chest/eye-level camera (CityWalker-style walking videos: a phone
# or action camera at about 1.5 m), 90 deg horizontal field of view, level. "quadruped": a legged
# robot's body or head camera at 0.5 m (Spot's front stereo pair sits about 0.5-0.6 m up when standing,
# a Go1's head camera about 0.4-0.5 m), same optics. Both at the samples' 224x160.
CAMERA_PRESETS: dict[str, CameraSpec] = {
    "person": CameraSpec(width=224, height=160, hfov_deg=90.0, mount_height_m=1.5, pitch_deg=0.0),
    "quadruped": CameraSpec(width=224, height=160, hfov_deg=90.0, mount_height_m=0.5, pitch_deg=0.0),
}


@dataclass(frozen=True)
class LightSpec:
    """A fixed sun: azimuth counter-clockwise from +x (east), elevation above the horizon, towards the sun."""

    sun_azimuth_deg: float = 135.0
    sun_elevation_deg: Annotated[float, Interval(ge=-90.0, le=90.0)] = 50.0
    ambient: NonNegativeFloat = 0.4
    diffuse: NonNegativeFloat = 0.6

    def __post_init__(self) -> None:
        problems = []
        if not math.isfinite(self.sun_azimuth_deg):
            problems.append(("sun_azimuth_deg", f"{self.sun_azimuth_deg}: need a finite angle"))
        if not -90 <= self.sun_elevation_deg <= 90:
            problems.append(("sun_elevation_deg", f"{self.sun_elevation_deg}: need -90..90"))
        if not (self.ambient >= 0 and self.diffuse >= 0):
            problems.append(("ambient/diffuse", f"{self.ambient}, {self.diffuse}: need >= 0"))
        raise_problems(problems)

    def sun(self) -> np.ndarray:
        """[3] unit vector towards the sun, world frame."""
        az, el = math.radians(self.sun_azimuth_deg), math.radians(self.sun_elevation_deg)
        return np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])


@dataclass
class View:
    """One rendered frame."""

    rgb: np.ndarray  # [H, W, 3] uint8
    depth_m: np.ndarray  # [H, W] float32 metres along the optical axis, 0.0 where a ray hits nothing (sky)
    class_id: np.ndarray  # [H, W] uint8 (classes ids; 0 sky)
    instance: np.ndarray  # [H, W] int32 (0 none)

    def fraction_nearer(self, limit_m: float) -> float:
        """Share of all pixels whose surface is nearer than `limit_m` (a camera inside geometry sees mostly these)."""
        return float(((self.depth_m > 0) & (self.depth_m < limit_m)).mean())


def _pack(rgb: np.ndarray, cls: np.ndarray, special: np.ndarray | None = None) -> np.ndarray:
    """[N, 3] uint8 colour + [N] class (+ [N] bool "needs the per-pixel path") -> [N] uint32 (bytes r, g, b, a)."""
    out = np.empty((len(cls), 4), dtype=np.uint8)
    out[:, :3] = rgb
    out[:, 3] = cls
    if special is not None:
        out[:, 3] |= np.where(special, 0x80, 0).astype(np.uint8)
    return out.view(np.uint32).ravel()


def _rgb_of(packed: np.ndarray, h: int, w: int) -> np.ndarray:
    """[H*W] uint32 packed pixels -> [H, W, 3] uint8 RGB, contiguous. Four pixels' 16 bytes become 12 by
    shifts on uint32 words (a byte-strided numpy copy is ~3x slower); little-endian hosts, else a copy."""
    n = h * w
    if not np.little_endian or n % 4:
        return np.ascontiguousarray(packed.view(np.uint8).reshape(h, w, 4)[..., :3])
    q = packed.reshape(-1, 4)
    p1, p2 = q[:, 1], q[:, 2]
    out = np.empty((len(q), 3), dtype=np.uint32)
    np.bitwise_or(q[:, 0] & np.uint32(0xFFFFFF), p1 << np.uint32(24), out=out[:, 0])
    np.bitwise_or((p1 >> np.uint32(8)) & np.uint32(0xFFFF), p2 << np.uint32(16), out=out[:, 1])
    np.bitwise_or((p2 >> np.uint32(16)) & np.uint32(0xFF), q[:, 3] << np.uint32(8), out=out[:, 2])
    return out.view(np.uint8).reshape(h, w, 3)


def _u8(x: np.ndarray) -> np.ndarray:
    return np.clip(np.round(x), 0, 255).astype(np.uint8)


class Renderer:
    """Renders views of one scene with one camera.

    Args:
        scene: the scene (its triangles are added to an open3d RaycastingScene once, here).
        camera: the camera; `camera.supersample` applies to `render`.
        light: the sun.
        threads: threads for open3d's cast (0: all cores).
    """

    def __init__(self, scene: Scene, camera: CameraSpec, light: LightSpec = LightSpec(), threads: int = 0) -> None:
        self.scene, self.camera, self.light, self.threads = scene, camera, light, threads
        self._caster = Raycaster(scene.vertices, scene.faces, threads)
        self._fx, self._fy, self._cx, self._cy = camera.intrinsics()
        self._dirs: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self._bufs: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = {}
        self._sky: dict[int, np.ndarray] = {}
        self._faces_setup()
        self._ground_setup()

    # -- set-up (once per renderer) ---------------------------------------------------------------------
    def _camera_dirs(self, s: int) -> tuple[np.ndarray, np.ndarray]:
        """([H*s*W*s, 3] float32 camera-frame directions after the pitch, row-major pixels; [3, H*s*W*s] the
        same, planar). The forward component is 1 before the pitch."""
        if s not in self._dirs:
            w, h = self.camera.width, self.camera.height
            u = (np.arange(w * s, dtype=np.float64) + 0.5) / s - 0.5
            v = (np.arange(h * s, dtype=np.float64) + 0.5) / s - 0.5
            left = np.broadcast_to(-(u - self._cx) / self._fx, (h * s, w * s)).ravel()
            up = np.broadcast_to((-(v - self._cy) / self._fy)[:, None], (h * s, w * s)).ravel()
            p = math.radians(self.camera.pitch_deg)
            cp, sp = math.cos(p), math.sin(p)
            d = np.stack([cp + sp * up, left, -sp + cp * up], axis=1).astype(np.float32)
            self._dirs[s] = (d, np.ascontiguousarray(d.T))
        return self._dirs[s]

    def _sky_packed(self, s: int) -> np.ndarray:
        """[H*s*W*s] uint32 sky colours (class 0) by ray elevation: the yaw does not change it."""
        if s not in self._sky:
            d = self._camera_dirs(s)[0].astype(np.float64)
            f = np.clip(d[:, 2] / np.linalg.norm(d, axis=1), 0.0, 1.0)[:, None]
            top, hor = np.array(self.scene.sky_top_rgb, np.float64), np.array(self.scene.sky_horizon_rgb, np.float64)
            self._sky[s] = _pack(_u8(hor + (top - hor) * f), np.zeros(len(f), np.uint8))
        return self._sky[s]

    def _faces_setup(self) -> None:
        """Per-face tables: shaded colour + class packed (front side, and back side unless every face winds
        outward), instance, colour source."""
        sc = self.scene
        v = sc.vertices.astype(np.float64)
        f = sc.faces.astype(np.int64)
        n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
        n /= np.maximum(np.linalg.norm(n, axis=1), 1e-300)[:, None]
        ndl = n @ self.light.sun()
        a, d = self.light.ambient, self.light.diffuse
        self._shade_front = (a + d * np.maximum(ndl, 0.0)).astype(np.float32)
        self._shade_back = (a + d * np.maximum(-ndl, 0.0)).astype(np.float32)
        self._src = sc.face_sources()
        self._cls = sc.face_class
        self._faces = f
        self._flat = sc.flat_rgb().astype(np.float32)
        self._inst = np.r_[sc.face_instance, 0].astype(np.int32)  # one extra row: misses (INVALID_ID, clipped)
        self._n_faces = len(f)
        self._any_instance = bool(self._inst.any())
        special = self._src != FLAT
        self._any_special = bool(special.any())
        cls = np.r_[sc.face_class, classes.SKY].astype(np.uint8)
        special_x = np.r_[special, False]

        def table(shade: np.ndarray) -> np.ndarray:
            # One extra row: the index open3d's INVALID_ID is clipped to (a miss); the sky overwrites it.
            return _pack(_u8(np.r_[self._flat * shade[:, None], [[0.0, 0.0, 0.0]]]), cls, special_x)

        self._packed_front = table(self._shade_front)
        self._packed_back = None if sc.faces_outward else table(self._shade_back)

    def _ground_setup(self) -> None:
        g = self.scene.ground
        self._ground = g
        if g is None:
            return
        k = g.texels_per_cell
        shade = self.light.ambient + self.light.diffuse * max(0.0, float(self.light.sun()[2]))  # normal +z
        if shade not in g.cache:
            rgb = _u8(g.rgb.reshape(-1, 3).astype(np.float32) * np.float32(shade))
            cls = np.repeat(np.repeat(g.class_id, k, axis=0), k, axis=1).ravel()
            g.cache.clear()  # one light at a time: keep memory to one copy
            g.cache[shade] = _pack(rgb, cls)
        self._ground_packed = g.cache[shade]
        self._ground_shape = g.rgb.shape[:2]

    # -- rays --------------------------------------------------------------------------------------------
    def _origin(self, x_m: float, y_m: float) -> np.ndarray:
        return np.array([x_m, y_m, self.scene.floor_z_m + self.camera.mount_height_m], dtype=np.float64)

    def _ray_buffer(self, s: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(rays [N, 6] float32 with the origin's z and the directions' z filled in, complex64 views of its
        (ox, oy) and (dx, dy) pairs, the camera directions' (x, y) as complex64): a yaw turns (dx, dy) by one
        complex product, written in place, instead of six strided column writes."""
        if s not in self._bufs:
            d, dt = self._camera_dirs(s)
            n = len(d)
            buf = np.empty((n, 6), dtype=np.float32)
            buf[:, 2] = np.float32(self.scene.floor_z_m + self.camera.mount_height_m)
            buf[:, 5] = d[:, 2]
            xy = np.ndarray((n,), dtype=np.complex64, buffer=buf, offset=0, strides=(24,))
            dxy = np.ndarray((n,), dtype=np.complex64, buffer=buf, offset=12, strides=(24,))
            self._bufs[s] = (buf, xy, dxy, (dt[0] + 1j * dt[1]).astype(np.complex64))
        return self._bufs[s]

    def _rays_flat(self, x_m: float, y_m: float, yaw_rad: float, s: int) -> np.ndarray:
        """[N, 6] rays of a pose, in this renderer's reused buffer for `s` (valid until its next call)."""
        buf, xy, dxy, z = self._ray_buffer(s)
        xy[...] = np.complex64(complex(np.float32(x_m), np.float32(y_m)))
        np.multiply(z, np.complex64(complex(math.cos(yaw_rad), math.sin(yaw_rad))), out=dxy)
        return buf

    def rays(self, x_m: float, y_m: float, yaw_rad: float, supersample: int | None = None) -> np.ndarray:
        """[H*s, W*s, 6] float32 rays (origin, direction) of the camera at pose (x, y, yaw) in the map frame;
        s = `supersample` (default the camera's). A new array, the very rays `render` casts."""
        s = self.camera.supersample if supersample is None else int(supersample)
        return self._rays_flat(x_m, y_m, yaw_rad, s).reshape(self.camera.height * s, self.camera.width * s, 6).copy()

    def cast(self, rays: np.ndarray) -> dict[str, np.ndarray]:
        """The raw cast of [..., 6] rays (`Raycaster.cast`): t_hit, primitive_ids, primitive_uvs, primitive_normals."""
        return self._caster.cast(rays)

    # -- shading -----------------------------------------------------------------------------------------
    def _ground_coords(self, s: int, yaw_rad: float, origin: np.ndarray, depth: np.ndarray) -> np.ndarray:
        """[N] int32 flat index into the ground raster of each ray's hit point (clipped into the raster;
        meaningful where the hit is a raster face). The hit p = o + t R d is affine in t d: its texel column
        lx / texel and row ht - ly / texel are (a . d) t + b with per-pose a, b."""
        g = self._ground
        ht, wt = self._ground_shape
        dx, dy, _ = self._camera_dirs(s)[1]
        c, sn = math.cos(g.origin_yaw_rad - yaw_rad), math.sin(g.origin_yaw_rad - yaw_rad)
        inv = 1.0 / g.texel_m
        rel = origin[:2] - np.array(g.origin_xy_m)
        cm, sm = math.cos(g.origin_yaw_rad), math.sin(g.origin_yaw_rad)
        col = dx * np.float32(c * inv) + dy * np.float32(sn * inv)  # camera (dx, dy) turned into the map's axes
        col *= depth
        col += np.float32((cm * rel[0] + sm * rel[1]) * inv)
        row = dx * np.float32(-sn * inv) + dy * np.float32(c * inv)
        row *= -depth
        row += np.float32(ht + (sm * rel[0] - cm * rel[1]) * inv)  # texel row r holds ht - ly / texel in [r, r + 1)
        idx = row.astype(np.int32)
        idx *= np.int32(wt)
        idx += col.astype(np.int32)
        return np.clip(idx, 0, ht * wt - 1, out=idx)

    def _shade(self, s: int, x_m: float, y_m: float, yaw_rad: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Cast the view's rays and shade them: (packed colour + class [N] uint32, depth [N] float32 with 0
        for misses, primitive ids [N] uint32)."""
        rays = self._rays_flat(x_m, y_m, yaw_rad, s)
        hit = self._caster.cast(rays)
        prim = hit["primitive_ids"]
        miss = prim == INVALID_ID
        depth = np.where(miss, np.float32(0.0), hit["t_hit"])
        packed = np.take(self._packed_front, prim, mode="clip")
        back = None
        if self._packed_back is not None:  # faces seen from behind: their other side is lit
            back = np.einsum("ij,ij->i", hit["primitive_normals"], rays[:, 3:]) > 0
            np.copyto(packed, np.take(self._packed_back, prim, mode="clip"), where=back)
        if self._ground is not None:  # raster faces: colour and class from the ground raster
            f0, f1 = self._ground.faces
            on = (prim < f1) if f0 == 0 else ((prim >= f0) & (prim < f1))
            idx = self._ground_coords(s, yaw_rad, self._origin(x_m, y_m), depth)
            np.copyto(packed, np.take(self._ground_packed, idx), where=on)
        if self._any_special:
            self._shade_special(packed, prim, hit, back)
        np.copyto(packed, self._sky_packed(s), where=miss)
        return packed, depth, prim

    def _shade_special(self, packed: np.ndarray, prim: np.ndarray, hit: dict[str, np.ndarray], back: np.ndarray | None) -> None:
        """Pixels on vertex-coloured or textured faces: colour per pixel, shaded, repacked."""
        idx = np.flatnonzero(packed.view(np.uint8).reshape(-1, 4)[:, 3] >= 0x80)
        if not len(idx):
            return
        f = prim[idx].astype(np.int64)
        src = self._src[f]
        col = self._flat[f]  # [n, 3] float32 unshaded
        uvb = hit["primitive_uvs"][idx]
        sc = self.scene
        for kind in (VERTEX, TEXTURE):
            m = np.flatnonzero(src == kind)
            if not len(m):
                continue
            tri = self._faces[f[m]]
            b1, b2 = uvb[m, 0:1], uvb[m, 1:2]
            b0 = 1.0 - b1 - b2
            if kind == VERTEX:
                vc = sc.vertex_rgb
                col[m] = b0 * vc[tri[:, 0]] + b1 * vc[tri[:, 1]] + b2 * vc[tri[:, 2]]
            else:
                uv = b0 * sc.uv[tri[:, 0]] + b1 * sc.uv[tri[:, 1]] + b2 * sc.uv[tri[:, 2]]
                th, tw = sc.texture.shape[:2]
                u = uv[:, 0] - np.floor(uv[:, 0])  # repeat
                v = uv[:, 1] - np.floor(uv[:, 1])
                tc = np.minimum((u * tw).astype(np.int64), tw - 1)
                tr = np.minimum(((1.0 - v) * th).astype(np.int64), th - 1)  # v = 0 at the bottom row
                col[m] = sc.texture[tr, tc]
        shade = self._shade_front[f]
        if back is not None:
            shade = np.where(back[idx], self._shade_back[f], shade)
        packed[idx] = _pack(_u8(col * shade[:, None]), self._cls[f])

    # -- views -------------------------------------------------------------------------------------------
    def render(self, x_m: float, y_m: float, yaw_rad: float) -> View:
        """The view from pose (x, y, yaw) (map frame, metres and radians CCW from +x)."""
        s = self.camera.supersample
        h, w = self.camera.height, self.camera.width
        packed, depth, prim = self._shade(s, x_m, y_m, yaw_rad)
        px = packed.view(np.uint8).reshape(h * s, w * s, 4)
        if s == 1:
            rgb = _rgb_of(packed, h, w)
            centre_packed, centre_depth, centre_prim = packed, depth, prim
        else:
            acc = px[..., :3].reshape(h, s, w, s, 3).sum(axis=(1, 3), dtype=np.uint32)
            rgb = ((acc + (s * s) // 2) // (s * s)).astype(np.uint8)
            if s % 2:  # the sub-grid's centre ray is the pixel-centre ray
                c = s // 2
                centre_packed = packed.reshape(h * s, w * s)[c::s, c::s].ravel()
                centre_depth = depth.reshape(h * s, w * s)[c::s, c::s].ravel()
                centre_prim = prim.reshape(h * s, w * s)[c::s, c::s].ravel()
            else:
                centre_packed, centre_depth, centre_prim = self._shade(1, x_m, y_m, yaw_rad)
        cls = (centre_packed.view(np.uint8).reshape(-1, 4)[:, 3] & 0x7F).reshape(h, w)
        if self._any_instance:
            inst = np.take(self._inst, centre_prim, mode="clip").reshape(h, w)
        else:  # no object in the scene: skip the gather
            inst = np.zeros((h, w), dtype=np.int32)
        return View(rgb=rgb, depth_m=np.ascontiguousarray(centre_depth.reshape(h, w)), class_id=cls, instance=inst)
