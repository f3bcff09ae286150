"""Auto traversability labels (sim.traversability): appendix A.2's protocol on hand-made class maps.

Every class map is drawn at test time with cv2 (the renderer's class-id maps are [H, W] ids of
sim.classes), in pixels, x right, y down.
"""

from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np
import pytest

from socnav_data.errors import ConfigError, FrameError, SchemaError
from socnav_data.io.polygons import polygon_problems
from socnav_data.schemas import load_schema
from socnav_data.sim.classes import BY_NAME, TRAVERSABLE_IDS
from socnav_data.sim.maps import NOT_TRAVERSABLE, SOCIALLY_TRAVERSABLE
from socnav_data.sim.traversability import (
    KNOWN_LABELS,
    NON_TRAVERSABLE,
    TRAVERSABLE,
    AutoLabel,
    Polygon,
    PolygonSpec,
    auto_label,
    label_traversable,
    mask_iou,
    rasterise,
    region_polygons,
    traversable_mask,
    viewpoint_region,
)

SIDEWALK, CROSSWALK, ROAD, PLAZA, LAWN, BUILDING, PERSON, OBSTACLE = (
    BY_NAME[n].id for n in ("sidewalk", "crosswalk", "road", "plaza", "lawn", "building", "person", "obstacle"))
W, H = 640, 360


def street(crosswalk: bool = False, island: bool = False) -> np.ndarray:
    """Buildings above a road; the camera's sidewalk along the bottom, another sidewalk across the road
    (rows 150-179), optionally a crosswalk joining them, optionally a safety island halfway across."""
    m = np.full((H, W), ROAD, dtype=np.uint8)
    m[:150] = BUILDING
    m[150:180] = SIDEWALK  # across the road: isolated unless a crosswalk reaches it
    m[290:] = SIDEWALK  # the camera's sidewalk
    if island:
        m[225:245, 200:440] = SIDEWALK
    if crosswalk:
        m[180:290, 280:360] = CROSSWALK
    return m


def perspective_scene() -> np.ndarray:
    """A realistic frame: a sidewalk narrowing to the horizon, a plaza opening off it, a road on the
    right with a crosswalk to a far sidewalk, a person standing on the sidewalk, a lawn patch."""
    m = np.full((H, W), BUILDING, dtype=np.uint8)
    m[170:] = ROAD
    cv2.fillPoly(m, [np.array([[0, 359], [330, 359], [345, 170], [300, 170], [0, 250]], np.int32)], SIDEWALK)
    cv2.fillPoly(m, [np.array([[0, 250], [90, 215], [140, 240], [60, 300]], np.int32)], PLAZA)
    cv2.fillPoly(m, [np.array([[639, 215], [639, 185], [420, 172], [400, 175]], np.int32)], SIDEWALK)
    cv2.fillPoly(m, [np.array([[335, 262], [600, 192], [612, 206], [331, 282]], np.int32)], CROSSWALK)
    cv2.ellipse(m, (200, 300), (14, 35), 0, 0, 360, PERSON, -1)
    cv2.circle(m, (70, 330), 12, LAWN, -1)
    return m


def test_labels_are_the_schemas_and_the_appendix_lists():
    enum = load_schema("sample.traversability.v1")["properties"]["polygon_label"]["items"]["enum"]
    assert tuple(enum) == KNOWN_LABELS
    assert set(SOCIALLY_TRAVERSABLE) | set(NOT_TRAVERSABLE) | {TRAVERSABLE, NON_TRAVERSABLE} <= set(KNOWN_LABELS)
    assert label_traversable("sidewalk") and label_traversable("stairs") and label_traversable(TRAVERSABLE)
    assert not label_traversable("bike_lane") and not label_traversable("person") and not label_traversable(NON_TRAVERSABLE)
    with pytest.raises(SchemaError, match="unknown label 'grass'"):
        label_traversable("grass")


def test_traversable_mask_follows_the_class_table():
    ids = np.arange(24, dtype=np.int32).reshape(4, 6)
    mask = traversable_mask(ids)
    assert set(ids[mask].tolist()) == set(TRAVERSABLE_IDS)
    assert mask[ids == CROSSWALK].all() and not mask[ids == ROAD].any() and not mask[ids == LAWN].any()
    with pytest.raises(FrameError, match="integer class-id map"):
        traversable_mask(np.zeros((4, 4), dtype=np.float32))
    with pytest.raises(FrameError, match="integer class-id map"):
        auto_label(np.zeros((2, 3, 4), dtype=np.uint8))


def test_isolated_sidewalk_across_the_road_is_dropped():
    lab = auto_label(street())
    assert lab.reason == ""
    assert lab.region[290:].all() and not lab.region[150:180].any()
    assert [p.label for p in lab.polygons] == [TRAVERSABLE]
    assert lab.iou > 0.99


def test_a_crosswalk_joins_the_far_sidewalk():
    lab = auto_label(street(crosswalk=True))
    assert lab.region[150:180].all() and lab.region[180:290, 280:360].all() and lab.region[290:].all()
    assert not lab.region[180:290, :280].any()  # the road beside the crosswalk stays out
    assert [p.label for p in lab.polygons] == [TRAVERSABLE]  # one polygon spans the connected surfaces
    assert lab.iou > 0.98


def test_safety_island_reached_by_a_crosswalk_is_kept_and_dropped_without_it():
    with_cw = auto_label(street(crosswalk=True, island=True))
    assert with_cw.region[225:245, 200:440].all()
    assert with_cw.polygon_mask[235, 210] and with_cw.polygon_mask[235, 430]
    without = auto_label(street(crosswalk=False, island=True))
    assert not without.region[225:245, 200:440].any() and not without.polygon_mask[235, 210]


def test_a_person_on_the_sidewalk_is_a_non_traversable_hole():
    m = street()
    cv2.ellipse(m, (320, 325), (12, 25), 0, 0, 360, PERSON, -1)  # inside the band, not touching its edges
    lab = auto_label(m)
    labels = [p.label for p in lab.polygons]
    assert labels == [TRAVERSABLE, NON_TRAVERSABLE]
    hole = lab.polygons[1].xy_px
    assert np.abs(hole.mean(axis=0) - (320, 325)).max() < 2.0
    assert not lab.polygon_mask[325, 320] and lab.polygon_mask[325, 250]
    assert lab.iou > 0.99
    tiny = street()
    tiny[320:325, 300:305] = OBSTACLE  # 25 px: below min_area_px, covered over (coarse)
    assert [p.label for p in auto_label(tiny).polygons] == [TRAVERSABLE]


def test_iou_on_a_realistic_frame_and_every_polygon_usable():
    m = perspective_scene()
    lab = auto_label(m)
    assert lab.reason == "" and lab.iou > 0.95
    assert lab.region[300, 100] and lab.region[230, 80]  # sidewalk and the plaza opening off it
    assert lab.region[200, 630]  # far sidewalk through the crosswalk
    assert not lab.region[300, 200]  # the person
    assert NON_TRAVERSABLE in [p.label for p in lab.polygons]  # the lawn patch (or the person) is a hole
    assert lab.iou == pytest.approx(mask_iou(rasterise(lab.polygons, H, W), lab.region))
    for p in lab.polygons:
        assert p.xy_px.dtype == np.float64 and p.xy_px.shape[1] == 2
        assert not np.array_equal(p.xy_px[0], p.xy_px[-1])
        assert polygon_problems(p.xy_px, W, H, 64) == []
    # The same at a quarter of the size: tolerances scale with the width, the labels stay as good.
    small = cv2.resize(m, (W // 4, H // 4), interpolation=cv2.INTER_NEAREST)
    assert auto_label(small).iou > 0.9


def test_vertex_cap_is_honoured():
    # A sawtooth kerb: hundreds of corners that the default tolerance keeps.
    m = np.full((H, W), ROAD, dtype=np.uint8)
    xs = np.arange(0, W + 8, 8)
    teeth = np.array([[x, 200 if k % 2 else 240] for k, x in enumerate(xs)] + [[W - 1, H - 1], [0, H - 1]], np.int32)
    cv2.fillPoly(m, [teeth], SIDEWALK)
    loose = auto_label(m, PolygonSpec(max_vertices=1000))
    assert max(len(p.xy_px) for p in loose.polygons) > 64
    for cap in (64, 12, 4):
        lab = auto_label(m, PolygonSpec(max_vertices=cap))
        assert lab.polygons and all(3 <= len(p.xy_px) <= cap for p in lab.polygons)
        assert all(polygon_problems(p.xy_px, W, H, cap) == [] for p in lab.polygons)
    assert auto_label(m, PolygonSpec(max_vertices=12)).iou > 0.85


def test_straight_sidewalk_edge_within_2px_at_640px():
    a, b = 0.21, 190.0  # the kerb: y = a x + b
    m = np.full((H, W), ROAD, dtype=np.uint8)
    # fillPoly with 1/256 px vertices: the drawn edge is the line itself, not a rounded copy.
    pts = np.array([[0, b], [W - 1, a * (W - 1) + b], [W - 1, H - 1], [0, H - 1]]) * 256
    cv2.fillPoly(m, [np.round(pts).astype(np.int32)], SIDEWALK, lineType=cv2.LINE_8, shift=8)
    lab = auto_label(m)
    (poly,) = lab.polygons
    xy = poly.xy_px
    on_border = (xy[:, 0] <= 0) | (xy[:, 0] >= W - 1) | (xy[:, 1] >= H - 1)
    dist = np.abs(a * xy[:, 0] - xy[:, 1] + b) / np.hypot(a, 1.0)
    assert (~on_border).sum() + (on_border & (dist < 3)).sum() >= 2  # the edge has vertices
    assert (dist[~on_border] <= 2.0).all(), dist[~on_border].max()
    # Points along the polygon's edges near the kerb stay within the tolerance too.
    for p, q in zip(xy, np.roll(xy, -1, axis=0), strict=True):
        if np.abs(a * np.array([p[0], q[0]]) - np.array([p[1], q[1]]) + b).max() / np.hypot(a, 1) < 3:
            t = np.linspace(0, 1, 50)[:, None]
            seg = p + t * (q - p)
            assert (np.abs(a * seg[:, 0] - seg[:, 1] + b) / np.hypot(a, 1) <= 2.0).all()
    assert lab.iou > 0.99


def test_viewpoint_rule_centre_column_then_largest_in_band():
    spec = PolygonSpec()
    mask = np.zeros((100, 200), dtype=bool)
    mask[92:, 0:40] = True  # small, left
    mask[92:, 95:105] = True  # narrow, but under the bottom-centre: the camera stands on it
    mask[92:, 130:200] = True  # largest in the band
    assert viewpoint_region(mask, spec)[95, 100] and not viewpoint_region(mask, spec)[95, 150]
    mask[:, 95:105] = False  # nothing under the centre: the largest component in the band
    region = viewpoint_region(mask, spec)
    assert region[95, 150] and not region[95, 10]
    mask[:] = False
    mask[10:30, 10:190] = True  # walkable ground, but far from the camera
    assert not viewpoint_region(mask, spec).any()
    lab = auto_label(np.where(mask, SIDEWALK, ROAD).astype(np.uint8))
    assert lab.reason == "not_connected_to_viewpoint" and lab.polygons == () and lab.iou == 1.0
    none = auto_label(np.full((50, 80), ROAD, dtype=np.uint8))
    assert none.reason == "no_walkable_ground_in_view" and none.iou == 1.0 and not none.polygon_mask.any()


def test_connectivity_4_does_not_join_diagonal_touches():
    m = np.full((60, 60), ROAD, dtype=np.uint8)
    m[50:, :] = SIDEWALK
    m[30:50, 40:60] = SIDEWALK  # joined by an edge: kept
    m[10:30, 20:40] = SIDEWALK  # touches the piece below only at a corner
    assert viewpoint_region(traversable_mask(m), PolygonSpec())[20, 30] == np.False_
    assert viewpoint_region(traversable_mask(m), PolygonSpec(connectivity=8))[20, 30]


def test_region_polygons_drop_small_pieces_and_rasterise_clears_holes():
    region = np.zeros((80, 120), dtype=bool)
    region[10:70, 10:110] = True
    region[30:50, 40:70] = False  # a 600 px hole
    region[2:6, 2:6] = True  # a 16 px crumb
    spec = PolygonSpec(min_area_px=32.0 * (640 / 120) ** 2)  # 32 px at this 120 px width
    assert spec.min_area_for(120) == pytest.approx(32.0)
    polys = region_polygons(region, spec)
    assert [p.label for p in polys] == [TRAVERSABLE, NON_TRAVERSABLE]
    drawn = rasterise(polys, 80, 120)
    assert drawn[20, 20] and not drawn[40, 55] and not drawn[3, 3]
    assert mask_iou(drawn, region & ~np.pad(np.ones((4, 4), bool), ((2, 74), (2, 114)))) == 1.0
    # Rasterising is order-free: holes cut the union of the outer polygons.
    assert np.array_equal(rasterise(polys[::-1], 80, 120), drawn)
    with pytest.raises(SchemaError):
        rasterise([Polygon("grass", polys[0].xy_px)], 80, 120)


def test_a_self_touching_outline_is_split_into_simple_polygons():
    # Two squares meeting at one corner pixel: one 8-connected piece whose outline passes that pixel
    # twice, so its Douglas-Peucker polygon touches itself (not simple); it is split there instead.
    region = np.zeros((120, 200), dtype=bool)
    region[10:60, 10:60] = True
    region[60:110, 60:110] = True
    polys = region_polygons(region, PolygonSpec())
    assert [p.label for p in polys] == [TRAVERSABLE, TRAVERSABLE]
    assert all(polygon_problems(p.xy_px, 200, 120, 64) == [] for p in polys)
    assert mask_iou(rasterise(polys, 120, 200), region) == 1.0


def test_deterministic_and_spec_checked():
    a, b = auto_label(perspective_scene()), auto_label(perspective_scene())
    assert len(a.polygons) == len(b.polygons)
    assert all(p.label == q.label and np.array_equal(p.xy_px, q.xy_px) for p, q in zip(a.polygons, b.polygons, strict=True))
    assert np.array_equal(a.region, b.region) and a.iou == b.iou
    assert isinstance(a, AutoLabel)
    spec = PolygonSpec()
    assert spec.epsilon_for(640) == 2.0 and spec.epsilon_for(320) == 1.0 and spec.min_area_for(320) == 16.0
    for bad in ({"epsilon_px": 0.0}, {"max_vertices": 2}, {"seed_rows": 0.0}, {"connectivity": 6}, {"min_area_px": -1.0}):
        with pytest.raises(ConfigError):
            replace(spec, **bad)
