"""Human traversability polygons: LabelMe JSON, COCO segmentation polygons and CVAT XML, read, mapped to
the appendix A.2 label names, moved into the schema's pixel convention and checked, every problem at once.

    files = find_annotation_files([path])                 [(format, file, shown name)]
    images, problems = read_annotations(files)            per-image polygons as the tools wrote them
    polygons, problems = check_image(image, width, height, max_vertices)   (check_images: many at once)
    label = canonical_label("Zebra crossing")             "crosswalk" (None: unknown)
    record = labelme_with_polygons(record, [(label, xy_px)])   the other way: schema pixels -> LabelMe

Formats, and how a path is read (`find_annotation_files`):
  * LabelMe 5 (a folder of `*.json`, one per image, or one such file; a select-frames task folder is
    read through its `labelme/`): `shapes[i]` with `shape_type` "polygon" (missing: polygon, as LabelMe
    3 wrote) and `points` [[x, y], ...]; the image by `imagePath`'s file stem (else the JSON's stem), its
    size `imageWidth` x `imageHeight`.
  * COCO (one `.json` with `images`, `annotations`, `categories`): `segmentation` as polygons
    [[x1, y1, x2, y2, ...], ...] (RLE masks are not polygons: a problem); the image by `file_name`'s
    stem, its size `width` x `height`, the label by `category_id`'s category `name`.
  * CVAT for images 1.1 (one `.xml`): `<image name width height>` holding `<polygon label points=
    "x1,y1;x2,y2;...">`; other shapes (box, polyline, points, mask, ...) are problems, `<tag>`s are
    ignored; "CVAT for video" (`<track>`) is refused with a hint.

Coordinates. The schema (`sample.traversability.v1`) stores OpenCV's convention: integer coordinates at
pixel centres, pixel (0, 0) spans [-0.5, 0.5). The three tools count from the image's top-left *corner*:
pixel (0, 0) spans [0, 1), its centre is (0.5, 0.5), the image is [0, W] x [0, H]. So every vertex is
shifted by -0.5 px in x and y on import (`TOOL_TO_OPENCV_PX`). Evidence, per format:
  * LabelMe: the canvas maps a click to image coordinates as `pos / scale - offset` in Qt's painter
    coordinates, where the pixmap is drawn from (0, 0) and pixel k covers [k, k + 1); vertices are
    clamped to [0, W - 1] (`Canvas.outOfPixmap`; older releases [0, W]). labelme2coco copies the points
    unchanged into COCO, i.e. LabelMe and COCO share one convention.
  * COCO: cocoapi's own rasteriser (`maskApi.c rleFrPoly`) samples mask column i at polygon x = i + 0.5
    (`xd = (u + .5) / scale - .5` kept only at integers), and `rleToBbox` gives a mask filling columns
    0..W-1 the box [0, 0, W, H]; detectron2/fvcore, which read COCO polygons, state "coordinates inside
    an image of shape (H, W) are in range [0, W] or [0, H]" and are not pixel indices.
  * CVAT: the canvas clamps polygon points to [0, W] x [0, H] (`drawHandler.getFinalPolyshapeCoordinates`),
    and users see the bottom-right corner of a 1920x1080 image at (1920, 1080) (cvat-ai/cvat#9973): the
    corner convention, like COCO's (CVAT exports COCO with the same numbers).
A vertex on the image's outer edge thus lands on -0.5 or W - 0.5, inside the checked bounds; the
checker allows a further 0.5 px (`io.polygons.BOUNDS_TOLERANCE_PX`).

Labels are matched case-insensitively, spaces and hyphens read as underscores, against the schema's
label list (`sim.traversability.KNOWN_LABELS`: "traversable", "non_traversable" and appendix A.2's
surface names) and a few documented aliases (`LABEL_ALIASES`); anything else is an `unknown_class`
problem. A polygon is stored open, without repeated consecutive vertices (`io.polygons.open_ring`).
"""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import SocnavError
from ..io.polygons import open_ring, polygon_issues, polygons_ok
from ..sim.traversability import KNOWN_LABELS

FORMATS = ("labelme", "coco", "cvat")
TOOL_TO_OPENCV_PX = -0.5  # added to x and y: corner-origin tool coordinates -> pixel-centre coordinates
DECIMALS = 3  # stored vertex precision (1/1000 px): what is stored is what is checked
# Names annotators use for the schema's labels (after lower-casing, spaces and hyphens -> "_").
LABEL_ALIASES: dict[str, str] = {
    "walkable": "traversable", "traversable_region": "traversable", "socially_traversable": "traversable",
    "not_traversable": "non_traversable", "nontraversable": "non_traversable", "untraversable": "non_traversable",
    "non_walkable": "non_traversable", "not_walkable": "non_traversable",
    "pavement": "sidewalk", "zebra_crossing": "crosswalk", "pedestrian_crossing": "crosswalk",
    "trail": "park_trail", "steps": "stairs", "grass": "lawn", "cycle_lane": "bike_lane", "bicycle_lane": "bike_lane",
}
# Problems that concern one polygon (the others concern a file or an image).
POLYGON_CODES = ("unknown_class", "not_a_polygon", "bad_points", "not_finite", "too_few_vertices", "too_many_vertices",
                 "outside_image", "zero_area", "self_intersection", "closed_twice")
_KNOWN = frozenset(KNOWN_LABELS)


class AnnotationError(SocnavError):
    """An annotation input cannot be read at all: missing, of no known format, or a task folder's
    frames.json is malformed. (One malformed file among many is a counted skip, not this error.)"""

    code = "bad_annotation"


@dataclass(frozen=True)
class Problem:
    """One problem of an annotation input: the file, the image, the polygon (index in its image, in
    file order) where it applies, a stable reason `code` and the message."""

    file: str
    image: str | None
    polygon: int | None
    code: str
    message: str

    def __str__(self) -> str:
        where = self.file + (f" [{self.image}]" if self.image else "")
        where += f" polygon {self.polygon}" if self.polygon is not None else ""
        return f"{where}: {self.code}: {self.message}"

    def as_dict(self) -> dict[str, Any]:
        return {"file": self.file, "image": self.image, "polygon": self.polygon, "code": self.code, "message": self.message}


@dataclass(frozen=True)
class RawPolygon:
    """One shape as the tool wrote it: its label, its vertices in the tool's corner-origin pixels ([N, 2];
    None when they could not be read, `problem` says why) and where it is in the file."""

    label: str
    xy_tool_px: np.ndarray | None
    where: str  # e.g. "shapes[3]", "annotation id 17 polygon 0", "polygon 2"
    problem: tuple[str, str] | None = None  # (code, message) found while reading


@dataclass(frozen=True)
class ImageAnnotations:
    """The polygons of one image in one annotation file."""

    format: str  # labelme | coco | cvat
    file: str  # the annotation file, as shown in problems
    image: str  # the frame id: the image file's stem
    width: int | None  # the size the file states, where it does
    height: int | None
    polygons: tuple[RawPolygon, ...] = field(default_factory=tuple)


@dataclass(frozen=True)
class CheckedPolygon:
    """A usable polygon: its schema label and open [N, 2] float64 vertices in pixel-centre coordinates."""

    label: str
    xy_px: np.ndarray


def canonical_label(name: object) -> str | None:
    """The schema label of an annotator's label name, or None when it names no known class."""
    if not isinstance(name, str):
        return None
    key = name.strip().lower().replace(" ", "_").replace("-", "_")
    key = LABEL_ALIASES.get(key, key)
    return key if key in _KNOWN else None


def to_opencv_px(xy_tool_px: np.ndarray) -> np.ndarray:
    """Corner-origin tool coordinates (LabelMe, COCO, CVAT) -> the schema's pixel-centre coordinates,
    rounded to `DECIMALS`: (0, 0) -> (-0.5, -0.5), (W, H) -> (W - 0.5, H - 0.5)."""
    return np.round(np.asarray(xy_tool_px, dtype=np.float64) + TOOL_TO_OPENCV_PX, DECIMALS) + 0.0  # no -0.0


def labelme_with_polygons(record: dict[str, Any], polygons: Iterable[tuple[str, np.ndarray]]) -> dict[str, Any]:
    """A LabelMe record (e.g. a task's empty `labelme/{frame_id}.json`) with these polygons as its shapes:
    (label, [N, 2] vertices in the schema's pixel centres), written in LabelMe's corner-origin pixels
    (+0.5 px, the inverse of the import's shift). For pre-annotations (auto labels a person corrects)
    and the demo."""
    shapes = []
    for label, xy in polygons:
        tool = np.round(np.asarray(xy, dtype=np.float64).reshape(-1, 2) - TOOL_TO_OPENCV_PX, DECIMALS) + 0.0
        shapes.append({"label": label, "points": tool.tolist(), "group_id": None, "description": "",
                       "shape_type": "polygon", "flags": {}, "mask": None})
    return {**record, "shapes": shapes}


# ---------------------------------------------------------------------------------------------- finding


def find_annotation_files(paths: Iterable[Path]) -> list[tuple[str, Path, str]]:
    """(format, file, shown name) of every annotation file under `paths`, sorted by shown name.

    A `.xml` file is CVAT; a `.json` file COCO when it holds `images` and `annotations`, else LabelMe; a
    folder every `*.json` below it as LabelMe (a select-frames task folder, with `frames.json` and
    `labelme/`: its `labelme/` folder), but for names starting with "." or "_" (stamps, manifests).
    Shown names are relative to the folder given (a file: its name), so problems and manifests hold no
    absolute paths. Raises `AnnotationError` for a path that does not
    exist or a folder with no annotation file.
    """
    out: list[tuple[str, Path, str]] = []
    for p in map(Path, paths):
        if p.is_dir():
            root = p / "labelme" if (p / "frames.json").is_file() and (p / "labelme").is_dir() else p
            files = sorted(f for f in root.rglob("*.json")
                           if not any(part.startswith((".", "_")) for part in f.relative_to(root).parts))
            if not files:
                raise AnnotationError(p, None, "no *.json annotation file in this folder",
                                      "point at a LabelMe folder, a COCO .json or a CVAT .xml")
            out += [("labelme", f, f"{p.name}/{f.relative_to(p).as_posix()}") for f in files]
        elif p.is_file():
            out.append((_file_format(p), p, p.name))
        else:
            raise AnnotationError(p, None, "no such file or folder")
    return sorted(out, key=lambda t: t[2])


def _file_format(path: Path) -> str:
    if path.suffix.lower() == ".xml":
        return "cvat"
    if path.suffix.lower() != ".json":
        raise AnnotationError(path, None, f"'{path.suffix}' is not an annotation format read here",
                              "LabelMe .json (or a folder of them), COCO .json, CVAT for images 1.1 .xml")
    try:  # a cheap look at the top-level keys; a malformed file is reported when it is read
        head = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError):
        return "labelme"
    return "coco" if isinstance(head, dict) and "images" in head and "annotations" in head else "labelme"


# ---------------------------------------------------------------------------------------------- reading


def read_annotations(files: list[tuple[str, Path, str]]) -> tuple[list[ImageAnnotations], list[Problem]]:
    """Every image's polygons from `files` (`find_annotation_files`), and the problems of files that
    cannot be read (`malformed_annotation`, one per file, naming what is wrong and where)."""
    images: list[ImageAnnotations] = []
    problems: list[Problem] = []
    readers = {"labelme": _read_labelme, "coco": _read_coco, "cvat": _read_cvat}
    for fmt, path, shown in files:
        try:
            images += readers[fmt](path, shown)
        except _Malformed as exc:
            problems.append(Problem(shown, None, None, "malformed_annotation", str(exc)))
    return images, problems


class _Malformed(Exception):
    """A file that is not what its format says (the caller records it as a problem)."""


def _load_json(path: Path) -> Any:
    try:
        return json.loads(path.read_bytes().decode("utf-8"))
    except OSError as exc:
        raise _Malformed(f"cannot read: {exc.strerror or exc}") from exc
    except UnicodeDecodeError as exc:
        raise _Malformed(f"not UTF-8 text (byte {exc.start}): is this a JSON file?") from exc
    except json.JSONDecodeError as exc:
        raise _Malformed(f"invalid JSON at line {exc.lineno} column {exc.colno}: {exc.msg}") from exc


def _size(rec: dict[str, Any], wkey: str, hkey: str) -> tuple[int | None, int | None]:
    w, h = rec.get(wkey), rec.get(hkey)
    ok = all(isinstance(v, int) and not isinstance(v, bool) and v > 0 for v in (w, h))
    return (w, h) if ok else (None, None)


def _points(value: Any, where: str) -> tuple[np.ndarray | None, tuple[str, str] | None]:
    """[[x, y], ...] (numbers) -> [N, 2] float64, or (None, problem)."""
    try:
        arr = np.asarray(value)
        if isinstance(value, list) and not value:
            return np.zeros((0, 2)), None  # no vertex: too few, said by the checker
        if arr.dtype.kind not in "iuf" or arr.ndim != 2 or arr.shape[1] != 2:
            raise ValueError
    except (TypeError, ValueError):
        return None, ("bad_points", f"{where}: points are not a list of [x, y] numbers")
    return arr.astype(np.float64), None


def _read_labelme(path: Path, shown: str) -> list[ImageAnnotations]:
    rec = _load_json(path)
    if not isinstance(rec, dict) or not isinstance(rec.get("shapes"), list):
        raise _Malformed("not a LabelMe file: no 'shapes' list")
    image_path = rec.get("imagePath")
    stem = Path(str(image_path).replace("\\", "/")).stem if isinstance(image_path, str) and image_path else path.stem
    polygons = []
    for i, shape in enumerate(rec["shapes"]):
        where = f"shapes[{i}]"
        if not isinstance(shape, dict):
            polygons.append(RawPolygon("", None, where, ("bad_points", f"{where} is not an object")))
            continue
        label = shape.get("label") if isinstance(shape.get("label"), str) else ""
        kind = shape.get("shape_type") or "polygon"
        if kind != "polygon":
            polygons.append(RawPolygon(label, None, where, ("not_a_polygon", f"{where} is a {kind}, not a polygon")))
            continue
        pts, problem = _points(shape.get("points"), where)
        polygons.append(RawPolygon(label, pts, where, problem))
    w, h = _size(rec, "imageWidth", "imageHeight")
    return [ImageAnnotations("labelme", shown, stem, w, h, tuple(polygons))]


def _read_coco(path: Path, shown: str) -> list[ImageAnnotations]:
    rec = _load_json(path)
    if not isinstance(rec, dict) or not all(isinstance(rec.get(k), list) for k in ("images", "annotations")):
        raise _Malformed("not a COCO file: 'images' and 'annotations' must be lists")
    cats = {c["id"]: c.get("name") for c in rec.get("categories") or [] if isinstance(c, dict) and isinstance(c.get("id"), int)}
    order: list[int] = []
    info: dict[int, tuple[str, int | None, int | None]] = {}
    for k, img in enumerate(rec["images"]):
        if not isinstance(img, dict) or not isinstance(img.get("id"), int) or not isinstance(img.get("file_name"), str):
            raise _Malformed(f"images[{k}] needs an integer 'id' and a 'file_name'")
        if img["id"] in info:
            raise _Malformed(f"images[{k}]: id {img['id']} listed twice")
        info[img["id"]] = (Path(img["file_name"].replace("\\", "/")).stem, *_size(img, "width", "height"))
        order.append(img["id"])
    polys: dict[int, list[RawPolygon]] = {i: [] for i in order}
    for k, ann in enumerate(rec["annotations"]):
        if not isinstance(ann, dict) or not isinstance(ann.get("image_id"), int) or ann["image_id"] not in info:
            raise _Malformed(f"annotations[{k}]: 'image_id' {ann.get('image_id') if isinstance(ann, dict) else None!r} "
                             "is not in 'images'")
        name = cats.get(ann["category_id"]) if isinstance(ann.get("category_id"), int) else None
        label = name if isinstance(name, str) else f"category_id {ann.get('category_id')!r}"
        where = f"annotation id {ann.get('id', k)}"
        seg = ann.get("segmentation")
        if not isinstance(seg, list):
            what = "an RLE mask" if isinstance(seg, dict) else "missing"
            problem = ("not_a_polygon", f"{where}: segmentation is {what}, not polygons")
            polys[ann["image_id"]].append(RawPolygon(label, None, where, problem))
            continue
        for j, flat in enumerate(seg):
            w = f"{where} polygon {j}"
            try:
                vals = np.asarray(flat, dtype=np.float64)
                if vals.ndim != 1 or vals.size % 2:
                    raise ValueError
                polys[ann["image_id"]].append(RawPolygon(label, vals.reshape(-1, 2), w))
            except (TypeError, ValueError):
                problem = ("bad_points", f"{w}: not a flat list of an even number of coordinates")
                polys[ann["image_id"]].append(RawPolygon(label, None, w, problem))
    return [ImageAnnotations("coco", shown, info[i][0], info[i][1], info[i][2], tuple(polys[i])) for i in order]


_CVAT_SHAPES = ("box", "polyline", "points", "ellipse", "mask", "cuboid", "skeleton", "polygon")


def _read_cvat(path: Path, shown: str) -> list[ImageAnnotations]:
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise _Malformed(f"cannot read: {exc.strerror or exc}") from exc
    if b"<!DOCTYPE" in data[:4096] or b"<!ENTITY" in data:
        raise _Malformed("has a DOCTYPE or entity declarations, which CVAT never writes: not read")
    try:
        root = ET.fromstring(data)
    except ET.ParseError as exc:
        line, col = exc.position
        raise _Malformed(f"invalid XML at line {line} column {col}") from exc
    if root.tag != "annotations":
        raise _Malformed(f"root element <{root.tag}>, expected <annotations> (CVAT for images 1.1)")
    if root.find("track") is not None:
        raise _Malformed("holds <track> elements: this is 'CVAT for video 1.1'; export 'CVAT for images 1.1'")
    out = []
    for k, img in enumerate(root.iter("image")):
        name = img.get("name")
        if not name:
            raise _Malformed(f"<image> {k} has no name")
        try:
            w, h = int(img.get("width", "")), int(img.get("height", ""))
        except ValueError:
            w = h = None
        polygons = []
        for shape in [e for e in img if e.tag in _CVAT_SHAPES]:
            where = f"<{shape.tag}> {len(polygons)}"
            label = shape.get("label", "")
            if shape.tag != "polygon":
                polygons.append(RawPolygon(label, None, where, ("not_a_polygon", f"{where} is a {shape.tag}, not a polygon")))
                continue
            try:
                pairs = [p for p in shape.get("points", "").split(";") if p.strip()]
                pts = np.array([[float(v) for v in pair.split(",")] for pair in pairs], dtype=np.float64).reshape(-1, 2)
                polygons.append(RawPolygon(label, pts, where))
            except ValueError:
                polygons.append(RawPolygon(label, None, where, ("bad_points", f"{where}: points are not 'x1,y1;x2,y2;...'")))
        out.append(ImageAnnotations("cvat", shown, Path(name.replace("\\", "/")).stem, w, h, tuple(polygons)))
    return out


# ---------------------------------------------------------------------------------------------- checking


def check_image(ann: ImageAnnotations, width: int, height: int,
                max_vertices: int) -> tuple[list[CheckedPolygon | None], list[Problem]]:
    """Each polygon of one image, checked in the schema's convention: [CheckedPolygon, or None where it
    has problems] in file order, and every problem (file, image, polygon index, code, message).

    Checks: a known label (`canonical_label`), a polygon shape, readable points, then on the converted,
    rounded, open ring everything `io.polygons.polygon_issues` checks (3..`max_vertices` distinct vertices,
    finite, inside the `width` x `height` image, non-zero area, simple).
    """
    return check_images([(ann, width, height)], max_vertices)[0]


def check_images(items: list[tuple[ImageAnnotations, int, int]],
                 max_vertices: int) -> list[tuple[list[CheckedPolygon | None], list[Problem]]]:
    """`check_image` for many (image, width, height) at once: one vectorised shapely pass over every
    polygon (`io.polygons.polygons_ok`), the per-polygon checker (which says what is wrong) only where
    that pass fails."""
    rings: list[np.ndarray] = []
    sizes: list[tuple[int, int]] = []
    out: list[tuple[list[CheckedPolygon | None], list[Problem]]] = []
    for ann, width, height in items:
        checked: list[CheckedPolygon | None] = []
        problems: list[Problem] = []
        for i, raw in enumerate(ann.polygons):
            label = canonical_label(raw.label)
            issues: list[tuple[str, str]] = []
            if label is None:
                issues.append(("unknown_class", f"{raw.where}: unknown class {raw.label!r} (known: traversable, "
                               "non_traversable and appendix A.2's surface names, e.g. sidewalk, crosswalk, road, lawn)"))
            if raw.problem is not None:
                issues.append(raw.problem)
            ring = open_ring(to_opencv_px(raw.xy_tool_px)) if raw.xy_tool_px is not None else np.zeros((0, 2))
            rings.append(ring)
            sizes.append((width, height))
            checked.append(CheckedPolygon(label, ring) if label is not None and not issues else None)
            problems += [Problem(ann.file, ann.image, i, code, msg) for code, msg in issues]
        out.append((checked, problems))
    fine = _screen(rings, sizes, max_vertices)
    k = 0
    for (ann, width, height), (checked, problems) in zip(items, out, strict=True):
        for i, raw in enumerate(ann.polygons):
            if not fine[k] and raw.xy_tool_px is not None:
                for code, msg in polygon_issues(rings[k], width, height, max_vertices):
                    problems.append(Problem(ann.file, ann.image, i, code, f"{raw.where}: {msg}"))
                checked[i] = None
            k += 1
        problems.sort(key=lambda p: (p.polygon if p.polygon is not None else -1))
    return out


def _screen(rings: list[np.ndarray], sizes: list[tuple[int, int]], max_vertices: int) -> np.ndarray:
    """[P] bool: `io.polygons.polygons_ok` over every ring in one pass (messages are only made for failures)."""
    if not rings:
        return np.zeros(0, dtype=bool)
    n = np.array([len(r) for r in rings], dtype=np.int64)
    offsets = np.concatenate([[0], np.cumsum(n)])
    xy = np.concatenate(rings).reshape(-1, 2) if n.sum() else np.zeros((0, 2))
    wh = np.asarray(sizes, dtype=np.int64).reshape(-1, 2)
    return polygons_ok(xy, offsets, wh[:, 0], wh[:, 1], max_vertices)
