"""Render scenes (socnav_data.sim.scene): maps extruded, crosswalk stripes, legend render entries, mesh files
(round trips through trimesh's own writers, sidecar transforms, bad meshes), people, mesh -> occupancy.

Inputs are drawn here (label images, legends, meshes exported by trimesh, the synthetic city); expected
values come from the geometry set in the test (heights, positions, the pinhole model), never from the code
under test.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from socnav_data.errors import ConfigError, MapError, SceneError
from socnav_data.io.meshes import export_mesh
from socnav_data.sim import classes
from socnav_data.sim.maps import load_map, load_semantic
from socnav_data.sim.render import CameraSpec, LightSpec, Renderer
from socnav_data.sim.scene import (
    FLAG_MISSING_TEXTURE,
    FLAG_NO_FLOOR,
    Person,
    Scene,
    SceneSpec,
    add_people,
    load_mesh_scene,
    load_scene,
    occupancy_from_scene,
    scene_from_map,
)
from socnav_data.sim.synthetic import write_city
from tests.test_render import box_quads, quads_scene, write_semantic

BUILDING = classes.BY_NAME["building"].id
SIDEWALK = classes.BY_NAME["sidewalk"].id
CROSSWALK = classes.BY_NAME["crosswalk"].id


# -- maps -----------------------------------------------------------------------------------------------
def test_building_top_visible_at_its_height(tmp_path):
    """A 12 m building 20 m ahead: its roof edge at row cy - fy (12 - 1.5) / 20, ground line at cy + fy 1.5 / 20."""
    res = 0.25
    labels = np.ones((400, 400), np.uint8)  # 100 m x 100 m of sidewalk
    labels[100:300, 200:300] = 2  # building: x 50..75 m, y 25..75 m (rows count from the top)
    legend = write_semantic(tmp_path, labels, "  - {id: 1, name: sidewalk}\n  - {id: 2, name: building}\n", res)
    sc = scene_from_map(load_map(legend), SceneSpec(building_height_m=(12.0, 12.0)))
    assert sc.source["buildings"] == 1
    cam = CameraSpec(width=200, height=300, hfov_deg=90.0)
    fx, fy, cx, cy = cam.intrinsics()
    view = Renderer(sc, cam).render(30.0, 50.0, 0.0)  # 20 m west of the wall, facing east
    col = view.class_id[:, round(cx)]
    rows = np.flatnonzero(col == BUILDING)
    roof, foot = cy - fy * (12.0 - 1.5) / 20.0, cy + fy * 1.5 / 20.0
    assert abs(rows.min() - roof) <= 1.0 and abs(rows.max() - foot) <= 1.0, (rows.min(), roof, rows.max(), foot)
    assert np.all(col[: int(roof) - 1] == classes.SKY) and np.all(col[int(foot) + 2 :] == SIDEWALK)
    assert np.all(view.instance[rows, round(cx)] == 1)  # the region's number
    assert view.depth_m[round(cy), round(cx)] == pytest.approx(20.0, rel=1e-4)


def test_building_heights_seeded_per_region_within_range(tmp_path):
    labels = np.ones((100, 100), np.uint8)
    for k in range(4):  # four separate blocks
        labels[10 + 20 * k : 20 + 20 * k, 10:30] = 2
    labels[10:20, 30:31] = 2  # touching the first block: same region
    legend = write_semantic(tmp_path, labels, "  - {id: 1, name: sidewalk}\n  - {id: 2, name: building}\n", 0.5)
    m = load_map(legend)

    def heights(seed: int) -> dict[int, float]:
        sc = scene_from_map(m, SceneSpec(building_height_m=(6.0, 30.0), seed=seed))
        top = sc.vertices[sc.faces].max(axis=1)[:, 2]
        return {int(i): float(top[sc.face_instance == i].max()) for i in np.unique(sc.face_instance) if i > 0}

    h0 = heights(0)
    assert sorted(h0) == [1, 2, 3, 4] and all(6.0 <= h <= 30.0 for h in h0.values())
    assert len(set(h0.values())) == 4
    assert heights(0) == h0 and heights(1) != h0


def test_city_triangle_count_stays_bounded_by_merging(tmp_path):
    """The default synthetic city (880 x 672 cells): per-cell boxes would be ~4 million triangles."""
    yml, _ = write_city(tmp_path)
    m = load_map(yml)
    blocked = int((~m.traversable).sum())
    assert m.shape == (672, 880) and blocked > 300_000
    for spec in (SceneSpec(), SceneSpec(unknown_as="building", free_as="sidewalk")):
        sc = scene_from_map(m, spec)
        assert 1_000 < len(sc.faces) < 100_000, len(sc.faces)
        assert sc.source["tops"] < 100 and sc.source["walls"] < 200  # merged rectangles and wall runs
        top = sc.vertices[sc.faces].max(axis=1)[:, 2]
        assert top.max() <= (2.5 if spec.unknown_as == "unknown" else 30.0) + 1e-5
    assert sc.source["buildings"] >= 12  # 12 blocks (and the map's border ring)


def test_only_boundary_walls_between_heights(tmp_path):
    """Two adjacent boxes of 1 m and 3 m: walls from 0 to 1 outside, from 1 to 3 between them, none inside."""
    labels = np.ones((20, 20), np.uint8)
    labels[5:15, 5:10] = 2  # obstacle, 1.0 m
    labels[5:15, 10:15] = 3  # a 3 m class by its legend render entry
    legend = write_semantic(tmp_path, labels, "  - {id: 1, name: sidewalk}\n  - {id: 2, name: obstacle}\n"
                            "  - {id: 3, name: kiosk, traversable: false, render: {rgb: [10, 20, 30], height_m: 3.0}}\n", 1.0)
    sc = scene_from_map(load_map(legend), SceneSpec(texture=False))
    tri = sc.vertices[sc.faces].astype(np.float64)
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    vertical = np.abs(n[:, 2]) < 1e-9
    x_wall = vertical & (np.abs(n[:, 0]) > 0) & np.all(np.abs(tri[:, :, 0] - 10.0) < 1e-6, axis=1)  # the shared edge x = 10
    assert x_wall.any()
    z = tri[x_wall][:, :, 2]
    assert z.min() == pytest.approx(1.0) and z.max() == pytest.approx(3.0)  # only the step between them
    assert np.all(n[x_wall, 0] < 0)  # faces the lower box (-x)
    assert np.all(sc.face_rgb[x_wall] == (10, 20, 30))  # the legend colour, untextured


def test_crosswalk_stripes_along_the_walking_direction_class_stays_crosswalk(tmp_path):
    """A road running north-south (x 10..20 m) crossed by a crosswalk (y 20..24 m): the walking direction is
    east-west, its long axis, so bars run east-west and repeat every 1 m going north."""
    res = 0.1
    labels = np.ones((400, 300), np.uint8)  # sidewalk, 30 m x 40 m
    labels[:, 100:200] = 2  # road
    labels[400 - 240 : 400 - 200, 100:200] = 3  # crosswalk rows for y 20..24 m
    legend = write_semantic(tmp_path, labels, "  - {id: 1, name: sidewalk}\n  - {id: 2, name: road}\n"
                            "  - {id: 3, name: crosswalk}\n", res)
    sc = scene_from_map(load_map(legend), SceneSpec(texture=False))
    g = sc.ground
    stripe, asphalt = np.array(classes.CROSSWALK_STRIPE_RGB), np.array(classes.BY_NAME["crosswalk"].rgb)
    # Along x (east-west) at fixed y: one colour all the way across.
    for y in (20.3, 21.1, 22.6):
        xs = np.linspace(10.2, 19.8, 60)
        rgb = g.rgb_at(np.stack([xs, np.full_like(xs, y)], axis=1)).astype(int)
        assert (np.all(rgb == stripe) or np.all(rgb == asphalt)), y
    # Along y (north): alternating bars, 0.5 m each.
    ys = np.arange(20.05, 24.0, 0.1)
    rgb = g.rgb_at(np.stack([np.full_like(ys, 15.0), ys], axis=1)).astype(int)
    is_bar = np.all(rgb == stripe, axis=1)
    assert np.all(is_bar | np.all(rgb == asphalt, axis=1))
    flips = np.flatnonzero(is_bar[1:] != is_bar[:-1])
    assert len(flips) >= 6 and np.allclose(np.diff(ys[flips]), 0.5, atol=0.11)
    assert np.all(sc.ground_class_at(np.stack([np.full_like(ys, 15.0), ys], axis=1)) == CROSSWALK)
    # Rendered from above: crosswalk pixels hold both the bars and the asphalt, all of class crosswalk.
    cam = CameraSpec(width=120, height=120, hfov_deg=60.0, pitch_deg=89.0, mount_height_m=6.0)
    view = Renderer(sc, cam).render(15.0, 22.0, 0.0)
    cw = view.class_id == CROSSWALK
    assert cw.mean() > 0.3
    lum = view.rgb[cw].astype(int).sum(axis=1)
    bright = lum > 3 * 0.7 * 150
    assert 0.2 < bright.mean() < 0.8


def test_plain_map_classes_follow_spec(tmp_path):
    yml, _ = write_city(tmp_path)
    m = load_map(yml)
    sc = scene_from_map(m, SceneSpec(free_as="sidewalk", unknown_as="wall"))
    free_xy, blocked_xy = np.array([[6.0, 6.0]]), np.array([[30.0, 30.0]])  # a street crossing, inside a block
    assert sc.ground_class_at(free_xy)[0] == SIDEWALK and sc.ground_class_at(blocked_xy)[0] == classes.BY_NAME["wall"].id
    assert sc.ground_class_at(np.array([[-5.0, 3.0]]))[0] == classes.SKY
    with pytest.raises(ConfigError, match="unknown_as"):
        SceneSpec(unknown_as="castle")
    with pytest.raises(ConfigError, match="building_height_m"):
        SceneSpec(building_height_m=(10.0, 5.0))


def test_legend_render_entries_are_kept_and_checked(tmp_path):
    labels = np.ones((4, 4), np.uint8)
    ok = write_semantic(tmp_path / "ok", labels, "  - {id: 1, name: lawn, render: {rgb: [1, 2, 3], height_m: 0.2}}\n", 1.0)
    assert load_semantic(ok).source["classes"]["1"]["render"] == {"rgb": [1, 2, 3], "height_m": 0.2}
    for bad, match in (("{rgb: [1, 2], height_m: 0.2}", r"rgb \[1, 2\]"), ("{rgb: [1, 2, 300]}", "rgb"),
                       ("{height_m: -1}", "height_m"), ("{colour: [1, 2, 3]}", "unknown key 'colour'"), ("[1, 2, 3]", "mapping")):
        legend = write_semantic(tmp_path / "bad", labels, f"  - {{id: 1, name: lawn, render: {bad}}}\n", 1.0)
        with pytest.raises(MapError, match=match):
            load_semantic(legend)


# -- meshes -----------------------------------------------------------------------------------------------
def room_scene(vertex_colours: bool = False) -> Scene:
    """A 6 m x 4 m room: floor, four 2.5 m walls (single sheets facing in), a table (top 0.7-0.75 m) at
    x 2..3, y 1.5..2.1, and a 1.2 m crate at x 4.5..5.0, y 0.5..1.0."""
    floor = np.array([[0, 0, 0], [6, 0, 0], [6, 4, 0], [0, 4, 0]], float)
    walls = [np.array(q, float) for q in (
        [[0, 0, 0], [0, 4, 0], [0, 4, 2.5], [0, 0, 2.5]], [[6, 4, 0], [6, 0, 0], [6, 0, 2.5], [6, 4, 2.5]],
        [[0, 4, 0], [6, 4, 0], [6, 4, 2.5], [0, 4, 2.5]], [[6, 0, 0], [0, 0, 0], [0, 0, 2.5], [6, 0, 2.5]])]
    table = box_quads(2.0, 1.5, 3.0, 2.1, 0.7, 0.75)
    crate = box_quads(4.5, 0.5, 5.0, 1.0, 0.0, 1.2)
    rgb = [(180, 170, 160)] + [(200, 200, 220), (190, 200, 180), (220, 190, 190), (180, 180, 230)] + [(120, 80, 40)] * 5 + \
          [(40, 120, 60)] * 5
    sc = quads_scene([floor] + walls + table + crate, rgb, [classes.MESH] * 15, [0] * 15)
    if vertex_colours:
        rng = np.random.default_rng(0)
        vc = rng.integers(30, 230, (len(sc.vertices), 3)).astype(np.uint8)
        sc = Scene(sc.scene_id, sc.vertices, sc.faces, sc.face_class, sc.face_instance, vertex_rgb=vc)
    return sc


def views(sc: Scene) -> list:
    cam = CameraSpec(width=96, height=72, hfov_deg=100.0, mount_height_m=1.5)
    r = Renderer(sc, cam, LightSpec())
    return [r.render(1.0, 1.0, 0.4), r.render(5.0, 3.0, math.pi + 0.3)]


def test_mesh_round_trip_ply_vertex_colours(tmp_path):
    sc = room_scene(vertex_colours=True)
    path = export_mesh(tmp_path / "room.ply", sc)
    back = load_mesh_scene(path)
    assert back.vertex_rgb is not None and back.source["kind"] == "mesh" and back.floor_z_m == pytest.approx(0.0)
    for a, b in zip(views(sc), views(back), strict=True):
        assert np.array_equal(a.depth_m, b.depth_m)
        assert np.abs(a.rgb.astype(int) - b.rgb.astype(int)).max() <= 1
        assert a.rgb.std() > 20  # really coloured
    floor_faces = back.face_class == classes.MESH_FLOOR
    assert floor_faces.sum() == 2 and back.bounds_xy_m == pytest.approx((0.0, 0.0, 6.0, 4.0))


def textured_wall_scene() -> Scene:
    """A floor and a textured wall (a 4-colour checker): uv + texture on every face."""
    tex = np.zeros((32, 32, 3), np.uint8)
    tex[:16, :16], tex[:16, 16:], tex[16:, :16], tex[16:, 16:] = (250, 30, 30), (30, 250, 30), (30, 30, 250), (250, 250, 30)
    quads = np.array([[[0, -3, 0], [8, -3, 0], [8, 3, 0], [0, 3, 0]],  # floor
                      [[8, 3, 0], [8, -3, 0], [8, -3, 3], [8, 3, 3]]], np.float64)  # wall facing -x
    uv = np.array([[0, 0], [0.5, 0], [0.5, 0.5], [0, 0.5], [0, 0], [1, 0], [1, 1], [0, 1]], np.float32)
    faces = np.array([[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7]], np.uint32)
    return Scene("wall", quads.reshape(-1, 3).astype(np.float32), faces, np.full(4, classes.MESH, np.uint8),
                 np.zeros(4, np.int32), uv=uv, texture=tex)


@pytest.mark.parametrize("suffix", [".glb", ".obj"])
def test_mesh_round_trip_textured(tmp_path, suffix):
    sc = textured_wall_scene()
    back = load_mesh_scene(export_mesh(tmp_path / f"wall{suffix}", sc))
    assert back.texture is not None and back.flags == ()
    cam = CameraSpec(width=80, height=60, hfov_deg=90.0)
    a, b = Renderer(sc, cam).render(1.0, 0.0, 0.0), Renderer(back, cam).render(1.0, 0.0, 0.0)
    assert np.array_equal(a.depth_m, b.depth_m)
    assert (np.abs(a.rgb.astype(int) - b.rgb.astype(int)).max(axis=2) <= 2).mean() > 0.99  # texel edges may move
    assert len({tuple(c) for c in a.rgb[np.isclose(a.depth_m, 7.0)]}) >= 4  # the checker's colours


def test_missing_texture_falls_back_to_flat_colour_with_flag(tmp_path):
    path = export_mesh(tmp_path / "wall.obj", textured_wall_scene())
    pngs = list(tmp_path.glob("*.png"))
    assert pngs
    for p in pngs:
        p.unlink()
    sc = load_mesh_scene(path)
    assert FLAG_MISSING_TEXTURE in sc.flags and sc.texture is None
    view = Renderer(sc, CameraSpec(width=40, height=30)).render(1.0, 0.0, 0.0)
    on_wall = np.isclose(view.depth_m, 7.0)
    assert len({tuple(c) for c in view.rgb[on_wall]}) == 1  # one flat colour


def test_mesh_with_no_faces_is_an_error(tmp_path):
    ply = tmp_path / "points.ply"
    ply.write_text("ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
                   "element face 0\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n0 1 0\n")
    with pytest.raises(SceneError, match="no faces"):
        load_mesh_scene(ply)
    with pytest.raises(SceneError, match="missing"):
        load_mesh_scene(tmp_path / "absent.ply")


@pytest.mark.parametrize("matrix, match", [
    ("[[2, 0, 0, 0], [0, 2, 0, 0], [0, 0, 2, 0], [0, 0, 0, 1]]", "scale or shear"),
    ("[[1, 0, 0, 0], [0, -1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]", "reflection"),
    ("[[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 1, 1]]", "last row"),
    ("[[1, 0, 0], [0, 1, 0], [0, 0, 1]]", "4x4"),
])
def test_non_rigid_sidecar_transform_is_an_error(tmp_path, matrix, match):
    path = export_mesh(tmp_path / "room.ply", room_scene())
    (tmp_path / "room.yaml").write_text(f"map_to_mesh: {matrix}\n")
    with pytest.raises(SceneError, match=match):
        load_mesh_scene(path)


def test_sidecar_transform_and_up_axis_put_the_mesh_in_the_map_frame(tmp_path):
    sc = room_scene()
    # The mesh file is y-up (as glTF files are) and its frame is the map's turned 90 deg and moved.
    z_to_y = np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]])  # inverse of the y-up -> z-up turn
    yaw = math.pi / 2
    t = np.eye(4)
    t[:3, :3] = [[math.cos(yaw), -math.sin(yaw), 0], [math.sin(yaw), math.cos(yaw), 0], [0, 0, 1]]
    t[:3, 3] = [10.0, -4.0, 0.0]
    mesh_v = (sc.vertices.astype(np.float64) @ t[:3, :3].T + t[:3, 3]) @ z_to_y.T
    moved = Scene(sc.scene_id, mesh_v.astype(np.float32), sc.faces, sc.face_class, sc.face_instance, face_rgb=sc.face_rgb)
    path = export_mesh(tmp_path / "room.ply", moved)
    (tmp_path / "room.yaml").write_text(f"map_to_mesh: {t.tolist()}\nup_axis: y\n")
    back = load_mesh_scene(path)
    assert np.allclose(back.vertices, sc.vertices, atol=1e-5)
    assert back.bounds_xy_m == pytest.approx((0.0, 0.0, 6.0, 4.0), abs=1e-5)
    with pytest.raises(SceneError, match="up_axis"):
        (tmp_path / "room.yaml").write_text("up_axis: w\n")
        load_mesh_scene(path)


def test_occupancy_from_an_exported_room_mesh(tmp_path):
    path = export_mesh(tmp_path / "room.ply", room_scene())
    occ = occupancy_from_scene(load_mesh_scene(path), 0.1)
    assert occ.shape == (40, 60) and occ.origin_xy_m == pytest.approx((0.0, 0.0))

    def free(x: float, y: float) -> bool:
        return bool(occ.traversable_at(np.array([[x, y]]))[0])

    assert free(1.0, 3.0) and free(4.0, 2.5) and free(0.15, 0.15)  # open floor, next to the walls too
    assert not free(2.5, 1.8) and not free(2.05, 1.55)  # under the table (its top is in the band)
    assert not free(4.75, 0.75)  # the crate
    assert not free(0.02, 2.0) and not free(5.98, 2.0) and not free(3.0, 3.98)  # the wall sheets' cells
    # The walls are the only blocked cells along the border; the table and crate footprints are blocked.
    assert (~occ.traversable[:, 0]).all() and (~occ.traversable[0, :]).all()
    assert 0.8 < occ.traversable.mean() < 0.95
    via_load_map = load_map(path)
    assert np.array_equal(via_load_map.traversable, occ.traversable) and via_load_map.source["loader"] == "mesh"
    assert load_scene(path).source["kind"] == "mesh"


def test_ground_class_of_mesh_scenes_is_mesh_floor(tmp_path):
    sc = load_mesh_scene(export_mesh(tmp_path / "room.ply", room_scene()))
    assert np.all(sc.ground_class_at(np.array([[1.0, 1.0], [50.0, 50.0]])) == classes.MESH_FLOOR)


# -- people -----------------------------------------------------------------------------------------------
def test_add_people_appends_person_faces_with_their_instances():
    sc = room_scene(vertex_colours=True)
    out = add_people(sc, [Person(3.0, 3.0, instance=5), Person(1.0, 1.0, instance=9, height_m=1.2)])
    new = slice(len(sc.faces), None)
    assert np.all(out.face_class[new] == classes.PERSON)
    assert set(np.unique(out.face_instance[new])) == {5, 9}
    assert np.array_equal(out.faces[: len(sc.faces)], sc.faces) and out.vertex_rgb.shape == (len(out.vertices), 3)
    top = out.vertices[out.faces[out.face_instance == 9]].max(axis=(0, 1))[2]
    assert top == pytest.approx(1.2, abs=1e-5)
    with pytest.raises(SceneError, match=r"people\[0\].instance"):
        add_people(sc, [Person(0.0, 0.0, instance=0)])


def test_scene_arrays_are_checked():
    sc = room_scene()
    with pytest.raises(SceneError, match="vertices"):
        Scene("x", sc.vertices.astype(np.float64), sc.faces, sc.face_class, sc.face_instance)
    with pytest.raises(SceneError, match="face_class"):
        Scene("x", sc.vertices, sc.faces, sc.face_class[:-1], sc.face_instance)


def test_two_textures_are_packed_into_one_atlas(tmp_path):
    """An OBJ with two materials, each its own texture (written here with OpenCV): both show, each on its quad."""
    import cv2

    for name, bgr in (("a", (30, 30, 230)), ("b", (230, 60, 30))):  # a red, b blue (BGR on disk)
        img = np.zeros((8, 8, 3), np.uint8)
        img[:] = bgr
        img[:4, :4] = (255, 255, 255)  # a white top-left quarter: orientation survives the packing
        cv2.imwrite(str(tmp_path / f"{name}.png"), img)
    (tmp_path / "two.mtl").write_text("newmtl a\nKd 1 1 1\nmap_Kd a.png\nnewmtl b\nKd 1 1 1\nmap_Kd b.png\n")
    verts = "v 8 2 -1\nv 8 0 -1\nv 8 0 3\nv 8 2 3\nv 8 0 -1\nv 8 -2 -1\nv 8 -2 3\nv 8 0 3\n"
    (tmp_path / "two.obj").write_text("mtllib two.mtl\n" + verts + "vt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\n"
                                      "usemtl a\nf 1/1 2/2 3/3\nf 1/1 3/3 4/4\nusemtl b\nf 5/1 6/2 7/3\nf 5/1 7/3 8/4\n")
    assert FLAG_NO_FLOOR in load_mesh_scene(tmp_path / "two.obj").flags
    (tmp_path / "two.yaml").write_text("floor_z_m: 0.0\n")  # no floor in the mesh: say where it is
    sc = load_mesh_scene(tmp_path / "two.obj")
    assert sc.texture is not None and sc.texture.shape[0] == 16 and sc.source["parts"] == 2 and sc.floor_z_m == 0.0
    cam = CameraSpec(width=80, height=80, hfov_deg=60.0, mount_height_m=1.0)
    view = Renderer(sc, cam, LightSpec(ambient=1.0, diffuse=0.0)).render(0.0, 0.0, 0.0)
    fx, fy, cx, cy = cam.intrinsics()
    low = round(cy + fy * 1.5 / 8)  # z = -0.5: the textures' bottom halves
    high = round(cy - fy * 1.5 / 8)  # z = 2.5: their top halves
    left_a, right_a = round(cx - fx * 1.5 / 8), round(cx - fx * 0.5 / 8)  # y = 1.5 and 0.5 on quad a
    left_b, right_b = round(cx + fx * 0.5 / 8), round(cx + fx * 1.5 / 8)  # y = -0.5 and -1.5 on quad b
    assert tuple(view.rgb[low, left_a]) == (230, 30, 30) and tuple(view.rgb[low, right_a]) == (230, 30, 30)
    assert tuple(view.rgb[high, left_a]) == (255, 255, 255) and tuple(view.rgb[high, right_a]) == (230, 30, 30)
    assert tuple(view.rgb[low, right_b]) == (30, 60, 230) and tuple(view.rgb[high, left_b]) == (255, 255, 255)


def test_scene_graph_node_transforms_are_applied(tmp_path):
    """A glTF whose one mesh is placed twice by its scene graph (trimesh writes it): both copies, moved."""
    import trimesh  # only to write the fixture: the library's trimesh calls live in io/meshes.py

    box = trimesh.creation.box(extents=(1.0, 1.0, 1.0))
    graph = trimesh.Scene()
    for dx in (3.0, -4.0):
        t = np.eye(4)
        t[:3, 3] = [dx, 0.0, 0.5]
        graph.add_geometry(box, transform=t)
    path = tmp_path / "two_boxes.glb"
    graph.export(str(path))
    sc = load_mesh_scene(path)
    assert len(sc.faces) == 2 * len(box.faces) and sc.source["parts"] == 2
    xs = np.sort(np.unique(np.round(sc.vertices[:, 0], 4)))
    assert np.allclose(xs, [-4.5, -3.5, 2.5, 3.5])
    assert sc.vertices[:, 2].min() == pytest.approx(0.0) and sc.floor_z_m == pytest.approx(0.0)
