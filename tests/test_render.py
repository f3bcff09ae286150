"""The CPU ray-casting renderer (socnav_data.sim.render): projection, depth, classes, determinism.

Every expected value comes from the pinhole model written out here (h * f / (v - cy), u = cx - fx * y / x,
the inverse projection of a ground line), from colours and normals set in the test, or from a second
independent render; the scenes are built here (numpy arrays, a map drawn at test time, the synthetic city).
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from socnav_data.errors import ConfigError, MapError
from socnav_data.io.images import encode_jpeg
from socnav_data.io.meshes import INVALID_ID
from socnav_data.sim import classes
from socnav_data.sim.maps import load_map
from socnav_data.sim.render import CAMERA_PRESETS, CameraSpec, LightSpec, Renderer
from socnav_data.sim.scene import Person, Scene, SceneSpec, add_people, scene_from_map
from socnav_data.sim.synthetic import write_city

H_CAM = 1.5


# -- scenes built from quads --------------------------------------------------------------------------------
def quads_scene(quads: list[np.ndarray], rgb: list[tuple[int, int, int]], cls: list[int], inst: list[int], **kw) -> Scene:
    """A scene of quads ([4, 3] corners, counter-clockwise seen from outside), two faces each."""
    q = np.asarray(quads, dtype=np.float64).reshape(-1, 4, 3)
    n = len(q)
    base = np.arange(n)[:, None] * 4
    faces = np.concatenate([base + [0, 1, 2], base + [0, 2, 3]], axis=1).reshape(-1, 3)
    rep = lambda a, dt: np.repeat(np.asarray(a, dtype=dt), 2, axis=0)  # noqa: E731
    return Scene(scene_id="t", vertices=q.reshape(-1, 3).astype(np.float32), faces=faces.astype(np.uint32),
                 face_class=rep(cls, np.uint8), face_instance=rep(inst, np.int32), face_rgb=rep(rgb, np.uint8), **kw)


def ground_quad(half_m: float = 2000.0) -> np.ndarray:
    return np.array([[-half_m, -half_m, 0], [half_m, -half_m, 0], [half_m, half_m, 0], [-half_m, half_m, 0]], float)


def box_quads(x0, y0, x1, y1, z0, z1) -> list[np.ndarray]:
    """Top and four sides of a box, outward."""
    return [np.array(q, float) for q in (
        [[x0, y0, z1], [x1, y0, z1], [x1, y1, z1], [x0, y1, z1]],
        [[x1, y0, z0], [x1, y1, z0], [x1, y1, z1], [x1, y0, z1]],
        [[x0, y1, z0], [x0, y0, z0], [x0, y0, z1], [x0, y1, z1]],
        [[x1, y1, z0], [x0, y1, z0], [x0, y1, z1], [x1, y1, z1]],
        [[x0, y0, z0], [x1, y0, z0], [x1, y0, z1], [x0, y0, z1]])]


FLOOR = classes.BY_NAME["floor"].id
OBST = classes.BY_NAME["obstacle"].id


def flat_ground() -> Scene:
    return quads_scene([ground_quad()], [(120, 120, 120)], [FLOOR], [0], faces_outward=True)


def shade(normal, light: LightSpec | None = None) -> float:
    """Lambert with the default sun: ambient + diffuse * max(0, n . sun)."""
    light = light or LightSpec()
    return light.ambient + light.diffuse * max(0.0, float(np.dot(normal, light.sun())))


# -- 1. flat ground: depth h f / (v - cy), horizon at cy ----------------------------------------------------
@pytest.mark.parametrize("cy", [48.0, 40.3])
def test_flat_ground_depth_follows_pinhole_and_horizon_is_at_cy(cy):
    cam = CameraSpec(width=128, height=97, fx=100.0, fy=90.0, cy=cy, mount_height_m=H_CAM)
    fx, fy, cx, cy_ = cam.intrinsics()
    view = Renderer(flat_ground(), cam).render(3.0, -2.0, 0.7)
    v = np.arange(cam.height, dtype=np.float64)
    below = v > cy_
    expected = H_CAM * fy / (v[below] - cy_)
    got = view.depth_m[below]  # [rows, W]: along the optical axis, so the same across a row
    assert np.all(np.abs(got / expected[:, None] - 1) < 0.005), np.abs(got / expected[:, None] - 1).max()
    assert np.all(view.depth_m[~below] == 0.0) and np.all(view.class_id[~below] == classes.SKY)
    assert np.all(view.class_id[below] == FLOOR)
    assert int(np.ceil(cy_ + 1e-9)) == np.flatnonzero(view.depth_m[:, 0] > 0)[0]  # the first ground row


def test_depth_is_along_the_optical_axis_and_equals_the_raw_cast():
    """A wall square to the axis has one depth across the image (not the ray length, which grows off-axis)."""
    wall = np.array([[7.0, 20, -20], [7.0, -20, -20], [7.0, -20, 20], [7.0, 20, 20]])  # faces -x
    sc = quads_scene([wall], [(200, 10, 10)], [OBST], [1])
    cam = CameraSpec(width=64, height=48, hfov_deg=100.0)
    r = Renderer(sc, cam)
    view = r.render(0.0, 0.0, 0.0)
    assert np.allclose(view.depth_m, 7.0, rtol=1e-5)
    raw = r.cast(r.rays(0.0, 0.0, 0.0))
    assert np.array_equal(np.where(raw["primitive_ids"] == INVALID_ID, 0, raw["t_hit"]), view.depth_m)
    rays = r.rays(0.0, 0.0, 0.0)
    corner_ray_len = np.linalg.norm(rays[0, 0, 3:]) * 7.0
    assert corner_ray_len > 7.0 * 1.5  # the Euclidean distance would differ a lot there


# -- 2. a box at a known position: column, side, depth, colour ----------------------------------------------
def test_box_appears_at_the_predicted_column_and_depth_left_is_left():
    red, blue = (220, 30, 30), (30, 30, 220)
    quads = [ground_quad()] + box_quads(9.5, 1.5, 10.5, 2.5, 0, 2) + box_quads(9.5, -2.5, 10.5, -1.5, 0, 2)
    rgb = [(120, 120, 120)] + [red] * 5 + [blue] * 5
    sc = quads_scene(quads, rgb, [FLOOR] + [OBST] * 10, [0] + [7] * 5 + [8] * 5, faces_outward=True)
    cam = CameraSpec(width=320, height=240, hfov_deg=90.0)
    fx, fy, cx, cy = cam.intrinsics()
    view = Renderer(sc, cam).render(0.0, 0.0, 0.0)
    for inst, (y_near, y_far) in ((7, (1.5, 2.5)), (8, (-1.5, -2.5))):
        cols = np.flatnonzero((view.instance == inst).any(axis=0))
        # Front face x = 9.5 spans y_near..y_far; the side face towards the camera (y_near) reaches x = 10.5.
        u_outer = cx - fx * y_far / 9.5
        u_inner = cx - fx * y_near / 10.5
        lo, hi = sorted((u_outer, u_inner))
        assert abs(cols.min() - lo) <= 1.0 and abs(cols.max() - hi) <= 1.0, (inst, cols.min(), cols.max(), lo, hi)
        u_mid = round(cx - fx * (0.5 * (y_near + y_far)) / 9.5)
        v_mid = round(cy)
        assert view.instance[v_mid, u_mid] == inst
        assert abs(view.depth_m[v_mid, u_mid] / 9.5 - 1) < 0.005
        assert view.class_id[v_mid, u_mid] == OBST
    assert (view.instance == 7)[:, : int(cx)].sum() > 0 and (view.instance == 7)[:, int(cx) + 1 :].sum() == 0  # +y: left
    assert (view.instance == 8)[:, : int(cx) + 1].sum() == 0  # -y: right
    s = shade([-1.0, 0.0, 0.0])  # the front faces face -x
    u_mid = round(cx - fx * 2.0 / 9.5)
    assert tuple(view.rgb[round(cy), u_mid]) == tuple(round(c * s) for c in red)


def test_yaw_turns_the_view_counter_clockwise():
    """Facing +y (yaw 90 deg), a box at -x is on the left."""
    quads = [ground_quad()] + box_quads(-2.5, 9.5, -1.5, 10.5, 0, 2)
    sc = quads_scene(quads, [(120, 120, 120)] + [(200, 0, 0)] * 5, [FLOOR] + [OBST] * 5, [0] + [3] * 5)
    cam = CameraSpec(width=200, height=100)
    fx, _, cx, cy = cam.intrinsics()
    view = Renderer(sc, cam).render(0.0, 0.0, math.pi / 2)
    cols = np.flatnonzero((view.instance == 3).any(axis=0))
    assert cols.max() < cx
    assert abs(view.depth_m[round(cy), round(cx - fx * 2.0 / 9.5)] - 9.5) < 0.05


# -- 3. a straight sidewalk edge projects to the pinhole-predicted line --------------------------------------
def write_semantic(folder: Path, labels: np.ndarray, classes_yaml: str, resolution_m: float, name: str = "sem") -> Path:
    """A semantic label image (binary PGM of class ids) and its legend."""
    folder.mkdir(parents=True, exist_ok=True)
    h, w = labels.shape
    (folder / f"{name}.pgm").write_bytes(f"P5\n{w} {h}\n255\n".encode() + labels.astype(np.uint8).tobytes())
    legend = folder / f"{name}.yaml"
    legend.write_text(f"image: {name}.pgm\nresolution: {resolution_m}\norigin: [0.0, 0.0, 0.0]\nclasses:\n{classes_yaml}")
    return legend


def test_sidewalk_edge_projects_to_the_pinhole_line(tmp_path):
    res, x_edge = 0.1, 30.0
    labels = np.full((800, 800), 2, np.uint8)
    labels[:, : round(x_edge / res)] = 1  # sidewalk west of x = 30 m, road east of it
    legend = write_semantic(tmp_path, labels, "  - {id: 1, name: sidewalk}\n  - {id: 2, name: road}\n", res)
    sc = scene_from_map(load_map(legend), SceneSpec(texture=False))
    cam = CameraSpec(width=640, height=360, hfov_deg=90.0)
    fx, fy, cx, cy = cam.intrinsics()
    x0, y0, yaw = x_edge - 1.7, 10.0, math.pi / 2 - 0.35  # heading 20 deg east of north: the edge runs into the view
    view = Renderer(sc, cam).render(x0, y0, yaw)
    side, road = classes.BY_NAME["sidewalk"].id, classes.BY_NAME["road"].id
    checked = 0
    for v in range(round(cy) + 6, cam.height):
        fwd = H_CAM * fy / (v - cy)
        left = (x0 + math.cos(yaw) * fwd - x_edge) / math.sin(yaw)  # world x of the ground point = x_edge
        u_star = cx - fx * left / fwd
        if not 0 <= u_star < cam.width - 1 or fwd > 40.0:  # in the image, and the row's ground inside the map
            continue
        row = view.class_id[v]
        assert set(np.unique(row)) <= {side, road}
        change = np.flatnonzero(row[1:] != row[:-1])
        assert len(change) == 1, (v, change)
        assert abs(change[0] + 0.5 - u_star) <= 1.0, (v, change[0] + 0.5, u_star)
        checked += 1
    assert checked > 100


# -- 4. same inputs -> same bytes --------------------------------------------------------------------------
def city_scene(tmp_path: Path, seed: int = 0) -> Scene:
    yml, _ = write_city(tmp_path / f"city{seed}")
    return scene_from_map(load_map(yml), SceneSpec(unknown_as="building", free_as="sidewalk", seed=seed))


def test_same_trajectory_scene_and_seed_give_identical_jpegs_and_depth(tmp_path):
    poses = [(10.0 + 0.6 * i, 6.0, 0.05 * i) for i in range(4)]
    cam = CameraSpec(width=160, height=120)

    def run(folder: Path, seed: int) -> tuple[list[bytes], list[bytes]]:
        r = Renderer(city_scene(folder, seed), cam, threads=2)
        views = [r.render(*p) for p in poses]
        return [encode_jpeg(v.rgb) for v in views], [v.depth_m.tobytes() for v in views]

    jpg_a, dep_a = run(tmp_path / "a", 0)
    jpg_b, dep_b = run(tmp_path / "b", 0)
    assert jpg_a == jpg_b and dep_a == dep_b
    jpg_c, dep_c = run(tmp_path / "c", 5)
    assert jpg_c != jpg_a  # the seed changes the texture (and the building heights)


# -- camera: pitch, supersampling, presets, validation -------------------------------------------------------
def test_pitch_down_moves_the_horizon_up():
    sc = flat_ground()
    for pitch in (0.0, 10.0, -7.0):  # horizons at rows 60, 45.9, 69.8: the first ground row is within 2 km
        cam = CameraSpec(width=96, height=121, fx=80.0, pitch_deg=pitch)
        _, fy, _, cy = cam.intrinsics()
        horizon = cy - fy * math.tan(math.radians(pitch))
        view = Renderer(sc, cam).render(0.0, 0.0, 1.0)
        first_ground = np.flatnonzero(view.depth_m[:, 48] > 0)[0]
        assert first_ground == math.floor(horizon) + 1, (pitch, first_ground, horizon)
        v = first_ground + 10  # depth along the pitched axis: h / (sin p + cos p * (v - cy) / fy) * ... (ray param t)
        d = np.array([1.0, 0.0, -(v - cy) / fy])
        p = math.radians(pitch)
        dz = -math.sin(p) * d[0] + math.cos(p) * d[2]
        assert abs(view.depth_m[v, 48] - H_CAM / -dz) < 1e-3 * H_CAM / -dz


def test_supersample_keeps_depth_class_instance_and_smooths_rgb():
    quads = [ground_quad()] + box_quads(5.0, -0.6, 6.0, 0.4, 0, 1.2)
    sc = quads_scene(quads, [(90, 90, 90)] + [(250, 250, 250)] * 5, [FLOOR] + [OBST] * 5, [0] + [4] * 5)
    base = CameraSpec(width=80, height=60)
    one = Renderer(sc, base).render(0.3, 0.1, 0.2)
    for s in (2, 3):
        many = Renderer(sc, replace(base, supersample=s)).render(0.3, 0.1, 0.2)
        assert np.array_equal(many.depth_m, one.depth_m)
        assert np.array_equal(many.class_id, one.class_id) and np.array_equal(many.instance, one.instance)
        diff = np.abs(many.rgb.astype(int) - one.rgb.astype(int))
        edge = diff.max(axis=2) > 3  # the sky gradient's mean moves by a level or so; edges by much more
        assert 0 < edge.mean() < 0.1  # only edge pixels change: they get mixed colours
        lum = many.rgb[edge].astype(int).sum(axis=1)
        assert ((lum > 90 * 3 * 0.5) & (lum < 250 * 3)).all()


def test_presets_and_camera_validation():
    assert CAMERA_PRESETS["person"].mount_height_m == 1.5 and CAMERA_PRESETS["quadruped"].mount_height_m == 0.5
    fx, fy, cx, cy = CameraSpec(width=224, height=160, hfov_deg=90.0).intrinsics()
    assert fx == fy == pytest.approx(112.0) and (cx, cy) == (111.5, 79.5)
    with pytest.raises(ConfigError, match="hfov_deg"):
        CameraSpec(hfov_deg=180.0)
    with pytest.raises(ConfigError, match="pitch_deg"):
        CameraSpec(pitch_deg=95.0)
    with pytest.raises(ConfigError, match="mount_height_m"):
        CameraSpec(mount_height_m=0.0)


def test_mount_height_changes_the_ground_depth():
    cam = CameraSpec(width=40, height=41, fx=50.0)
    for h in (0.5, 1.5):
        view = Renderer(flat_ground(), replace(cam, mount_height_m=h)).render(0, 0, 0)
        assert view.depth_m[30, 20] == pytest.approx(h * 50.0 / (30 - 20), rel=1e-5)


def test_camera_inside_geometry_sees_mostly_near_surfaces():
    quads = [ground_quad()] + box_quads(-0.1, -0.1, 0.1, 0.1, 0.0, 3.0)  # a thin pillar around the camera
    sc = quads_scene(quads, [(90, 90, 90)] + [(200, 200, 200)] * 5, [FLOOR] + [OBST] * 5, [0] + [2] * 5)
    inside = Renderer(sc, CameraSpec(width=64, height=48)).render(0.0, 0.0, 0.3)
    outside = Renderer(sc, CameraSpec(width=64, height=48)).render(3.0, 0.0, 0.3)
    assert inside.fraction_nearer(0.2) > 0.9 and outside.fraction_nearer(0.2) == 0.0


# -- colour sources -----------------------------------------------------------------------------------------
def test_vertex_colours_interpolate_at_the_barycentric_coordinates():
    """One triangle facing the camera, red/green/blue corners: each corner's pixels take its colour."""
    tri = np.array([[6.0, 2.0, -1.0], [6.0, -2.0, -1.0], [6.0, 0.0, 3.0]], np.float32)  # faces -x
    cols = np.array([[255, 0, 0], [0, 255, 0], [0, 0, 255]], np.uint8)
    sc = Scene("tri", tri, np.array([[0, 1, 2]], np.uint32), np.array([classes.MESH], np.uint8), np.zeros(1, np.int32),
               vertex_rgb=cols)
    cam = CameraSpec(width=200, height=200, hfov_deg=90.0, mount_height_m=1.0)
    fx, fy, cx, cy = cam.intrinsics()
    view = Renderer(sc, cam, LightSpec(ambient=1.0, diffuse=0.0)).render(0, 0, 0)

    def px(y, z):  # the pixel of a point on the plane x = 6 (camera at z = 1)
        return round(cy - fy * (z - 1.0) / 6.0), round(cx - fx * y / 6.0)

    for corner, (y, z) in enumerate([(1.6, -0.7), (-1.6, -0.7), (0.0, 2.6)]):  # just inside each corner
        r, c = px(y, z)
        got = view.rgb[r, c].astype(int)
        assert int(np.argmax(got)) == corner and got.max() > 180, (corner, got)


def test_texture_lookup_orientation_and_two_sided_shading():
    """A textured quad: its image's top-left quadrant shows top-left; seen from behind, the lit side is the back."""
    tex = np.zeros((64, 64, 3), np.uint8)
    tex[:32, :32], tex[:32, 32:], tex[32:, :32], tex[32:, 32:] = (255, 0, 0), (0, 255, 0), (0, 0, 255), (255, 255, 0)
    # Seen from the origin looking +x, left is +y: corners bottom-left (y=+2), bottom-right (y=-2), top-right, top-left.
    quad = np.array([[8.0, 2, -1], [8.0, -2, -1], [8.0, -2, 3], [8.0, 2, 3]], np.float32)
    uv = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], np.float32)
    sc = Scene("tex", quad, np.array([[0, 1, 2], [0, 2, 3]], np.uint32), np.full(2, classes.MESH, np.uint8),
               np.zeros(2, np.int32), uv=uv, texture=tex)
    cam = CameraSpec(width=120, height=120, hfov_deg=60.0, mount_height_m=1.0)
    light = LightSpec(sun_azimuth_deg=180.0, sun_elevation_deg=0.0, ambient=0.5, diffuse=0.5)  # sun towards -x
    fx, fy, cx, cy = cam.intrinsics()
    view = Renderer(sc, cam, light).render(0, 0, 0)
    r_top, r_bot = round(cy - fy * 1.0 / 8.0), round(cy + fy * 1.0 / 8.0)
    c_left, c_right = round(cx - fx * 1.0 / 8.0), round(cx + fx * 1.0 / 8.0)
    # The quad's normal by winding is +x (away from the camera): the camera sees its back, normal -x, sunlit.
    assert tuple(view.rgb[r_top, c_left]) == (255, 0, 0)
    assert tuple(view.rgb[r_top, c_right]) == (0, 255, 0)
    assert tuple(view.rgb[r_bot, c_left]) == (0, 0, 255)
    assert tuple(view.rgb[r_bot, c_right]) == (255, 255, 0)
    behind = Renderer(sc, cam, light).render(16.0, 0.0, math.pi)  # the other side: away from the sun, ambient only
    assert tuple(behind.rgb[round(cy), round(cx) + 5]) in {(128, 0, 0), (0, 128, 0), (0, 0, 128), (128, 128, 0)}


def test_sky_gradient_runs_from_horizon_to_top():
    sc = flat_ground()
    cam = CameraSpec(width=32, height=101, fx=20.0)  # a tall view: rays up to ~68 deg elevation
    view = Renderer(replace(sc, sky_top_rgb=(0, 0, 255), sky_horizon_rgb=(255, 255, 255)), cam).render(0, 0, 0)
    top, near_horizon = view.rgb[0, 16].astype(int), view.rgb[49, 16].astype(int)
    assert near_horizon[0] > 240 and top[0] < 100 and top[2] == 255


# -- people -------------------------------------------------------------------------------------------------
def test_add_people_visible_with_class_person_and_instance():
    sc = flat_ground()
    people = [Person(6.0, 0.0, instance=3), Person(8.0, 3.0, instance=11, shirt_rgb=(0, 200, 0))]
    cam = CameraSpec(width=160, height=120)
    fx, fy, cx, cy = cam.intrinsics()
    view = Renderer(add_people(sc, people), cam).render(0, 0, 0)
    for p in people:
        mask = view.instance == p.instance
        assert mask.sum() > 50
        assert np.all(view.class_id[mask] == classes.PERSON)
        cols = np.flatnonzero(mask.any(axis=0))
        u = cx - fx * p.y_m / p.x_m
        assert cols.min() - 1 <= u <= cols.max() + 1
        rows = np.flatnonzero(mask.any(axis=1))
        head_row = cy - fy * (p.height_m - H_CAM) / (p.x_m - p.radius_m)
        assert abs(rows.min() - head_row) <= 2.0
    v_torso = round(cy - fy * (0.65 * 1.7 - H_CAM) / 5.75)  # the torso's front (a 12-gon with a vertex facing -x)
    assert view.instance[v_torso, round(cx)] == 3
    assert view.depth_m[v_torso, round(cx)] == pytest.approx(6.0 - 0.25, abs=0.02)


# -- semantic map classes and colours -----------------------------------------------------------------------
def test_semantic_classes_render_with_their_ids_and_palette_colours(tmp_path):
    res = 0.1
    labels = np.full((200, 200), 1, np.uint8)  # sidewalk
    labels[:, 100:] = 2  # road east
    labels[100:, 100:] = 3  # lawn south-east (3 cm box: its top takes the raster colour)
    labels[100:, :100] = 4  # a class outside the table, drawn by its legend render entry
    legend = write_semantic(tmp_path, labels, "  - {id: 1, name: sidewalk}\n  - {id: 2, name: road}\n"
                            "  - {id: 3, name: lawn}\n  - {id: 4, name: courtyard, traversable: true, "
                            "render: {rgb: [200, 40, 40], height_m: 0.0}}\n", res)
    sc = scene_from_map(load_map(legend), SceneSpec(texture=False))
    cam = CameraSpec(width=101, height=101, hfov_deg=60.0, pitch_deg=89.0, mount_height_m=5.0)  # almost straight down
    r = Renderer(sc, cam)
    s = shade([0.0, 0.0, 1.0])
    expect = {(5.0, 15.0): ("sidewalk", classes.BY_NAME["sidewalk"].rgb), (15.0, 15.0): ("road", classes.BY_NAME["road"].rgb),
              (15.0, 5.0): ("lawn", classes.BY_NAME["lawn"].rgb), (5.0, 5.0): ("floor", (200, 40, 40))}
    for (x, y), (name, rgb) in expect.items():
        view = r.render(x, y, 0.0)
        assert view.class_id[50, 50] == classes.BY_NAME[name].id, (x, y, name)
        assert tuple(view.rgb[50, 50]) == tuple(round(c * s) for c in rgb), (name, view.rgb[50, 50])


def test_unknown_legend_class_without_render_entry_is_a_map_error(tmp_path):
    legend = write_semantic(tmp_path, np.ones((10, 10), np.uint8), "  - {id: 1, name: courtyard, traversable: true}\n", 0.5)
    with pytest.raises(MapError, match=r"courtyard.*render: \{rgb"):
        scene_from_map(load_map(legend))
