"""Occupancy maps: one `OccupancyMap` type, loaded from ROS map_server YAML + PGM/PNG, semantic label
images with a legend, or MovingAI `.map` files.

Frames: cells are (row, col) with row 0 at the TOP of the image; the world frame is metres, x right
(east), y up (north), with `origin_xy_m` the world position of the image's BOTTOM-LEFT corner and
`origin_yaw_rad` its rotation (ROS map_server convention). Cell centres sit at half-integers.

`clearance_m` is the distance transform: each traversable cell's Euclidean distance to the nearest
non-traversable cell (the map's outside counts as non-traversable), in metres. The SAFE-GRPO social
reward and DCR read it, the planners use it for clearance costs and checks.

Loaders refuse maps outside `MapLimits` (cell size, side length, cell count) before any large array
is made: a typo'd `resolution` otherwise turns a building into a continent, whose trajectories (5 cm
apart) fill the disk. Text inputs (YAML, legends) must be UTF-8; anything else is a `MapError` naming
the byte offset.
"""

from __future__ import annotations

import math
import re
import reprlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from scipy.ndimage import distance_transform_edt

from ..errors import MapError
from ..manifest import sha256_file

ROS_MODES = ("trinary", "scale", "raw")
# Appendix A.2: socially traversable surfaces, and surfaces that are not (however walkable they look).
SOCIALLY_TRAVERSABLE = ("sidewalk", "crosswalk", "plaza", "park_trail", "pedestrian_street", "staircase", "stairs",
                        "indoor_floor", "floor", "footpath", "walkway")
NOT_TRAVERSABLE = ("vehicle_lane", "road", "car_lane", "bike_lane", "bus_lane", "green_belt", "lawn", "ornamental_lawn",
                   "flower_bed", "water", "building", "obstacle", "wall", "vegetation", "unknown")
MOVINGAI_FREE = ".GS"
MOVINGAI_BLOCKED = "@OTW"
MAX_ORIGIN_M = 1e8  # |origin| beyond any Earth-scale frame (UTM northings stay below 1e7 m)
_SHOW = reprlib.Repr()
_SHOW.maxlevel, _SHOW.maxlist, _SHOW.maxtuple, _SHOW.maxdict, _SHOW.maxstring, _SHOW.maxother = 2, 4, 4, 4, 40, 40


def show(value: Any) -> str:
    """A short repr for error messages: a YAML alias bomb must not be expanded to be printed."""
    return _SHOW.repr(value)


@dataclass(frozen=True)
class MapLimits:
    """Sanity bounds on a loaded map; each can be raised for a map that really is that size.

    Defaults fit the paper's scenes (rooms and buildings at 1-10 cm, city blocks to a few km at
    0.1-2 m): cells of 1 mm to 10 m, at most 20 km a side, at most 10^8 cells (loading, the distance
    transform and the network extraction need about 40 bytes a cell at their peak: ~4 GB).
    """

    min_resolution_m: float = 0.001
    max_resolution_m: float = 10.0
    max_extent_m: float = 20_000.0
    max_cells: int = 100_000_000

    def check_resolution(self, path: Path | None, key: str, res: float) -> None:
        if not (math.isfinite(res) and self.min_resolution_m <= res <= self.max_resolution_m):
            raise MapError(path, key, f"{res:g} m per cell is outside the accepted range "
                           f"[{self.min_resolution_m:g}, {self.max_resolution_m:g}] m",
                           "the value is metres per pixel; if the map really has such cells, widen the range "
                           "with socnav plan --set min_resolution_m=... or --set max_resolution_m=...")

    def check_cells(self, path: Path | None, h: int, w: int) -> None:
        if h * w > self.max_cells:
            raise MapError(path, "size", f"{w}x{h} = {h * w:,} cells, more than the {self.max_cells:,} accepted",
                           "crop or downsample the map, or raise the limit with socnav plan --set max_map_cells=...")

    def check_extent(self, path: Path | None, key: str, h: int, w: int, res: float) -> None:
        self.check_cells(path, h, w)
        if max(h, w) * res > self.max_extent_m:
            raise MapError(path, key, f"{w}x{h} cells at {res:g} m make a map of {w * res:,.0f} m x {h * res:,.0f} m, "
                           f"larger than the {self.max_extent_m:,.0f} m a side accepted",
                           "check the resolution, in metres per pixel; if the map really is that large, raise the "
                           "limit with socnav plan --set max_map_extent_m=...")


DEFAULT_LIMITS = MapLimits()


def read_utf8(path: Path, expected: str) -> str:
    """The text of a file that must be UTF-8 (a BOM is dropped), or `MapError` naming the first bad byte.

    `expected` says what the file should be, for the message ("a map_server YAML", ...).
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError as exc:
        raise MapError(path, None, "file missing") from exc
    except OSError as exc:
        raise MapError(path, None, f"cannot read: {exc.strerror or exc}") from exc
    nul = data.find(b"\x00")
    if nul >= 0:
        raise MapError(path, None, f"a binary file (NUL byte at byte offset {nul}), not text",
                       f"expected {expected}, as UTF-8 text")
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        line = data.count(b"\n", 0, exc.start) + 1
        raise MapError(path, None, f"not UTF-8 text: byte 0x{data[exc.start]:02x} at byte offset {exc.start} "
                       f"(line {line}) is not valid UTF-8", f"expected {expected}: save it as UTF-8") from exc


@dataclass(frozen=True)
class OccupancyMap:
    """A traversability grid with its world frame and distance transform."""

    map_id: str
    traversable: np.ndarray  # [H, W] bool, row 0 at the top
    resolution_m: float
    origin_xy_m: tuple[float, float] = (0.0, 0.0)
    origin_yaw_rad: float = 0.0
    source: dict[str, Any] = field(default_factory=dict)  # files (name, sha256), loader, mode, legend ...
    labels: np.ndarray | None = None  # [H, W] int class ids, for maps from a semantic label image
    clearance_m: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if self.traversable.ndim != 2 or self.traversable.dtype != bool:
            raise MapError(None, "traversable",
                           f"expected a 2-D bool grid, got {self.traversable.dtype} {self.traversable.shape}")
        if not self.resolution_m > 0:
            raise MapError(None, "resolution", f"{self.resolution_m} is not a positive cell size in metres")
        padded = np.pad(self.traversable, 1, constant_values=False)  # outside the map: not traversable
        object.__setattr__(self, "clearance_m", distance_transform_edt(padded)[1:-1, 1:-1] * self.resolution_m)

    @property
    def shape(self) -> tuple[int, int]:
        return self.traversable.shape  # type: ignore[return-value]

    @property
    def area_m2(self) -> float:
        return float(self.traversable.size * self.resolution_m**2)

    def world_bounds_m(self) -> tuple[float, float, float, float]:
        """(x_min, y_min, x_max, y_max) world metres of the map's four corners (its axis-aligned box)."""
        h, w = self.traversable.shape
        corners = self.cell_to_world(np.array([[-0.5, -0.5], [-0.5, w - 0.5], [h - 0.5, -0.5], [h - 0.5, w - 0.5]]))
        (x0, y0), (x1, y1) = corners.min(axis=0), corners.max(axis=0)
        return float(x0), float(y0), float(x1), float(y1)

    def cell_to_world(self, rc: np.ndarray) -> np.ndarray:
        """[N, 2] (row, col), fractional allowed (integers are cell centres) -> [N, 2] world (x, y) metres."""
        rc = np.asarray(rc, dtype=np.float64).reshape(-1, 2)
        h = self.traversable.shape[0]
        lx = (rc[:, 1] + 0.5) * self.resolution_m
        ly = (h - rc[:, 0] - 0.5) * self.resolution_m
        c, s = np.cos(self.origin_yaw_rad), np.sin(self.origin_yaw_rad)
        return np.stack([self.origin_xy_m[0] + c * lx - s * ly, self.origin_xy_m[1] + s * lx + c * ly], axis=1)

    def world_to_cell(self, xy: np.ndarray) -> np.ndarray:
        """[N, 2] world (x, y) metres -> [N, 2] fractional (row, col) (round for the containing cell)."""
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        dx, dy = xy[:, 0] - self.origin_xy_m[0], xy[:, 1] - self.origin_xy_m[1]
        c, s = np.cos(self.origin_yaw_rad), np.sin(self.origin_yaw_rad)
        lx, ly = c * dx + s * dy, -s * dx + c * dy
        h = self.traversable.shape[0]
        return np.stack([h - ly / self.resolution_m - 0.5, lx / self.resolution_m - 0.5], axis=1)

    def cells_of(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(rows, cols, inside) of the cells containing world points (rows/cols clipped where outside)."""
        rc = np.floor(self.world_to_cell(xy) + 0.5).astype(np.int64)
        h, w = self.traversable.shape
        inside = (rc[:, 0] >= 0) & (rc[:, 0] < h) & (rc[:, 1] >= 0) & (rc[:, 1] < w)
        return np.clip(rc[:, 0], 0, h - 1), np.clip(rc[:, 1], 0, w - 1), inside

    def clearance_at(self, xy: np.ndarray) -> np.ndarray:
        """[N] clearance (m) of the cells containing world points; 0 outside the map."""
        r, c, inside = self.cells_of(xy)
        return np.where(inside, self.clearance_m[r, c], 0.0)

    def check_points(self, xy: np.ndarray, min_clearance_m: float) -> tuple[str, int, float]:
        """(reason, worst point, its clearance m) for points that must stay on traversable cells with
        `min_clearance_m`: reason "" (all fine), off_map, not_traversable or low_clearance, checked in
        that order; the worst point is the first outside the map, else the least clear one."""
        r, c, inside = self.cells_of(xy)
        clear = np.where(inside, self.clearance_m[r, c], 0.0)
        worst = int(np.argmin(clear))
        if not inside.all():
            reason, worst = "off_map", int(np.argmin(inside))
        elif not self.traversable[r, c].all():
            reason = "not_traversable"
        elif clear[worst] < min_clearance_m:
            reason = "low_clearance"
        else:
            reason = ""
        return reason, worst, float(clear[worst])

    def traversable_at(self, xy: np.ndarray) -> np.ndarray:
        r, c, inside = self.cells_of(xy)
        return inside & self.traversable[r, c]


def _map_id(path: Path) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", path.stem).strip("._-") or "map"


def _files(*paths: Path) -> list[dict[str, Any]]:
    return [{"name": p.name, "sha256": sha256_file(p), "bytes": p.stat().st_size} for p in paths]


# -- images -------------------------------------------------------------------------------------------
def read_pgm(path: Path, scale: bool = True, max_cells: int | None = None) -> np.ndarray:
    """A binary (P5) or ASCII (P2) PGM, comments allowed anywhere in the header -> [H, W] uint8/uint16.

    `max_cells` refuses a larger image from its header, before its pixels are decoded."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise MapError(path, None, f"cannot read: {exc.strerror}") from exc
    tokens: list[bytes] = []
    pos = 0
    while len(tokens) < 4:  # magic, width, height, maxval
        while pos < len(data) and data[pos : pos + 1].isspace():
            pos += 1
        if pos >= len(data):
            raise MapError(path, "header", f"ends after {len(tokens)} of 4 header fields (magic, width, height, maxval)")
        if data[pos : pos + 1] == b"#":
            end = data.find(b"\n", pos)
            pos = len(data) if end < 0 else end + 1
            continue
        start = pos
        while pos < len(data) and not data[pos : pos + 1].isspace() and data[pos : pos + 1] != b"#":
            pos += 1
        tokens.append(data[start:pos])
    magic = tokens[0]
    if magic not in (b"P5", b"P2"):
        raise MapError(path, "magic", f"'{magic.decode(errors='replace')}' is not a PGM (expected P5 or P2)")
    try:
        w, h, maxval = (int(t) for t in tokens[1:])
    except ValueError as exc:
        got = [t.decode(errors="replace") for t in tokens[1:]]
        raise MapError(path, "header", f"width/height/maxval not integers: {got}") from exc
    if w <= 0 or h <= 0 or not 0 < maxval < 65536:
        raise MapError(path, "header", f"size {w}x{h}, maxval {maxval}: need positive sizes and 0 < maxval < 65536")
    if max_cells is not None:
        MapLimits(max_cells=max_cells).check_cells(path, h, w)
    if magic == b"P2":
        values = data[pos:].split()
        if len(values) < w * h:
            raise MapError(path, "pixels", f"{len(values)} values for {w}x{h}")
        try:
            img = np.array(values[: w * h], dtype=np.int64).reshape(h, w)
        except ValueError as exc:
            raise MapError(path, "pixels", f"a pixel value is not an integer: {exc}") from exc
    else:
        pos += 1  # the single whitespace byte after maxval
        dtype = np.dtype(np.uint8) if maxval < 256 else np.dtype(">u2")
        need = w * h * dtype.itemsize
        if len(data) - pos < need:
            raise MapError(path, "pixels", f"{len(data) - pos} bytes of pixels for {w}x{h} (need {need}): truncated")
        img = np.frombuffer(data, dtype=dtype, count=w * h, offset=pos).reshape(h, w).astype(np.int64)
    if img.min() < 0 or img.max() > maxval:
        bad = int(np.argmax((img < 0) | (img > maxval)))
        raise MapError(path, "pixels", f"value {int(img.flat[bad])} at pixel {bad} outside 0..maxval {maxval}")
    # maxval is white (PGM spec): scale to the full 8- or 16-bit range, as image readers do.
    full = 255 if maxval < 256 else 65535
    if scale and maxval != full:  # not for label images: their values are class ids
        img = (img * full + maxval // 2) // maxval
    return img.astype(np.uint8 if full == 255 else np.uint16)


def _png_size(path: Path) -> tuple[int, int] | None:
    """(height, width) from a PNG's IHDR chunk, None for anything that is not a PNG."""
    with open(path, "rb") as f:
        head = f.read(24)
    if len(head) < 24 or head[:8] != b"\x89PNG\r\n\x1a\n" or head[12:16] != b"IHDR":
        return None
    return int.from_bytes(head[20:24], "big"), int.from_bytes(head[16:20], "big")


def read_image(path: Path, scale: bool = True, max_cells: int | None = None) -> np.ndarray:
    """PGM by our own reader (header comments, P2/P5; `scale` maps maxval to white); PNG and others via
    OpenCV, channels kept. `max_cells` refuses larger images (PGM and PNG from their headers)."""
    path = Path(path)
    if not path.is_file():
        raise MapError(path, None, "image file missing")
    if path.suffix.lower() == ".pgm":
        return read_pgm(path, scale, max_cells)
    import cv2

    size = _png_size(path) if max_cells is not None else None
    if size is not None:  # a few KB of PNG can inflate to gigabytes: refuse before decoding
        MapLimits(max_cells=max_cells).check_cells(path, *size)
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise MapError(path, None, "not an image OpenCV can read")
    if max_cells is not None:
        MapLimits(max_cells=max_cells).check_cells(path, img.shape[0], img.shape[1])
    if img.ndim == 3:  # OpenCV gives BGR(A): make it RGB(A)
        img = img[:, :, [2, 1, 0, 3][: img.shape[2]]]
    return img


# -- ROS map_server -----------------------------------------------------------------------------------
def _yaml(path: Path) -> dict[str, Any]:
    text = read_utf8(path, "a map_server YAML or semantic legend with keys image, resolution, origin")
    try:
        rec = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        what = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise MapError(path, None, f"invalid YAML{where}: {what}") from exc
    except RecursionError as exc:
        raise MapError(path, None, "invalid YAML: nested too deeply") from exc
    if not isinstance(rec, dict):
        raise MapError(path, None, "expected a mapping of keys (image, resolution, origin, ...)")
    return rec


def _number(path: Path, rec: dict[str, Any], key: str, default: float | None = None) -> float:
    if key not in rec:
        if default is None:
            raise MapError(path, key, "required key missing")
        return default
    v = rec[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise MapError(path, key, f"{show(v)} is not a number")
    try:
        return float(v)
    except OverflowError as exc:  # a YAML integer with hundreds of digits
        raise MapError(path, key, f"{show(v)} is too large for a number") from exc


def _positive(path: Path, rec: dict[str, Any], key: str, limits: MapLimits) -> float:
    v = _number(path, rec, key)
    if not v > 0:
        raise MapError(path, key, f"{v} is not a positive cell size in metres")
    limits.check_resolution(path, key, v)
    return v


def _origin(path: Path, rec: dict[str, Any]) -> tuple[float, float, float]:
    o = rec.get("origin", [0.0, 0.0, 0.0])
    if not isinstance(o, (list, tuple)) or len(o) not in (2, 3) or not all(
            isinstance(v, (int, float)) and not isinstance(v, bool) for v in o):
        raise MapError(path, "origin", f"{show(o)} is not [x, y, yaw]")
    try:
        x, y, yaw = float(o[0]), float(o[1]), float(o[2]) if len(o) == 3 else 0.0
    except OverflowError as exc:
        raise MapError(path, "origin", f"{show(o)}: a value is too large for a number") from exc
    if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(yaw)) or max(abs(x), abs(y)) > MAX_ORIGIN_M:
        raise MapError(path, "origin", f"{show(o)} is not a finite position within {MAX_ORIGIN_M:g} m of zero "
                       "and a finite yaw", "origin is [x_m, y_m, yaw_rad] of the image's bottom-left corner")
    return x, y, yaw


def ros_occupancy(img: np.ndarray, mode: str, negate: bool, occupied_thresh: float, free_thresh: float) -> np.ndarray:
    """map_server's interpretation of pixels: [H, W] int8 occupancy, -1 unknown, 0 free ... 100 occupied."""
    alpha = None
    if img.ndim == 3:
        if img.shape[2] in (2, 4):
            alpha = img[:, :, -1]
        v = img[:, :, : 3 if img.shape[2] >= 3 else 1].astype(np.float64).mean(axis=2)
    else:
        v = img.astype(np.float64)
    maxval = 65535.0 if img.dtype == np.uint16 else 255.0
    if mode == "raw":
        occ = np.where(v <= 100, v, -1).astype(np.int8)
        return occ
    p = v / maxval if negate else (maxval - v) / maxval
    occ = np.full(v.shape, -1, dtype=np.int8)
    occ[p > occupied_thresh] = 100
    occ[p < free_thresh] = 0
    if mode == "scale":
        mid = (p >= free_thresh) & (p <= occupied_thresh)
        occ[mid] = np.round(99 * (p[mid] - free_thresh) / (occupied_thresh - free_thresh)).astype(np.int8)
        if alpha is not None:
            occ[alpha < (maxval / 2)] = -1
    return occ


def load_ros_map(yaml_path: Path, map_id: str | None = None, limits: MapLimits = DEFAULT_LIMITS) -> OccupancyMap:
    """A ROS map_server map (YAML + PGM/PNG); traversable = free cells (unknown cells are not).

    Raises `MapError` for a malformed file and for a map outside `limits` (checked before decoding)."""
    yaml_path = Path(yaml_path)
    rec = _yaml(yaml_path)
    if "image" not in rec or not isinstance(rec["image"], str):
        raise MapError(yaml_path, "image", "required key missing (the occupancy image's file name)")
    image = (yaml_path.parent / rec["image"]).resolve()
    res = _positive(yaml_path, rec, "resolution", limits)
    occ_t = _number(yaml_path, rec, "occupied_thresh", 0.65)
    free_t = _number(yaml_path, rec, "free_thresh", 0.196)
    if not 0 <= free_t < occ_t <= 1:
        raise MapError(yaml_path, "free_thresh/occupied_thresh",
                       f"need 0 <= free_thresh ({free_t}) < occupied_thresh ({occ_t}) <= 1")
    negate = rec.get("negate", 0)
    if negate not in (0, 1, True, False):
        shown = f"'{negate}'" if isinstance(negate, (int, float, str)) else show(negate)
        raise MapError(yaml_path, "negate", f"{shown[:60]} is not 0 or 1")
    mode = rec.get("mode", "trinary")
    if mode not in ROS_MODES:
        raise MapError(yaml_path, "mode", f"{show(mode)} is not one of {ROS_MODES}")
    ox, oy, oyaw = _origin(yaml_path, rec)
    img = read_image(image, max_cells=limits.max_cells)
    limits.check_extent(yaml_path, "resolution", img.shape[0], img.shape[1], res)
    occ = ros_occupancy(img, mode, bool(negate), occ_t, free_t)
    free_cells = occ == 0
    return OccupancyMap(
        map_id=map_id or _map_id(yaml_path), traversable=free_cells, resolution_m=res, origin_xy_m=(ox, oy), origin_yaw_rad=oyaw,
        source={"loader": "ros_map_server", "mode": mode, "negate": int(bool(negate)), "occupied_thresh": occ_t,
                "free_thresh": free_t, "files": _files(yaml_path, image),
                "cells": {"free": int(free_cells.sum()), "occupied": int((occ > 0).sum()), "unknown": int((occ < 0).sum())}},
    )


# -- MovingAI -----------------------------------------------------------------------------------------
def read_movingai(path: Path, max_cells: int | None = DEFAULT_LIMITS.max_cells) -> np.ndarray:
    """A MovingAI `.map` (CRLF or LF) -> [H, W] bool passable grid ('.', 'G', 'S' passable).

    Exactly `height` rows of exactly `width` characters (blank lines may follow); `max_cells` refuses a
    larger header before any grid is made."""
    path = Path(path)
    try:
        # Every byte decodes as latin-1 (odd ones then fail as terrain); split on newlines only, not on
        # the other characters str.splitlines would break at.
        text = path.read_bytes().decode("latin-1")
        lines = [ln.rstrip("\r") for ln in text.removesuffix("\n").split("\n")]
    except OSError as exc:
        raise MapError(path, None, f"cannot read: {exc}") from exc
    header: dict[str, str] = {}
    i = 0
    while i < len(lines) and lines[i].strip() != "map":
        parts = lines[i].split()
        if len(parts) == 2:
            header[parts[0]] = parts[1]
        elif lines[i].strip():
            raise MapError(path, f"line {i + 1}", f"unexpected header line '{lines[i][:40]}'")
        i += 1
    for key in ("height", "width"):
        if key not in header or not header[key].isdigit():
            raise MapError(path, key, "header field missing or not an integer", "a MovingAI map starts: type, height, width, map")
    h, w = int(header["height"]), int(header["width"])
    if max_cells is not None:
        MapLimits(max_cells=max_cells).check_cells(path, h, w)
    rows = lines[i + 1 : i + 1 + h]
    if len(rows) < h:
        raise MapError(path, "map", f"{len(rows)} rows, header says {h}")
    bad_rows = [k for k, r in enumerate(rows) if len(r) != w]
    if bad_rows:
        k = bad_rows[0]
        others = f"; {len(bad_rows) - 1} other rows have the wrong length too" if len(bad_rows) > 1 else ""
        raise MapError(path, f"row {k + 1}", f"{len(rows[k])} characters, header says {w} (line {i + 2 + k} of the "
                       f"file){others}", "every row of the grid must have exactly the header's width")
    extra = [k for k, ln in enumerate(lines[i + 1 + h :]) if ln.strip()]
    if extra:
        raise MapError(path, f"row {h + 1}", f"more rows follow the {h} the header says "
                       f"(line {i + 2 + h + extra[0]} of the file)", "fix the header's height or remove the extra rows")
    grid = np.frombuffer("".join(rows).encode("latin-1"), dtype=np.uint8).reshape(h, w)
    known = np.frombuffer((MOVINGAI_FREE + MOVINGAI_BLOCKED).encode(), np.uint8)
    bad = ~np.isin(grid, known)
    if bad.any():
        r, c = np.argwhere(bad)[0]
        raise MapError(path, f"row {r + 1}", f"unknown terrain '{chr(grid[r, c])}' at column {c}")
    return np.isin(grid, np.frombuffer(MOVINGAI_FREE.encode(), np.uint8))


def load_movingai(path: Path, resolution_m: float = 1.0, map_id: str | None = None,
                  limits: MapLimits = DEFAULT_LIMITS) -> OccupancyMap:
    """A MovingAI benchmark map as an OccupancyMap (`resolution_m` per cell; the format has none)."""
    path = Path(path)
    limits.check_resolution(path, "movingai_resolution_m", resolution_m)
    free = read_movingai(path, limits.max_cells)
    limits.check_extent(path, "movingai_resolution_m", free.shape[0], free.shape[1], resolution_m)
    return OccupancyMap(map_id=map_id or _map_id(path), traversable=free, resolution_m=resolution_m,
                        source={"loader": "movingai", "files": _files(path)})


# -- semantic label images ----------------------------------------------------------------------------
def load_semantic(legend_path: Path, map_id: str | None = None, limits: MapLimits = DEFAULT_LIMITS) -> OccupancyMap:
    """A semantic label image with a legend (YAML or JSON):

        image: labels.png          # single-channel class ids, or RGB colours listed per class
        resolution: 0.1            # metres per cell
        origin: [x, y, yaw]
        classes:
          - {id: 1, name: sidewalk}                      # traversable from the built-in table (appendix A.2)
          - {id: 2, name: bike_lane}                     # not traversable, likewise
          - {id: 3, name: courtyard, traversable: true}  # names outside the table must say
          - {id: 4, name: lawn, color: [0, 200, 0]}      # RGB label images match by colour
          - {id: 5, name: kiosk, traversable: false, render: {rgb: [200, 40, 40], height_m: 2.2}}

    Traversable = cells whose class is socially traversable; unlisted ids are an error. `render`
    (optional) says how the scene builder draws the class (`sim/scene.py`): its colour and its extrusion
    height in metres (0: flat ground); either key may be given, and a class outside the scene's class
    table (`sim/classes.py`) needs both. It is kept in `source["classes"][id]["render"]`.
    """
    legend_path = Path(legend_path)
    rec = _yaml(legend_path)  # YAML is a superset of JSON
    if "image" not in rec:
        raise MapError(legend_path, "image", "required key missing (the label image's file name)")
    classes = rec.get("classes")
    if not isinstance(classes, list) or not classes:
        raise MapError(legend_path, "classes", "required: a list of {id, name[, traversable][, color]}")
    if not isinstance(rec["image"], str):
        raise MapError(legend_path, "image", f"{show(rec['image'])} is not a file name")
    res = _positive(legend_path, rec, "resolution", limits)
    ox, oy, oyaw = _origin(legend_path, rec)
    image = (legend_path.parent / rec["image"]).resolve()
    img = read_image(image, scale=False, max_cells=limits.max_cells)
    limits.check_extent(legend_path, "resolution", img.shape[0], img.shape[1], res)
    ids: dict[int, tuple[str, bool]] = {}
    colours: dict[tuple[int, int, int], int] = {}
    renders: dict[int, dict[str, Any]] = {}
    for k, c in enumerate(classes):
        where = f"classes[{k}]"
        if not isinstance(c, dict) or not isinstance(c.get("id"), int) or not isinstance(c.get("name"), str):
            raise MapError(legend_path, where, f"{show(c)} needs an integer id and a name")
        name = c["name"].strip().lower().replace(" ", "_").replace("-", "_")
        trav = c.get("traversable")
        if trav is None:
            if name in SOCIALLY_TRAVERSABLE:
                trav = True
            elif name in NOT_TRAVERSABLE:
                trav = False
            else:
                raise MapError(legend_path, f"{where}.traversable", f"class '{c['name']}' is not in the built-in table",
                               "say traversable: true or false for it")
        if not isinstance(trav, bool):
            raise MapError(legend_path, f"{where}.traversable", f"{show(trav)} is not true or false")
        if c["id"] in ids:
            raise MapError(legend_path, f"{where}.id", f"id {c['id']} listed twice")
        ids[c["id"]] = (name, trav)
        if "color" in c:
            col = c["color"]
            if not (isinstance(col, list) and len(col) == 3 and all(isinstance(v, int) and 0 <= v <= 255 for v in col)):
                raise MapError(legend_path, f"{where}.color", f"{show(col)} is not [r, g, b] in 0..255")
            colours[tuple(col)] = c["id"]
        if "render" in c:
            renders[c["id"]] = _render_entry(legend_path, f"{where}.render", c["render"])
    if img.ndim == 3:
        if not colours:
            raise MapError(legend_path, "classes", f"{image.name} is a colour image: give each class a color [r, g, b]")
        rgb = img[:, :, :3].astype(np.int64)
        key = (rgb[:, :, 0] << 16) | (rgb[:, :, 1] << 8) | rgb[:, :, 2]
        labels = np.full(key.shape, -1, dtype=np.int64)
        for col, cid in colours.items():
            labels[key == ((col[0] << 16) | (col[1] << 8) | col[2])] = cid
    else:
        labels = img.astype(np.int64)
    unknown = sorted(set(np.unique(labels).tolist()) - set(ids))
    if unknown:
        r, c = np.argwhere(labels == unknown[0])[0]
        what = "colour" if img.ndim == 3 else "id"
        value = unknown[0] if img.ndim == 2 else tuple(int(v) for v in img[r, c, :3])
        raise MapError(image, "labels", f"{what} {value} at row {r}, col {c} (and {len(unknown) - 1} other values) "
                       f"not in the legend {legend_path.name}", "add every class of the image to the legend")
    lut_ids = np.array(sorted(ids))
    lut_trav = np.array([ids[i][1] for i in lut_ids])
    trav = lut_trav[np.searchsorted(lut_ids, labels)]
    return OccupancyMap(
        map_id=map_id or _map_id(legend_path), traversable=trav, resolution_m=res, origin_xy_m=(ox, oy), origin_yaw_rad=oyaw,
        labels=labels.astype(np.int32),
        source={"loader": "semantic", "files": _files(legend_path, image),
                "classes": {str(i): {"name": n, "traversable": t, **({"render": renders[i]} if i in renders else {})}
                            for i, (n, t) in sorted(ids.items())}},
    )


MAX_RENDER_HEIGHT_M = 1000.0  # taller than any building: a larger value is a unit mistake


def _render_entry(path: Path, where: str, rec: Any) -> dict[str, Any]:
    """A legend class's `render: {rgb: [r, g, b], height_m: h}` checked: every problem in one `MapError`."""
    if not isinstance(rec, dict) or not rec:
        raise MapError(path, where, f"{show(rec)} is not a mapping with rgb and/or height_m",
                       "write render: {rgb: [r, g, b], height_m: h}")
    problems = [f"unknown key '{k}'" for k in rec if k not in ("rgb", "height_m")]
    out: dict[str, Any] = {}
    if "rgb" in rec:
        col = rec["rgb"]
        if isinstance(col, list) and len(col) == 3 and all(isinstance(v, int) and not isinstance(v, bool) and 0 <= v <= 255
                                                           for v in col):
            out["rgb"] = [int(v) for v in col]
        else:
            problems.append(f"rgb {show(col)} is not [r, g, b] in 0..255")
    if "height_m" in rec:
        h = rec["height_m"]
        if isinstance(h, (int, float)) and not isinstance(h, bool) and math.isfinite(h) and 0 <= h <= MAX_RENDER_HEIGHT_M:
            out["height_m"] = float(h)
        else:
            problems.append(f"height_m {show(h)} is not a number of metres in [0, {MAX_RENDER_HEIGHT_M:g}]")
    if problems:
        raise MapError(path, where, "; ".join(problems), "write render: {rgb: [r, g, b], height_m: h} (height 0: flat)")
    return out


MESH_MAP_SUFFIXES = (".ply", ".obj", ".glb", ".gltf")
MESH_MAP_RESOLUTION_M = 0.1  # cells of the occupancy map derived from a mesh


def load_map(path: Path, *, movingai_resolution_m: float = 1.0, limits: MapLimits = DEFAULT_LIMITS) -> OccupancyMap:
    """Any supported map by its file: `.map` MovingAI; `.yaml/.yml/.json` a map_server YAML, or a semantic
    legend when it lists `classes`; a mesh (`.ply .obj .glb .gltf`, with its optional sidecar YAML): the
    occupancy map derived from it by `scene.occupancy_from_scene` at `MESH_MAP_RESOLUTION_M`. Maps outside
    `limits` are refused (`MapError`); a mesh that cannot be read is a `SceneError`."""
    path = Path(path)
    if path.suffix.lower() in MESH_MAP_SUFFIXES:
        from .scene import load_mesh_scene, occupancy_from_scene  # lazy: scene imports this module

        return occupancy_from_scene(load_mesh_scene(path), MESH_MAP_RESOLUTION_M, limits=limits)
    if path.suffix == ".map":
        return load_movingai(path, movingai_resolution_m, limits=limits)
    if path.suffix in (".yaml", ".yml", ".json"):
        return load_semantic(path, limits=limits) if "classes" in _yaml(path) else load_ros_map(path, limits=limits)
    raise MapError(path, None, f"unknown map format '{path.suffix}'",
                   "give a map_server .yaml, a semantic legend .yaml/.json, a MovingAI .map, or a mesh .ply/.obj/.glb/.gltf")
