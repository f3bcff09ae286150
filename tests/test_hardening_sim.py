"""Hardening of the simulation inputs and outputs: resource bombs in maps and road networks, text
files that are not UTF-8, the compiled A* cache, and `.scen`/`.map` format checks.

Every input is built here in tmp_path; the corpus tests skip when the corpus is absent.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import shutil
import stat
import subprocess
import sys
import textwrap
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from cli.main import main
from pipelines import plan_trajectories as pt
from socnav_data.errors import ConfigError, MapError
from socnav_data.sim import astar_c
from socnav_data.sim.maps import MapLimits, OccupancyMap, load_map, load_ros_map, read_movingai
from socnav_data.sim.network import Extent, load_network
from socnav_data.sim.scenarios import read_scenarios
from tests.conftest import CORPUS

MAPS = CORPUS / "maps"
WILLOW_YAML = MAPS / "willow-2010-02-18-0.10.yaml"
BERLIN = MAPS / "Berlin_0_256.map"


def _need(*paths: Path) -> None:
    for p in paths:
        if not p.exists():
            pytest.skip(f"corpus file {p.name} absent (looked in {p.parent})")


def _room(tmp: Path, w: int = 400, h: int = 200, res: float = 0.1, name: str = "room") -> Path:
    """A free w x h PGM (1-cell wall around) and its map_server YAML at `res` m per cell."""
    img = np.full((h, w), 254, np.uint8)
    img[[0, -1], :] = 0
    img[:, [0, -1]] = 0
    (tmp / f"{name}.pgm").write_bytes(f"P5\n{w} {h}\n255\n".encode() + img.tobytes())
    (tmp / f"{name}.yaml").write_text(f"image: {name}.pgm\nresolution: {res}\norigin: [0.0, 0.0, 0.0]\n")
    return tmp / f"{name}.yaml"


def _lines(tmp: Path, lines: list, name: str = "net.geojson") -> Path:
    feats = [{"type": "Feature", "properties": {}, "geometry": {"type": "LineString", "coordinates": c}} for c in lines]
    (tmp / name).write_text(json.dumps({"type": "FeatureCollection", "features": feats}))
    return tmp / name


SMALL = replace(pt.PRESETS["small"], trajectories=2, recoveries=1)


# -- 7. resource bombs: map resolution and extent ------------------------------------------------------
@pytest.mark.parametrize("res", ["1000", "1.0e+9", "1.0e-5", ".inf", ".nan"])
def test_resolution_outside_the_sane_range_is_refused_before_any_work(tmp_path, res):
    yaml_path = _room(tmp_path)
    yaml_path.write_text(yaml_path.read_text().replace("resolution: 0.1", f"resolution: {res}"))
    with pytest.raises(MapError) as info:
        pt.run(SMALL, yaml_path, None, tmp_path / "out")
    err = info.value
    assert err.field == "resolution" and Path(err.path).name == "room.yaml"
    assert ("outside the accepted range [0.001, 10] m" in err.reason) or "not a positive" in err.reason, err
    assert not list(tmp_path.rglob("*.parquet"))


def test_willow_at_1000_m_per_pixel_is_refused_at_once(tmp_path):
    """The finding: this map made `socnav plan` run 153 s and write 4.3 GB."""
    _need(WILLOW_YAML)
    for f in WILLOW_YAML.parent.glob("willow-2010-02-18-0.10.*"):
        shutil.copy(f, tmp_path / f.name)
    yaml_path = tmp_path / WILLOW_YAML.name
    yaml_path.write_text(yaml_path.read_text().replace("resolution: 0.100000", "resolution: 1000"))
    with pytest.raises(MapError, match=r"\[resolution\]: 1000 m per cell is outside the accepted range"):
        pt.run(SMALL, yaml_path, None, tmp_path / "out")
    # Allowing the cell size still refuses the map's size: 566 x 608 cells of 1 km.
    with pytest.raises(MapError, match=r"\[resolution\]: 566x608 cells at 1000 m make a map of 566,000 m x 608,000 m, "
                                       r"larger than the 20,000 m a side accepted"):
        pt.run(replace(SMALL, max_resolution_m=1000.0), yaml_path, None, tmp_path / "out")
    assert not list(tmp_path.rglob("*.parquet"))


def test_map_extent_limit_is_a_config_field(tmp_path):
    yaml_path = _room(tmp_path, w=400, h=200, res=5.0)  # 2 km x 1 km
    assert load_map(yaml_path).shape == (200, 400)  # within the defaults
    with pytest.raises(MapError, match=r"room\.yaml \[resolution\]: 400x200 cells at 5 m make a map of 2,000 m x 1,000 m"):
        pt.run(replace(SMALL, max_map_extent_m=1500.0), yaml_path, None, tmp_path / "out")
    with pytest.raises(MapError, match=r"outside the accepted range \[0.001, 2\] m"):
        pt.run(replace(SMALL, max_resolution_m=2.0), yaml_path, None, tmp_path / "out")


def test_cell_count_is_checked_from_the_image_header_before_decoding(tmp_path):
    # A PGM header claiming 20000 x 20000 (400 M cells), a few bytes of pixels.
    (tmp_path / "huge.pgm").write_bytes(b"P5\n20000 20000\n255\n" + bytes(100))
    (tmp_path / "huge.yaml").write_text("image: huge.pgm\nresolution: 0.05\n")
    with pytest.raises(MapError, match=r"huge\.pgm \[size\]: 20000x20000 = 400,000,000 cells, more than the "
                                       r"100,000,000 accepted"):
        load_map(tmp_path / "huge.yaml")
    # A PNG whose IHDR claims 30000 x 30000: refused before OpenCV inflates it.
    ihdr = (30000).to_bytes(4, "big") * 2 + bytes([8, 0, 0, 0, 0])
    (tmp_path / "huge.png").write_bytes(b"\x89PNG\r\n\x1a\n" + (13).to_bytes(4, "big") + b"IHDR" + ihdr + bytes(4))
    (tmp_path / "png.yaml").write_text("image: huge.png\nresolution: 0.05\n")
    with pytest.raises(MapError, match=r"huge\.png \[size\]: 30000x30000"):
        load_map(tmp_path / "png.yaml")
    # The MovingAI header alike (this row would be padded to 2 GB before).
    (tmp_path / "wide.map").write_text("type octile\nheight 1\nwidth 2000000000\nmap\n...\n")
    with pytest.raises(MapError, match=r"wide\.map \[size\]"):
        read_movingai(tmp_path / "wide.map")


def test_movingai_resolution_is_range_checked(tmp_path):
    (tmp_path / "m.map").write_text("type octile\nheight 2\nwidth 3\nmap\n...\n...\n")
    with pytest.raises(MapError, match=r"m\.map \[movingai_resolution_m\]: 50 m per cell"):
        load_map(tmp_path / "m.map", movingai_resolution_m=50.0)
    assert load_map(tmp_path / "m.map", movingai_resolution_m=50.0, limits=MapLimits(max_resolution_m=100.0)).shape == (2, 3)


@pytest.mark.parametrize("origin", ["[.nan, 0, 0]", "[0, .inf, 0]", "[1.0e+300, 0, 0]", "[0, 0, .nan]"])
def test_origin_must_be_finite_and_earth_scale(tmp_path, origin):
    yaml_path = _room(tmp_path)
    yaml_path.write_text(yaml_path.read_text().replace("origin: [0.0, 0.0, 0.0]", f"origin: {origin}"))
    with pytest.raises(MapError, match=r"room\.yaml \[origin\]"):
        load_ros_map(yaml_path)


@pytest.mark.parametrize("bad", [{"min_resolution_m": 0.0}, {"min_resolution_m": 2.0, "max_resolution_m": 1.0},
                                 {"max_map_extent_m": float("inf")}, {"max_map_cells": 0},
                                 {"network_max_outside_m": -1.0}], ids=str)
def test_config_refuses_meaningless_limits(bad):
    with pytest.raises(ConfigError):
        replace(pt.PRESETS["default"], **bad)


# -- 7. resource bombs: road network coordinates ------------------------------------------------------
def test_network_coordinate_of_1e300_names_feature_and_position(tmp_path):
    yaml_path = _room(tmp_path)
    net = _lines(tmp_path, [[[5, 10], [35, 10]], [[5, 12], [1e300, 12]]])
    with pytest.raises(MapError) as info:
        pt.run(SMALL, yaml_path, net, tmp_path / "out")
    err = info.value
    assert Path(err.path).name == "net.geojson" and err.field == "features[1].geometry.coordinates[1]"
    assert "(1e+300, 12) lies 1e+300 m outside the map" in err.reason
    assert "the map spans x 0.0..40.0 m, y 0.0..20.0 m" in str(err) and "network_max_outside_m" in str(err)


def test_network_coordinates_in_another_frame_are_all_listed(tmp_path):
    # UTM-like coordinates: every position is listed at once (up to five, then a count).
    m = OccupancyMap("m", np.ones((100, 100), bool), 0.1)
    coords = [[[500000.0 + 10 * k, 5.0e6], [500005.0 + 10 * k, 5.0e6]] for k in range(4)]
    with pytest.raises(MapError, match=r"8 unusable coordinate\(s\): features\[0\]\.geometry\.coordinates\[0\] "
                                       r"\(500000, 5e\+06\) lies .* \(and 3 more\)"):
        load_network(_lines(tmp_path, coords), Extent.around(m, 1000.0))


def test_network_coordinate_a_little_off_the_map_is_still_an_offending_edge(tmp_path):
    yaml_path = _room(tmp_path)
    net = _lines(tmp_path, [[[3, 10], [37, 10]], [[20, 10], [20, 30]]])  # the second leaves the 20 m map by 10 m
    res = pt.run(SMALL, yaml_path, net, tmp_path / "out")
    assert [o["reason"] for o in res.manifest["stats"]["network"]["offending_edges"]] == ["off_map"]
    with pytest.raises(MapError, match=r"coordinates\[1\] \(20, 30\) lies 10 m outside"):
        pt.run(replace(SMALL, network_max_outside_m=5.0), yaml_path, net, tmp_path / "out2")


@pytest.mark.parametrize("text, field, words", [
    ('{"nodes": [{"id": 1, "xy": [NaN, 0]}, {"id": 2, "xy": [1, 0]}], "edges": [{"from": 1, "to": 2}]}',
     "nodes[0].xy", "(nan, 0) is not finite"),
    ('{"nodes": [{"id": 1, "xy": [0, 0]}, {"id": 2, "xy": [1, 0]}], "edges": [{"from": 1, "to": 2, '
     '"polyline": [[0, 0], [Infinity, 0], [1, 0]]}]}', "edges[0].polyline[1]", "(inf, 0) is not finite"),
    ('{"nodes": [{"id": 1, "xy": [1' + "0" * 400 + ', 0]}], "edges": []}', "nodes[0].xy", "not a list of [x, y] numbers"),
    ('{"type": "FeatureCollection", "features": [{"type": "Feature", "geometry": {"type": "MultiLineString", '
     '"coordinates": [[[0, 0], [1, 0]], [[0, 1], [-Infinity, 1]]]}}]}', "features[0].geometry.coordinates[1][1]",
     "(-inf, 1) is not finite"),
    ('{"nodes": [{"id": [1], "xy": [0, 0]}], "edges": []}', "nodes[0].id", "is not a string or a number"),
    ('{"nodes": [{"id": 1, "xy": [0, 0]}], "edges": [{"from": [1], "to": 1}]}', "edges[0]", "from/to must name"),
    ("[" * 100_000, None, "nested too deeply"),
], ids=["nan_node", "inf_polyline", "400_digit_int", "multilinestring_inf", "list_id", "list_from", "deep_nesting"])
def test_network_json_values_that_crashed_are_map_errors(tmp_path, text, field, words):
    (tmp_path / "net.json").write_text(text)
    with pytest.raises(MapError) as info:
        load_network(tmp_path / "net.json")
    assert info.value.field == field and words in info.value.reason, str(info.value)
    assert Path(info.value.path).name == "net.json"


# -- 7. bounded memory in trajectory validation -------------------------------------------------------
_BIG_OUTPUT = textwrap.dedent("""
    import json, sys
    from dataclasses import replace
    from pathlib import Path
    import numpy as np
    from pipelines import plan_trajectories as pt
    from socnav_data.io.shards import write_rows_streaming
    from socnav_data.manifest import sha256_file

    out, src = Path(sys.argv[1]), Path(sys.argv[2])
    rows_n, pts, bad_row = int(sys.argv[3]), int(sys.argv[4]), int(sys.argv[5])
    cfg = replace(pt.PRESETS["small"], trajectories=1, recoveries=0,
                  standard=replace(pt.PRESETS["small"].standard, min_geodesic_m=1.0))
    pt.run(cfg, src / "room.yaml", src / "net.geojson", out)
    def rows():
        for i in range(rows_n):
            x = np.linspace(0.0, (pts - 1) * 0.05, pts); y = np.full(pts, 5.0)
            if i == bad_row:
                x[pts // 2] += 3.0  # a jump: the check must still see it in a late row group
            yield {"key": f"room/s{i:06d}", "map_id": "room", "kind": "standard", "parent_key": "", "seed": 0,
                   "x_m": x, "y_m": y, "yaw_rad": np.zeros(pts), "length_m": float(np.hypot(np.diff(x), 0).sum()),
                   "step_m": 0.05, "min_clearance_m": 0.5, "start_xy_m": [x[0], y[0]], "goal_xy_m": [x[-1], y[-1]],
                   "geodesic_m": 1.0, "side": "", "lateral_offset_m": 0.0, "heading_offset_rad": 0.0,
                   "convergence_m": 0.0, "noise_std_m": 0.0, "prefix_points": 0}
    f = out / "room" / "trajectories.parquet"
    n = write_rows_streaming(f, rows(), "trajectory.v1", 2)
    man = json.loads((out / "_manifest.json").read_text())
    man["files"] = [{"path": "room/trajectories.parquet", "sha256": sha256_file(f), "bytes": f.stat().st_size, "samples": n}]
    man["counts"].update(total=n, by_family={"sim": n}, by_dataset={"room": n}, by_tag={"standard": n, "recovery": 0})
    (out / "_manifest.json").write_text(json.dumps(man))
""")

_MEASURE = textwrap.dedent("""
    import resource, sys
    from socnav_data.validate import validate
    import pyarrow.parquet, socnav_data.sim.check, socnav_data.table_checks  # imports before the baseline
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    report = validate(sys.argv[1], progress=False)
    grown_mb = (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before) / 1024
    msgs = [str(p) for p in report.problems]
    print(f"{grown_mb:.0f}", len(msgs), msgs[:3])
""")


def test_trajectory_validation_memory_is_bounded_by_a_row_group(tmp_path):
    """A 120 MB (decoded) output: the validator read it whole and as Python lists (~600 MB more
    resident); it now reads a row group (2 rows, 12 MB) at a time."""
    src = tmp_path / "src"
    src.mkdir()
    _room(src, w=200, h=100)
    _lines(src, [[[2, 5], [18, 5]]])
    out = tmp_path / "big"
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    subprocess.run([sys.executable, "-c", _BIG_OUTPUT, str(out), str(src), "20", "250000", "17"], check=True, env=env)
    res = subprocess.run([sys.executable, "-c", _MEASURE, str(out)], check=True, env=env, capture_output=True, text=True)
    grown, n_problems, first = res.stdout.split(" ", 2)
    assert n_problems == "1" and "room/s000017" in first and "apart" in first, res.stdout
    assert float(grown) < 200, f"validation grew the resident set by {grown} MB"


def test_row_problems_are_capped_per_file_and_field(tmp_path):
    from socnav_data.sim.check import MAX_LISTED

    yaml_path = _room(tmp_path)
    net = _lines(tmp_path, [[[3, 10], [37, 10]], [[20, 3], [20, 17]]])
    cfg = replace(SMALL, trajectories=30, recoveries=0, standard=replace(SMALL.standard, min_geodesic_m=5.0),
                  row_group_rows=4)
    pt.run(cfg, yaml_path, net, tmp_path / "a")
    import pyarrow as pa
    import pyarrow.parquet as pq

    path = tmp_path / "a" / "room" / "trajectories.parquet"
    rows = pq.read_table(path).to_pylist()
    for r in rows:
        r["length_m"] += 1.0  # every row wrong in one field
    pq.write_table(pa.Table.from_pylist(rows, schema=pq.read_schema(path)), path, row_group_size=4)
    from socnav_data.validate import validate

    msgs = [str(p) for p in validate(tmp_path / "a", progress=False).problems]
    length = [m for m in msgs if "field=length_m" in m]
    assert len(length) == MAX_LISTED + 1 and f"{30 - MAX_LISTED} more problems in this field" in length[-1], length[-2:]


# -- 8. text files that are not UTF-8, binary files ---------------------------------------------------
def test_map_yaml_not_utf8_is_a_map_error_with_the_byte_offset(tmp_path):
    yaml_path = _room(tmp_path)
    yaml_path.write_bytes(yaml_path.read_bytes() + b"# caf\xe9\n")
    with pytest.raises(MapError) as info:
        load_map(yaml_path)
    offset = len(yaml_path.read_bytes()) - 2
    assert str(info.value).startswith(f"{yaml_path}: not UTF-8 text: byte 0xe9 at byte offset {offset} (line 4)")
    assert "expected a map_server YAML" in str(info.value)


def test_cli_prints_the_utf8_error_and_exits_1(tmp_path, capsys):
    yaml_path = _room(tmp_path)
    yaml_path.write_bytes(b"\xff\xfe" + yaml_path.read_bytes())  # a UTF-16 byte-order mark
    assert main(["plan", str(yaml_path), "--out", str(tmp_path / "o"), "-q"]) == 1
    err = capsys.readouterr().err
    assert "room.yaml: not UTF-8 text: byte 0xff at byte offset 0 (line 1)" in err and "Traceback" not in err


def test_utf8_bom_is_accepted(tmp_path):
    yaml_path = _room(tmp_path)
    yaml_path.write_bytes(b"\xef\xbb\xbf" + yaml_path.read_bytes())
    assert load_map(yaml_path).shape == (200, 400)


def test_geojson_not_utf8_is_a_map_error(tmp_path):
    data = b'{"type": "FeatureCollection",\n "name": "Stra\xdfe", "features": []}'
    (tmp_path / "net.geojson").write_bytes(data)
    with pytest.raises(MapError, match=rf"net\.geojson: not UTF-8 text: byte 0xdf at byte offset {data.index(0xdf)} "
                                       r"\(line 2\)"):
        load_network(tmp_path / "net.geojson")


@pytest.mark.parametrize("data, words", [
    (b"version 1\n0\tcaf\xe9.map\t4\t4\t0\t0\t1\t1\t1.41421356\n", "byte 0xe9 at byte offset 15 (line 2)"),
    (bytes(range(256)) * 4, "a binary file (NUL byte at byte offset 0)"),
    (b"version 1\n\x00\x01\x02\x03", "a binary file (NUL byte at byte offset 10)"),
], ids=["latin1", "binary", "binary_after_header"])
def test_scen_not_utf8_or_binary_is_a_map_error(tmp_path, data, words):
    (tmp_path / "x.scen").write_bytes(data)
    with pytest.raises(MapError) as info:
        read_scenarios(tmp_path / "x.scen")
    assert Path(info.value.path).name == "x.scen" and words in str(info.value), str(info.value)
    assert "MovingAI .scen" in str(info.value)


def test_yaml_alias_bomb_is_not_expanded_into_the_message(tmp_path):
    # Nine levels of nine aliases: printing the value would build 9^9 items.
    levels = ["a0: &a0 [0, 0, 0, 0, 0, 0, 0, 0, 0]"]
    levels += [f"a{k}: &a{k} [{', '.join([f'*a{k - 1}'] * 9)}]" for k in range(1, 9)]
    yaml_path = _room(tmp_path)
    yaml_path.write_text("\n".join(levels) + "\n" + yaml_path.read_text().replace("origin: [0.0, 0.0, 0.0]", "origin: *a8"))
    with pytest.raises(MapError, match=r"room\.yaml \[origin\]: \[\[\[\.\.\.\], .*, \.\.\.\] is not \[x, y, yaw\]") as info:
        load_ros_map(yaml_path)
    assert len(str(info.value)) < 300


# -- 10. the compiled A* cache ------------------------------------------------------------------------
needs_cc = pytest.mark.skipif(astar_c._compiler() is None, reason="no C compiler here: the C backend cannot be built")


@pytest.fixture
def cache_home(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    return tmp_path / "cache" / "socnav-data"


def _decoy(where: Path) -> bytes:
    """A real shared library exporting `planted` (and no `astar`): loading it would show."""
    (where.parent / "decoy.c").write_text("int planted(void) { return 42; }\n")
    subprocess.run([*astar_c._compiler(), "-shared", "-fPIC", "-o", str(where), str(where.parent / "decoy.c")], check=True)
    return where.read_bytes()


def _target(cache: Path) -> Path:
    return cache / astar_c.library_name(astar_c._compiler())


def _assert_real(lib) -> None:
    assert lib is not None and hasattr(lib, "astar") and not hasattr(lib, "planted")


@needs_cc
def test_cache_dir_is_created_private_and_the_library_recorded(cache_home):
    lib = astar_c._build_and_load()
    _assert_real(lib)
    assert stat.S_IMODE(cache_home.stat().st_mode) == 0o700 and cache_home.stat().st_uid == os.geteuid()
    target = _target(cache_home)
    assert (cache_home / f"{target.name}.sha256").read_text().strip() == hashlib.sha256(target.read_bytes()).hexdigest()
    assert not stat.S_IMODE(target.stat().st_mode) & 0o022
    _assert_real(astar_c._build_and_load())  # the second load comes from the cache
    assert [p.name for p in cache_home.iterdir() if p.name.startswith(".")] == []  # no build leftovers


@needs_cc
@pytest.mark.parametrize("sidecar", ["none", "stale"])
def test_planted_library_with_the_right_name_is_rebuilt_not_loaded(cache_home, sidecar):
    cache_home.mkdir(parents=True, mode=0o700)
    target = _target(cache_home)
    decoy = _decoy(target)
    if sidecar == "stale":
        (cache_home / f"{target.name}.sha256").write_text("0" * 64 + "\n")
    _assert_real(astar_c._build_and_load())
    assert target.read_bytes() != decoy
    assert (cache_home / f"{target.name}.sha256").read_text().strip() == hashlib.sha256(target.read_bytes()).hexdigest()


@needs_cc
def test_group_writable_library_is_not_loaded_even_with_a_matching_sidecar(cache_home):
    cache_home.mkdir(parents=True, mode=0o700)
    target = _target(cache_home)
    decoy = _decoy(target)
    (cache_home / f"{target.name}.sha256").write_text(hashlib.sha256(decoy).hexdigest() + "\n")
    os.chmod(target, 0o666)
    _assert_real(astar_c._build_and_load())
    assert target.read_bytes() != decoy and not stat.S_IMODE(target.stat().st_mode) & 0o022


@needs_cc
def test_symlinked_library_is_not_followed(cache_home, tmp_path):
    cache_home.mkdir(parents=True, mode=0o700)
    target = _target(cache_home)
    decoy = _decoy(tmp_path / "elsewhere.so")
    target.symlink_to(tmp_path / "elsewhere.so")
    (cache_home / f"{target.name}.sha256").write_text(hashlib.sha256(decoy).hexdigest() + "\n")
    _assert_real(astar_c._build_and_load())
    assert not target.is_symlink()


@needs_cc
def test_world_writable_cache_dir_is_not_trusted(cache_home, caplog):
    cache_home.mkdir(parents=True)
    os.chmod(cache_home, 0o777)
    target = _target(cache_home)
    decoy = _decoy(target)  # with a sidecar that vouches for it: still not loaded
    (cache_home / f"{target.name}.sha256").write_text(hashlib.sha256(decoy).hexdigest() + "\n")
    before = sorted(p.name for p in cache_home.iterdir())
    with caplog.at_level(logging.WARNING, logger="socnav_data.sim.astar_c"):
        _assert_real(astar_c._build_and_load())
    assert "writable by its group or by others (mode 777)" in caplog.text and "private temporary folder" in caplog.text
    assert sorted(p.name for p in cache_home.iterdir()) == before and target.read_bytes() == decoy  # not touched


def test_a_file_or_folder_of_another_user_is_not_trusted():
    uid = os.geteuid()
    mine = os.stat_result((stat.S_IFREG | 0o700, 0, 0, 1, uid, 0, 0, 0, 0, 0))
    theirs = os.stat_result((stat.S_IFREG | 0o700, 0, 0, 1, uid + 1, 0, 0, 0, 0, 0))
    their_dir = os.stat_result((stat.S_IFDIR | 0o700, 0, 0, 1, uid + 1, 0, 0, 0, 0, 0))
    link = os.stat_result((stat.S_IFLNK | 0o777, 0, 0, 1, uid, 0, 0, 0, 0, 0))
    assert astar_c.distrust(mine, "f", want_dir=False) is None
    assert f"owned by uid {uid + 1}" in astar_c.distrust(theirs, "f", want_dir=False)
    assert f"owned by uid {uid + 1}" in astar_c.distrust(their_dir, "d", want_dir=True)
    assert "not a regular file" in astar_c.distrust(link, "f", want_dir=False)
    assert "not a directory" in astar_c.distrust(mine, "d", want_dir=True)


# -- 12. .scen versions and .map row lengths ----------------------------------------------------------
SCEN_ROW = "0\tm.map\t4\t4\t0\t0\t1\t1\t1.41421356\n"


@pytest.mark.parametrize("head", ["version 9", "version 2.0", "version", "version 1 extra"])
def test_unknown_scen_version_is_refused_naming_line_1(tmp_path, head):
    (tmp_path / "x.scen").write_text(f"{head}\n{SCEN_ROW}")
    with pytest.raises(MapError, match=r"x\.scen \[line 1\]: version '.*' is not one this reader knows \(1, 1\.0\)"):
        read_scenarios(tmp_path / "x.scen")


@pytest.mark.parametrize("head", ["version 1", "version 1.0", "Version 1", "version 1\r"])
def test_known_scen_versions_are_read(tmp_path, head):
    (tmp_path / "x.scen").write_text(f"{head}\n{SCEN_ROW}")
    (sc,) = read_scenarios(tmp_path / "x.scen")
    assert sc.line == 2 and sc.start_rc == (0, 0) and sc.goal_rc == (1, 1)


@pytest.mark.parametrize("length", ["nan", "inf"])
def test_scen_optimal_length_must_be_finite(tmp_path, length):
    (tmp_path / "x.scen").write_text(f"version 1\n{SCEN_ROW.replace('1.41421356', length)}")
    with pytest.raises(MapError, match=r"x\.scen \[line 2\]: optimal length"):
        read_scenarios(tmp_path / "x.scen")


def test_scen_lines_split_on_newlines_only(tmp_path):
    # A form feed inside a line no longer splits it (str.splitlines did, and named the wrong line).
    (tmp_path / "x.scen").write_text(f"version 1\n{SCEN_ROW}0\tm.map\x0c\t4\n")
    with pytest.raises(MapError, match=r"\[line 3\]: 3 fields"):
        read_scenarios(tmp_path / "x.scen")


@pytest.mark.parametrize("rows, field, words", [
    ("....\n.....\n....\n", "row 2", "5 characters, header says 4"),
    ("....\n....\n....\n....\n", "row 4", "more rows follow the 3 the header says (line 8 of the file)"),
    ("....\r\n....  \r\n....\r\n", "row 2", "6 characters, header says 4"),
], ids=["long_row", "extra_row", "trailing_spaces_crlf"])
def test_movingai_rows_longer_or_more_than_the_header_says_are_refused(tmp_path, rows, field, words):
    (tmp_path / "m.map").write_text(f"type octile\nheight 3\nwidth 4\nmap\n{rows}", newline="")
    with pytest.raises(MapError) as info:
        read_movingai(tmp_path / "m.map")
    assert info.value.field == field and words in info.value.reason, str(info.value)


def test_movingai_crlf_and_trailing_blank_lines_still_load(tmp_path):
    (tmp_path / "m.map").write_bytes(b"type octile\r\nheight 2\r\nwidth 3\r\nmap\r\n.@.\r\n...\r\n\r\n")
    assert read_movingai(tmp_path / "m.map").tolist() == [[True, False, True], [True, True, True]]


def test_corpus_berlin_still_checks_without_mismatches(capsys):
    _need(BERLIN, BERLIN.with_name(BERLIN.name + ".scen"))
    assert main(["grid-check", str(BERLIN), str(BERLIN.with_name(BERLIN.name + ".scen")), "-q"]) == 0
    assert "scenarios=930 mismatches=0" in capsys.readouterr().out
