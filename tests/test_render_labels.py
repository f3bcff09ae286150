"""Rendered class maps -> auto traversability polygons, against what the pinhole model predicts."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from socnav_data.sim import classes
from socnav_data.sim.maps import load_map
from socnav_data.sim.render import CameraSpec, Renderer
from socnav_data.sim.scene import SceneSpec, scene_from_map
from socnav_data.sim.traversability import PolygonSpec, auto_label, rasterise

H_M = 1.5  # camera height
EDGE_Y_M = -1.0  # the kerb: sidewalk for y > -1 m (left of and under the camera), road to the right


@pytest.fixture(scope="module")
def street(tmp_path_factory):
    """A straight sidewalk beside a road, 60 m long, 5 cm cells: a semantic label image + legend."""
    root = tmp_path_factory.mktemp("street")
    res, x0, y0 = 0.05, -5.0, -6.0
    w, h = int(60 / res), int(12 / res)
    rows_y = y0 + (h - np.arange(h) - 0.5) * res  # world y of each image row (row 0 at the top)
    labels = np.where(rows_y[:, None] > EDGE_Y_M, classes.BY_NAME["sidewalk"].id, classes.BY_NAME["road"].id)
    labels = np.broadcast_to(labels, (h, w)).astype(np.uint8)
    cv2.imwrite(str(root / "street.png"), labels)
    (root / "street.yaml").write_text(
        f"image: street.png\nresolution: {res}\norigin: [{x0}, {y0}, 0.0]\nclasses:\n"
        f"  - {{id: {classes.BY_NAME['sidewalk'].id}, name: sidewalk}}\n  - {{id: {classes.BY_NAME['road'].id}, name: road}}\n")
    return load_map(root / "street.yaml")


def test_the_polygon_follows_a_straight_kerb_within_2_px_at_640_px(street):
    cam = CameraSpec(width=640, height=360, hfov_deg=90.0, mount_height_m=H_M)
    view = Renderer(scene_from_map(street, SceneSpec(texture=False)), cam).render(0.0, 0.0, 0.0)
    fx, fy, cx, cy = cam.intrinsics()
    # The kerb (x, -1, 0) seen from (0, 0, 1.5) facing +x: u = cx + fx / x, v = cy + fy * 1.5 / x, so
    # u - cx = (fx / fy) (v - cy) / 1.5 (pixel centres at integers, the renderer's and the polygons' convention).
    label = auto_label(view.class_id, PolygonSpec())
    assert label.reason == "" and label.iou > 0.97
    mask = rasterise(label.polygons, cam.height, cam.width)
    rows = np.arange(int(cy) + 15, cam.height)  # below the horizon, up to ~32 m ahead
    predicted = cx + (fx / fy) * (rows - cy) / H_M
    inside = predicted < cam.width - 1
    last = np.array([np.flatnonzero(mask[v]).max() for v in rows])  # the region's right boundary per row
    err = np.abs(last[inside] + 0.5 - predicted[inside])  # the boundary lies between the last pixel in and the next
    assert inside.sum() > 100 and err.max() <= 2.0, f"max {err.max():.2f} px"
    print(f"kerb: polygon boundary within {err.max():.2f} px (mean {err.mean():.2f}) over {inside.sum()} rows")
    # The class map itself meets the line within a pixel (the renderer's own correctness).
    cls_last = np.array([np.flatnonzero(view.class_id[v] == classes.BY_NAME["sidewalk"].id).max() for v in rows])
    assert np.abs(cls_last[inside] + 0.5 - predicted[inside]).max() <= 1.0


def test_an_isolated_sidewalk_across_the_road_is_not_labelled(street, tmp_path):
    # Sidewalk, road, and another sidewalk beyond it: only the camera's side is kept.
    m = street
    labels = m.labels.copy()
    rows_y = m.origin_xy_m[1] + (labels.shape[0] - np.arange(labels.shape[0]) - 0.5) * m.resolution_m
    labels[rows_y < -4.0] = classes.BY_NAME["sidewalk"].id
    cv2.imwrite(str(tmp_path / "street.png"), labels.astype(np.uint8))
    (tmp_path / "street.yaml").write_text(
        f"image: street.png\nresolution: {m.resolution_m}\norigin: [{m.origin_xy_m[0]}, {m.origin_xy_m[1]}, 0.0]\n"
        f"classes:\n  - {{id: {classes.BY_NAME['sidewalk'].id}, name: sidewalk}}\n"
        f"  - {{id: {classes.BY_NAME['road'].id}, name: road}}\n")
    two = load_map(tmp_path / "street.yaml")
    cam = CameraSpec(width=320, height=180, hfov_deg=90.0, mount_height_m=H_M)
    view = Renderer(scene_from_map(two, SceneSpec(texture=False)), cam).render(0.0, 0.0, -0.3)  # turned right: both in view
    sidewalk = view.class_id == classes.BY_NAME["sidewalk"].id
    n_parts, parts = cv2.connectedComponents(sidewalk.astype(np.uint8), connectivity=4)
    assert n_parts - 1 >= 2  # two separate sidewalks in the frame
    label = auto_label(view.class_id, PolygonSpec())
    kept = np.unique(parts[label.region])
    assert len(kept[kept > 0]) == 1  # only the one under the camera
    assert parts[-1, cam.width // 2] in kept
