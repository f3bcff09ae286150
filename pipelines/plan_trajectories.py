"""Stage `plan_trajectories`: an occupancy map (+ road network) -> standard and recovery trajectories.

    run(cfg, map_path, network_path | None, out_dir) -> StageResult

Writes `out/{map_id}/trajectories.parquet` (schema `trajectory.v1`: N standard trajectories, K recoveries
each), `out/{map_id}/network.geojson` (the network planned on: the given one less its offending edges, or
one extracted from the free space), `out/{map_id}/plan.png` (the map, the network, standard trajectories
green, recoveries orange, as the paper's Figure 6), and the manifest last. Every draw is seeded by
(seed, trajectory index[, recovery index]), so the output depends on the seed, not on run order.
"""

from __future__ import annotations

import json
import logging
import shutil
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import networkx as nx
import numpy as np

from socnav_data.config import NonNegativeFloat, NonNegativeInt, PositiveFloat, PositiveInt, Seed
from socnav_data.engine import run_items
from socnav_data.errors import ConfigError, MapError, SocnavError
from socnav_data.io.shards import write_rows_streaming
from socnav_data.manifest import config_dict, inputs_digest, sha256_file, write_manifest
from socnav_data.sim.grid_astar import GridPlanner
from socnav_data.sim.maps import MapLimits, OccupancyMap, load_map
from socnav_data.sim.network import Extent, check_network, load_network, network_from_map
from socnav_data.sim.plot import plan_picture
from socnav_data.sim.trajectories import (
    EdgeTable,
    RecoverySpec,
    StandardSpec,
    Trajectory,
    make_recovery,
    sample_standard,
    sample_standard_grid,
)

from ._stage import StageResult, commit_output, config_hash, existing_output, guarded_output, partial_dir

STAGE = "plan_trajectories"
SCHEMA = "trajectory.v1"
OFFENDING = ("drop", "keep", "fail")
PICTURE_MAX_POINTS = 4_000  # points kept to draw one trajectory: the picture never holds whole long paths
log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Config:
    """plan_trajectories parameters (paper values where the paper gives them)."""

    trajectories: PositiveInt = 100  # N standard trajectories per map
    recoveries: NonNegativeInt = 2  # K recovery trajectories per standard one
    seed: Seed = 0
    standard: StandardSpec = field(default_factory=StandardSpec)
    recovery: RecoverySpec = field(default_factory=RecoverySpec)
    network_min_clearance_m: NonNegativeFloat = 0.3  # a network edge must keep this from obstacles (checked, or extracted at)
    offending_edges: Literal["drop", "keep", "fail"] = "drop"  # what to do with network edges that fail the check
    prune_spur_m: NonNegativeFloat = 3.0  # extracted networks: dead ends shorter than this are pruned
    without_network: Literal["extract", "grid"] = "extract"  # a map with no network file: extract one (skeleton), or grid A*
    grid_clearance_weight: NonNegativeFloat = 1.0  # grid planning: extra cost near obstacles (see GridPlanner)
    grid_clearance_ref_m: PositiveFloat = 1.0
    movingai_resolution_m: PositiveFloat = 1.0  # MovingAI maps have no scale: metres per cell
    row_group_rows: PositiveInt = 50
    # Sanity bounds (a typo'd resolution turns a building into a continent: 4 GB of trajectories).
    # Rooms and buildings are 1-10 cm a cell, city maps 0.1-2 m and a few km a side: raise these for
    # a map that really is larger.
    min_resolution_m: PositiveFloat = 0.001  # metres per cell, inclusive
    max_resolution_m: PositiveFloat = 10.0
    max_map_extent_m: PositiveFloat = 20_000.0  # longest side of a map
    max_map_cells: PositiveInt = 100_000_000  # ~40 bytes a cell at the peak of loading and network extraction
    network_max_outside_m: NonNegativeFloat = 1_000.0  # a road network coordinate farther off the map is refused

    def __post_init__(self) -> None:
        if self.trajectories < 1 or self.recoveries < 0:
            raise ConfigError(None, "trajectories/recoveries", "need trajectories >= 1 and recoveries >= 0")
        if self.without_network not in ("extract", "grid"):
            raise ConfigError(None, "without_network", f"'{self.without_network}' is not extract or grid")
        if self.offending_edges not in OFFENDING:
            raise ConfigError(None, "offending_edges", f"'{self.offending_edges}' is not one of {OFFENDING}")
        if self.seed < 0:
            raise ConfigError(None, "seed", "must be a non-negative integer")
        if self.movingai_resolution_m <= 0 or self.grid_clearance_ref_m <= 0 or self.grid_clearance_weight < 0:
            raise ConfigError(None, "movingai_resolution_m/grid_clearance_ref_m/grid_clearance_weight",
                              "need movingai_resolution_m > 0, grid_clearance_ref_m > 0, grid_clearance_weight >= 0")
        if not 0 < self.min_resolution_m <= self.max_resolution_m < float("inf"):
            raise ConfigError(None, "min_resolution_m/max_resolution_m", "need 0 < min_resolution_m <= max_resolution_m")
        if not (0 < self.max_map_extent_m < float("inf") and self.max_map_cells >= 1
                and 0 <= self.network_max_outside_m < float("inf")):
            raise ConfigError(None, "max_map_extent_m/max_map_cells/network_max_outside_m",
                              "need max_map_extent_m > 0, max_map_cells >= 1, 0 <= network_max_outside_m (finite)")

    @property
    def map_limits(self) -> MapLimits:
        return MapLimits(self.min_resolution_m, self.max_resolution_m, self.max_map_extent_m, self.max_map_cells)


PRESETS: dict[str, Config] = {
    "default": Config(),
    "small": Config(trajectories=8, recoveries=2),
}


def _network(cfg: Config, m: OccupancyMap, network_path: Path | None, counts: Counter[str]) -> tuple[nx.Graph, dict[str, Any]]:
    """The network to plan on and a record of where it came from and what the check found."""
    if network_path is None:
        # One cell more than the check asks: the check samples between skeleton pixels too.
        g = network_from_map(m, cfg.network_min_clearance_m + m.resolution_m, cfg.prune_spur_m)
        info: dict[str, Any] = {"source": "extracted_from_free_space", "prune_spur_m": cfg.prune_spur_m}
    else:
        g = load_network(network_path, Extent.around(m, cfg.network_max_outside_m))
        info = {"source": network_path.name, "sha256": sha256_file(network_path)}
    problems = check_network(g, m, cfg.network_min_clearance_m)
    info["offending_edges"] = [{"edge": [int(a), int(b)], "reason": p.reason, "worst_clearance_m": round(p.worst_clearance_m, 3),
                                "where_xy_m": [round(v, 3) for v in p.where_xy_m]} for p in problems for a, b in [p.edge]]
    if problems and cfg.offending_edges == "fail":
        first = problems[0]
        raise MapError(network_path, f"edge {first.edge}",
                       f"{len(problems)} edge(s) off the traversable space or closer than {cfg.network_min_clearance_m} m "
                       f"to obstacles; first: {first.reason} at {first.where_xy_m}",
                       "fix the network, or --set offending_edges=drop")
    if problems and cfg.offending_edges == "drop":
        g.remove_edges_from([p.edge for p in problems])
        g.remove_nodes_from([n for n in list(g.nodes) if g.degree(n) == 0])
    counts["network_offending_edges"] += len(problems)
    info.update({"nodes": g.number_of_nodes(), "edges": g.number_of_edges(),
                 "length_m": round(float(sum(d["length_m"] for _, _, d in g.edges(data=True))), 3),
                 "components": nx.number_connected_components(g) if g.number_of_nodes() else 0})
    return g, info


def _row(cfg: Config, m: OccupancyMap, key: str, kind: str, parent: str, t: Trajectory, step_m: float) -> dict[str, Any]:
    clear = m.clearance_at(t.xy_m)
    return {
        "key": key, "map_id": m.map_id, "kind": kind, "parent_key": parent, "seed": cfg.seed,
        # numpy arrays, not lists: Arrow takes their buffers (4x faster on 26,000-point city paths)
        "x_m": np.ascontiguousarray(t.xy_m[:, 0]), "y_m": np.ascontiguousarray(t.xy_m[:, 1]),
        "yaw_rad": np.asarray(t.yaw_rad, dtype=np.float64),
        "length_m": t.length_m, "step_m": step_m, "min_clearance_m": float(clear.min()),
        "start_xy_m": t.xy_m[0].tolist(), "goal_xy_m": t.xy_m[-1].tolist(), "geodesic_m": t.geodesic_m,
        "side": t.side, "lateral_offset_m": t.lateral_offset_m, "heading_offset_rad": t.heading_offset_rad,
        "convergence_m": cfg.recovery.convergence_m if kind == "recovery" else 0.0,
        "noise_std_m": cfg.recovery.noise_std_m if kind == "recovery" else 0.0, "prefix_points": t.prefix_points,
    }


@dataclass
class _Planner:
    """What planning on one map needs, built once per process: the map, the network (None: grid A*),
    and the grid planner and its cells, or the network's edge table."""

    m: OccupancyMap
    g: nx.Graph | None
    grid: GridPlanner | None = None
    cells: np.ndarray | None = None
    table: EdgeTable | None = None

    @classmethod
    def of(cls, cfg: Config, m: OccupancyMap, g: nx.Graph | None) -> _Planner:
        if g is not None:
            return cls(m, g, table=EdgeTable.of(g))
        # Paths keep the clearance the network would: plan on the cells that have it.
        usable = m.traversable & (m.clearance_m >= cfg.network_min_clearance_m)
        grid = GridPlanner(usable, m.clearance_m / m.resolution_m, cfg.grid_clearance_weight,
                           cfg.grid_clearance_ref_m / m.resolution_m)
        return cls(m, None, grid, np.argwhere(usable))

    def plan(self, cfg: Config, i: int, counts: Counter[str]) -> tuple[Trajectory | None, list[tuple[int, Trajectory]]]:
        """Trajectory i: its standard (None when none could be drawn) and its recoveries (k, tau)."""
        rng = np.random.default_rng([cfg.seed, i])
        if self.grid is None:
            std = sample_standard(self.g, cfg.standard, rng, counts, self.table)
        else:
            std = sample_standard_grid(self.m, self.grid, cfg.standard, self.cells, rng, counts)
        if std is None:
            return None, []
        recs = []
        for k in range(cfg.recoveries):
            rec = make_recovery(std, self.m, cfg.recovery, np.random.default_rng([cfg.seed, i, k + 1]), counts)
            if rec is not None:
                recs.append((k, rec))
        return std, recs


def _emit(std: Trajectory | None, recs: list[tuple[int, Trajectory]], made: int, counts: Counter[str]
          ) -> Iterator[tuple[str, int, int, Trajectory]]:
    if std is None:
        return
    counts["standard"] += 1
    yield "standard", made, -1, std
    for k, rec in recs:
        counts["recovery"] += 1
        yield "recovery", made, k, rec


def iter_plan(cfg: Config, m: OccupancyMap, g: nx.Graph | None,
              counts: Counter[str]) -> Iterator[tuple[str, int, int, Trajectory]]:
    """("standard", i, -1, tau*) then ("recovery", i, k, tau_rec) for each of its recoveries, streamed.

    Up to N standard trajectories (fewer if the network cannot give them; i counts the ones made).
    With `g` None the standard trajectories are planned by grid A* on the map itself.
    """
    planner = _Planner.of(cfg, m, g)
    made = 0
    for i in range(cfg.trajectories):
        std, recs = planner.plan(cfg, i, counts)
        yield from _emit(std, recs, made, counts)
        made += std is not None


@dataclass(frozen=True)
class _Chunk:
    """One item of per-item planning: trajectories [start, stop) of one map (inputs by path)."""

    cfg: Config
    map_path: str
    network_path: str | None
    digest: str
    start: int
    stop: int


TRAJECTORIES_PER_ITEM = 8  # one item of parallel planning (the output does not depend on it)
_PLANNERS: dict[tuple[str, str], _Planner] = {}  # per process: the planner of the map being planned


def _planner_for(chunk: _Chunk) -> _Planner:
    """The chunk's map and network, loaded once per worker process (the driver's own is preset)."""
    key = (chunk.digest, config_hash(chunk.cfg))
    if key not in _PLANNERS:
        cfg = chunk.cfg
        m = load_map(Path(chunk.map_path), movingai_resolution_m=cfg.movingai_resolution_m, limits=cfg.map_limits)
        network = Path(chunk.network_path) if chunk.network_path else None
        g = None if network is None and cfg.without_network == "grid" else _network(cfg, m, network, Counter())[0]
        _PLANNERS.clear()
        _PLANNERS[key] = _Planner.of(cfg, m, g)
    return _PLANNERS[key]


def _plan_chunk(chunk: _Chunk) -> dict[str, Any]:
    """Worker: trajectories start..stop-1 -> [(i, standard or None, recoveries)] and the draw counts."""
    planner, counts = _planner_for(chunk), Counter()
    planned = [(i, *planner.plan(chunk.cfg, i, counts)) for i in range(chunk.start, chunk.stop)]
    return {"planned": planned, "counts": dict(counts)}


def plan_map(cfg: Config, m: OccupancyMap, g: nx.Graph | None,
             counts: Counter[str]) -> tuple[list[Trajectory], list[tuple[int, int, Trajectory]]]:
    """`iter_plan` collected: (standard trajectories, [(standard index, k, recovery)])."""
    standards: list[Trajectory] = []
    recoveries: list[tuple[int, int, Trajectory]] = []
    for kind, i, k, t in iter_plan(cfg, m, g, counts):
        if kind == "standard":
            standards.append(t)
        else:
            recoveries.append((i, k, t))
    return standards, recoveries


def run(cfg: Config, map_path: Path, network_path: Path | None, out_dir: Path, *, overwrite: bool = False,
        verify: bool = False, workers: int = 1, progress: bool = False) -> StageResult:
    """Plan trajectories on one map (see module docstring); returns counts and rejection reasons.
    `out_dir` is locked for the run; `verify` makes the up-to-date check compare sha256 too; `workers`
    plan `trajectories_per_item` trajectories per item in parallel (local pool or Ray: same bytes)."""
    map_path, out_dir = Path(map_path), Path(out_dir)
    network_path = Path(network_path) if network_path else None
    with guarded_output(out_dir, [map_path, *([network_path] if network_path else [])]):
        return _run(cfg, map_path, network_path, out_dir, overwrite, verify, workers, progress)


def _run(cfg: Config, map_path: Path, network_path: Path | None, out_dir: Path, overwrite: bool, verify: bool,
         workers: int, progress: bool) -> StageResult:
    m = load_map(map_path, movingai_resolution_m=cfg.movingai_resolution_m, limits=cfg.map_limits)
    inputs = [{"id": f["name"], "sha256": f["sha256"]} for f in m.source["files"]]
    if network_path is not None:
        if not network_path.is_file():
            raise MapError(network_path, None, "road network file missing")
        inputs.append({"id": network_path.name, "sha256": sha256_file(network_path)})
    digest = inputs_digest(inputs)
    chash = config_hash(cfg)
    done = existing_output(out_dir, chash, digest, overwrite, stage=STAGE, verify=verify)
    if done is not None:
        return StageResult(STAGE, out_dir, True, done["counts"], _summary(done, True), done)
    counts: Counter[str] = Counter()
    if network_path is None and cfg.without_network == "grid":
        g, net_info = None, {"source": "none: grid A* on the map", "nodes": 0, "edges": 0, "offending_edges": []}
    else:
        g, net_info = _network(cfg, m, network_path, counts)
    staging = partial_dir(out_dir)
    if staging.exists():
        shutil.rmtree(staging)  # one map is one unit: a killed run restarts it
    folder = staging / m.map_id
    folder.mkdir(parents=True)
    # Rows stream to the file a row group at a time; the picture keeps only a thinned copy of each path.
    thin = max(1, int(m.resolution_m / cfg.standard.step_m / 2))
    drawn: dict[str, list[np.ndarray]] = {"standard": [], "recovery": []}

    _PLANNERS.clear()
    _PLANNERS[(digest, chash)] = _Planner.of(cfg, m, g)  # an in-process run plans on what is loaded already
    size = TRAJECTORIES_PER_ITEM
    chunks = [(f"{m.map_id}/{a:06d}", _Chunk(cfg, str(map_path), str(network_path) if network_path else None, digest,
                                            a, min(a + size, cfg.trajectories)))
              for a in range(0, cfg.trajectories, size)]

    def planned():
        made = 0
        for res in run_items(_plan_chunk, chunks, workers=workers, desc="trajectories", progress=progress):
            if not res.ok:  # planning is deterministic code on a checked map: a failure is not the input's
                raise res.error or SocnavError(map_path, None, res.message, "rerun with -v; please report it")
            counts.update(res.value["counts"])
            for _, std, recs in res.value["planned"]:
                yield from _emit(std, recs, made, counts)
                made += std is not None

    def rows():
        for kind, i, k, t in planned():
            every = max(thin, -(-len(t.xy_m) // PICTURE_MAX_POINTS))
            drawn[kind].append(np.vstack([t.xy_m[::every], t.xy_m[-1:]]))
            if kind == "standard":
                yield _row(cfg, m, f"{m.map_id}/s{i:06d}", "standard", "", t, cfg.standard.step_m)
            else:
                yield _row(cfg, m, f"{m.map_id}/r{i:06d}-{k:02d}", "recovery", f"{m.map_id}/s{i:06d}", t, cfg.recovery.step_m)

    out_file = folder / "trajectories.parquet"
    n = write_rows_streaming(out_file, rows(), SCHEMA, cfg.row_group_rows)
    if n == 0:
        out_file.unlink(missing_ok=True)
    if g is not None:
        _write_network(g, folder / "network.geojson")
    plan_picture(m, g if g is not None else nx.Graph(), drawn["standard"], drawn["recovery"], folder / "plan.png")
    files = []
    if n:
        f = folder / "trajectories.parquet"
        files.append({"path": f"{m.map_id}/trajectories.parquet", "sha256": sha256_file(f), "bytes": f.stat().st_size,
                      "samples": n})
    rejected = {k: v for k, v in sorted(counts.items()) if k not in ("standard", "recovery")}
    manifest = {
        "stage": STAGE, "kind": SCHEMA, "config": config_dict(cfg), "config_hash": chash, "inputs": inputs,
        "inputs_digest": digest, "files": files,
        "counts": {"total": n, "by_family": {"sim": n}, "by_dataset": {m.map_id: n},
                   "by_tag": {"standard": counts["standard"], "recovery": counts["recovery"]}},
        "skipped": [],
        "stats": {"map": {"map_id": m.map_id, "shape": list(m.shape), "resolution_m": m.resolution_m,
                          "area_m2": round(m.area_m2, 3), "traversable_cells": int(m.traversable.sum()),
                          "loader": m.source["loader"]},
                  "network": net_info, "rejected": rejected,
                  "recoveries_per_standard": round(counts["recovery"] / max(1, counts["standard"]), 3)},
    }
    write_manifest(staging, manifest)
    commit_output(staging, out_dir)
    summary = _summary(manifest)
    log.info(summary)
    return StageResult(STAGE, out_dir, False, manifest["counts"], summary, manifest)


def _write_network(g: nx.Graph, path: Path) -> None:
    """The network as GeoJSON LineStrings (world metres), edges in node order: loadable by `load_network`."""
    feats = [{"type": "Feature", "properties": {"length_m": round(d["length_m"], 4)},
              "geometry": {"type": "LineString", "coordinates": np.round(d["polyline_xy"], 4).tolist()}}
             for _, _, d in sorted(g.edges(data=True), key=lambda e: (min(e[0], e[1]), max(e[0], e[1])))]
    path.write_text(json.dumps({"type": "FeatureCollection", "features": feats}) + "\n")


def _summary(manifest: dict[str, Any], skipped: bool = False) -> str:
    st = manifest["stats"]
    tags = manifest["counts"].get("by_tag", {})
    rej = " ".join(f"{k}={v}" for k, v in st["rejected"].items() if v) or "none"
    head = "plan_trajectories (up to date)" if skipped else "plan_trajectories"
    return (f"{head}: map={st['map']['map_id']} standard={tags.get('standard', 0)} recovery={tags.get('recovery', 0)} "
            f"network_edges={st['network']['edges']} rejected: {rej}")
