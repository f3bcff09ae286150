"""The semantic synthetic city (sim.synthetic.write_semantic_city): a label map maps.load_semantic reads,
a sidewalk/crosswalk network that passes check_network, and plan_trajectories plans on it."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import networkx as nx
import numpy as np
import pyarrow.parquet as pq
import pytest

from pipelines import plan_trajectories as pt
from socnav_data.errors import ConfigError
from socnav_data.sim.classes import BY_NAME
from socnav_data.sim.maps import load_semantic
from socnav_data.sim.network import Extent, check_network, load_network
from socnav_data.sim.synthetic import SemanticCitySpec, write_semantic_city

SPEC = SemanticCitySpec()


@pytest.fixture(scope="module")
def city(tmp_path_factory) -> tuple[Path, Path]:
    return write_semantic_city(tmp_path_factory.mktemp("city"), "city", SPEC)


def _ids(*names: str) -> list[int]:
    return [BY_NAME[n].id for n in names]


def test_legend_and_labels_are_the_class_table(city):
    yml, _ = city
    m = load_semantic(yml)
    pitch = SPEC.block_m + SPEC.street_m
    w_m, h_m = SPEC.blocks_x * pitch + SPEC.street_m, SPEC.blocks_y * pitch + SPEC.street_m
    assert m.shape == (round(h_m / 0.25), round(w_m / 0.25))
    assert m.resolution_m == 0.25 and m.origin_xy_m == (0.0, 0.0)
    assert {int(k): v["name"] for k, v in m.source["classes"].items()} == {
        BY_NAME[n].id: n for n in ("sidewalk", "crosswalk", "road", "plaza", "lawn", "green_belt", "flower_bed", "building")}
    present = set(np.unique(m.labels).tolist())
    assert set(_ids("sidewalk", "crosswalk", "road", "building", "plaza")) <= present
    assert present & set(_ids("lawn", "green_belt")) and BY_NAME["flower_bed"].id in present
    # Traversability is the class table's: sidewalks, crosswalks, plazas only.
    assert np.array_equal(m.traversable, np.isin(m.labels, _ids("sidewalk", "crosswalk", "plaza")))
    # The map's edge is not walkable.
    assert not m.traversable[[0, -1], :].any() and not m.traversable[:, [0, -1]].any()


def test_layout_in_world_metres(city):
    yml, _ = city
    m = load_semantic(yml)

    def cls(x: float, y: float) -> str:
        r, c, inside = m.cells_of(np.array([[x, y]]))
        assert inside[0]
        return next(n for n, k in BY_NAME.items() if k.id == m.labels[r[0], c[0]])

    s = SPEC.street_m
    assert cls(s + 20.0, s + 20.0) in ("building", "plaza", "flower_bed")  # inside block (0, 0)
    assert cls(s + 20.0, s - 1.5) == "sidewalk"  # the ring, 1.5 m from the building face
    assert cls(s + 20.0, s - 6.0) == "road"  # the street's middle
    assert cls(s + SPEC.block_m + 6.0, s - 1.5) == "crosswalk"  # across the road east of block (0, 0)
    assert cls(s + SPEC.block_m + 6.0, s + 20.0) in ("road", "lawn", "green_belt", "flower_bed")
    assert cls(1.0, 50.0) == "building"  # the edge band


def test_network_passes_the_check_and_joins_at_shared_endpoints(city):
    yml, net = city
    m = load_semantic(yml)
    g = load_network(net, Extent.around(m, 0.0))
    assert check_network(g, m, 0.3) == []
    assert nx.is_connected(g)
    n_blocks = SPEC.blocks_x * SPEC.blocks_y
    crosswalks = 2 * ((SPEC.blocks_x - 1) * SPEC.blocks_y + SPEC.blocks_x * (SPEC.blocks_y - 1))
    assert g.number_of_edges() == 4 * n_blocks + crosswalks
    assert g.number_of_nodes() == 4 * n_blocks  # every crosswalk ends at two ring corners
    # Every edge keeps its half-width from anything not walkable.
    for _, _, d in g.edges(data=True):
        assert m.clearance_at(d["polyline_xy"]).min() >= SPEC.sidewalk_m / 2 - 0.25 - 1e-9
    features = json.loads(net.read_text())["features"]
    assert all(f["geometry"]["type"] == "LineString" for f in features)


def test_plan_trajectories_plans_on_it(city, tmp_path):
    yml, net = city
    res = pt.run(pt.PRESETS["small"], yml, net, tmp_path / "plan")
    tags = res.manifest["counts"]["by_tag"]
    assert tags["standard"] == 8 and tags["recovery"] > 0
    assert res.manifest["stats"]["network"]["offending_edges"] == []
    m = load_semantic(yml)
    rows = pq.read_table(tmp_path / "plan" / m.map_id / "trajectories.parquet").to_pylist()
    assert len(rows) == tags["standard"] + tags["recovery"]
    for r in rows:
        xy = np.stack([r["x_m"], r["y_m"]], axis=1)
        assert m.traversable_at(xy).all(), r["key"]
        if r["kind"] == "standard":
            assert r["geodesic_m"] >= pt.PRESETS["small"].standard.min_geodesic_m


def test_deterministic_and_seeded(tmp_path):
    a = write_semantic_city(tmp_path / "a", "c", SPEC)
    b = write_semantic_city(tmp_path / "b", "c", SPEC)
    for pa, pb in zip(a, b, strict=True):
        assert pa.read_bytes() == pb.read_bytes()
    assert (tmp_path / "a" / "c.png").read_bytes() == (tmp_path / "b" / "c.png").read_bytes()
    write_semantic_city(tmp_path / "s", "c", replace(SPEC, seed=3))
    assert (tmp_path / "s" / "c.png").read_bytes() != (tmp_path / "a" / "c.png").read_bytes()


def test_bad_spec_is_refused():
    with pytest.raises(ConfigError, match="road"):
        replace(SPEC, street_m=8.0)
    with pytest.raises(ConfigError, match="plaza_m"):
        replace(SPEC, plaza_m=(5.0, 30.0))
