"""import_polygons: LabelMe, COCO and CVAT read with their -0.5 px shift, every problem reported at once
with file and polygon index, bad inputs counted as skips, and the round trip select-frames -> annotate ->
import -> validate."""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from pipelines import import_polygons, label_traversability, select_frames
from socnav_data.cog.annotations import (
    AnnotationError,
    canonical_label,
    check_image,
    find_annotation_files,
    read_annotations,
    to_opencv_px,
)
from socnav_data.cog.selection import SelectSpec, TaskError, read_frames_index
from socnav_data.errors import ConfigError, NoSamplesError, UnsafeOutputError
from socnav_data.io.polygons import polygon_issues, polygon_problems, shapely_validity
from socnav_data.schemas import arrow_schema
from socnav_data.validate import validate
from tests.test_select_frames import H, W, scene, write_frames_episode

ROOT = Path(__file__).resolve().parents[1]
CFG = import_polygons.PRESETS["default"]
SQUARE = [[10, 10], [40, 10], [40, 40], [10, 40]]  # tool coordinates (corner origin)
SQUARE_PX = [[9.5, 9.5], [39.5, 9.5], [39.5, 39.5], [9.5, 39.5]]  # the schema's pixel centres


@pytest.fixture(scope="module")
def task(tmp_path_factory) -> Path:
    """A select-frames task of 8 frames from 4 recordings (read-only: copy before annotating in it)."""
    root = tmp_path_factory.mktemp("import")
    for r in range(4):
        write_frames_episode(root / "episodes", f"walk_{r}", f"rec_{r}", [scene(10 * r + i) for i in range(2)], step_s=5.0)
    cfg = replace(select_frames.PRESETS["default"], select=SelectSpec(min_gap_s=1.0))
    select_frames.run(cfg, [root / "episodes"], root / "task", progress=False)
    assert len(read_frames_index(root / "task")) == 8
    return root / "task"


def labelme(path: Path, frame: str, shapes: list[dict], w: int = W, h: int = H) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"version": "5.5.0", "flags": {}, "shapes": shapes, "imagePath": f"../images/{frame}.jpg",
                                "imageData": None, "imageHeight": h, "imageWidth": w}))
    return path


def shape(label: str, points, shape_type: str = "polygon") -> dict:
    return {"label": label, "points": points, "group_id": None, "description": "", "shape_type": shape_type, "flags": {}}


def coco(path: Path, images: list[tuple[str, list[tuple[str, list[list[float]]]]]], w: int = W, h: int = H) -> Path:
    """images: [(frame id, [(category name, segmentation polygons)])]."""
    names = ["sidewalk", "road", "crosswalk", "bogus"]
    rec = {"images": [], "annotations": [], "categories": [{"id": k + 1, "name": n} for k, n in enumerate(names)]}
    for i, (fid, anns) in enumerate(images):
        rec["images"].append({"id": i + 1, "file_name": f"images/{fid}.jpg", "width": w, "height": h})
        for name, seg in anns:
            rec["annotations"].append({"id": len(rec["annotations"]) + 1, "image_id": i + 1, "iscrowd": 0,
                                       "category_id": names.index(name) + 1, "segmentation": seg})
    path.write_text(json.dumps(rec))
    return path


def cvat(path: Path, images: list[tuple[str, list[tuple[str, str, str]]]], w: int = W, h: int = H) -> Path:
    """images: [(frame id, [(element, label, points)])]."""
    body = "".join(f'  <image id="{i}" name="{fid}.jpg" width="{w}" height="{h}">\n'
                   + "".join(f'    <{el} label="{lab}" source="manual" occluded="0" points="{pts}" z_order="0"/>\n'
                             for el, lab, pts in shapes) + "  </image>\n"
                   for i, (fid, shapes) in enumerate(images))
    path.write_text(f'<?xml version="1.0" encoding="utf-8"?>\n<annotations>\n  <version>1.1</version>\n{body}</annotations>\n')
    return path


def rows(out: Path) -> dict[str, dict]:
    return {r["key"]: r for f in sorted(out.rglob("*.parquet")) for r in pq.read_table(f).to_pylist()}


def frame_ids(task: Path) -> list[str]:
    return sorted(read_frames_index(task))


# ------------------------------------------------------------------------------------------- formats


def test_labelme_shift_and_open_ring(task, tmp_path):
    f0, f1 = frame_ids(task)[:2]
    labelme(tmp_path / "ann" / f"{f0}.json", f0, [shape("Sidewalk", [*SQUARE, SQUARE[0]]),  # closed: normalised
                                                  shape("road", [[0, 0], [W, 0], [W, 5], [0, 5]])])  # the image's top edge
    labelme(tmp_path / "ann" / f"{f1}.json", f1, [shape("non-traversable", [[0, H], [W, H], [W / 2, H / 2]])])
    res = import_polygons.run(CFG, [tmp_path / "ann"], task, tmp_path / "out")
    got = rows(tmp_path / "out")
    r0 = got[f"{f0.rsplit('_', 1)[0]}/{int(f0.rsplit('_', 1)[1]):06d}"]
    assert r0["polygon_label"] == ["sidewalk", "road"] and r0["label_source"] == "labelme" and r0["mask_iou"] is None
    assert r0["polygon_xy_px"][0] == SQUARE_PX
    assert r0["polygon_xy_px"][1] == [[-0.5, -0.5], [W - 0.5, -0.5], [W - 0.5, 4.5], [-0.5, 4.5]]  # outer pixel edges
    r1 = next(r for k, r in got.items() if k != r0["key"])
    assert r1["polygon_label"] == ["non_traversable"]
    assert r1["polygon_xy_px"] == [[[-0.5, H - 0.5], [W - 0.5, H - 0.5], [W / 2 - 0.5, H / 2 - 0.5]]]
    assert res.counts["total"] == 2
    assert res.manifest["stats"]["polygons_by_class"] == {"non_traversable": 1, "road": 1, "sidewalk": 1}
    assert sum(s["code"] == "no_polygons" for s in res.manifest["skipped"]) == 0  # only these two files were given
    assert validate(tmp_path / "out", progress=False).ok


def test_coco_shift_categories_and_parts(task, tmp_path):
    f0, f1, f2 = frame_ids(task)[:3]
    flat = [v for p in SQUARE for v in p]
    path = coco(tmp_path / "coco.json", [(f0, [("sidewalk", [flat]), ("road", [[0, 0, 20, 0, 20, 5], [30, 30, 50, 30, 50, 50]])]),
                                         (f1, [("crosswalk", [flat + flat[:2]])]), (f2, [])])
    res = import_polygons.run(CFG, [path], task, tmp_path / "out")
    got = sorted(rows(tmp_path / "out").values(), key=lambda r: r["key"])
    assert [r["polygon_label"] for r in got] == [["sidewalk", "road", "road"], ["crosswalk"]]
    assert got[0]["polygon_xy_px"][0] == SQUARE_PX and got[1]["polygon_xy_px"][0] == SQUARE_PX
    assert got[0]["polygon_xy_px"][1] == [[-0.5, -0.5], [19.5, -0.5], [19.5, 4.5]]
    assert {r["label_source"] for r in got} == {"coco"}
    assert [s["code"] for s in res.manifest["skipped"]] == ["no_polygons"]  # f2 has no annotation
    assert validate(tmp_path / "out", progress=False).ok


def test_cvat_shift_and_other_shapes(task, tmp_path):
    f0, f1 = frame_ids(task)[:2]
    path = cvat(tmp_path / "ann.xml", [(f0, [("polygon", "sidewalk", "10.00,10.00;40.00,10.00;40.00,40.00;10.00,40.00")]),
                                       (f1, [("polygon", "plaza", f"0,0;{W},0;{W},{H};0,{H}"), ("box", "road", "")])])
    res = import_polygons.run(CFG, [path], task, tmp_path / "out")
    got = list(rows(tmp_path / "out").values())
    assert len(got) == 1 and got[0]["polygon_xy_px"] == [SQUARE_PX] and got[0]["label_source"] == "cvat"
    (skip,) = res.manifest["skipped"]
    assert skip["code"] == "bad_polygon" and "polygon 1: not_a_polygon: <box> 1 is a box" in skip["reason"]
    # with --drop-bad-polygons the frame is kept with its full-image plaza (CVAT's (W, H) corner -> W - 0.5)
    res = import_polygons.run(replace(CFG, drop_bad_polygons=True), [path], task, tmp_path / "lenient")
    got = {r["polygon_label"][0]: r for r in rows(tmp_path / "lenient").values()}
    assert got["plaza"]["polygon_xy_px"][0] == [[-0.5, -0.5], [W - 0.5, -0.5], [W - 0.5, H - 0.5], [-0.5, H - 0.5]]
    assert res.manifest["stats"]["polygons_dropped"] == 1 and res.counts["total"] == 2
    assert validate(tmp_path / "lenient", progress=False).ok


def test_format_detection_and_label_names(task, tmp_path):
    f0 = frame_ids(task)[0]
    labelme(tmp_path / "lm" / "a.json", f0, [])
    coco(tmp_path / "c.json", [])
    cvat(tmp_path / "v.xml", [])
    found = find_annotation_files([tmp_path / "lm", tmp_path / "c.json", tmp_path / "v.xml", task])
    first = f"task/labelme/{frame_ids(task)[0]}.json"
    assert [(fmt, shown) for fmt, _, shown in found][:3] == [("coco", "c.json"), ("labelme", "lm/a.json"), ("labelme", first)]
    assert {fmt for fmt, _, _ in found} == {"coco", "labelme", "cvat"} and len(found) == 3 + 8
    assert [canonical_label(n) for n in ("Side Walk", "SIDEWALK", "zebra crossing", "Non-Traversable", "stairs", "lawnn", 3)] \
        == [None, "sidewalk", "crosswalk", "non_traversable", "stairs", None, None]
    with pytest.raises(AnnotationError, match="no such file"):
        find_annotation_files([tmp_path / "nowhere"])
    (tmp_path / "notes.txt").write_text("x")
    with pytest.raises(AnnotationError, match="not an annotation format"):
        find_annotation_files([tmp_path / "notes.txt"])


def test_to_opencv_numbers():
    assert to_opencv_px(np.array([[0.0, 0.0], [1.0, 1.0], [224.0, 160.0], [10.25, 3.75]])).tolist() == \
        [[-0.5, -0.5], [0.5, 0.5], [223.5, 159.5], [9.75, 3.25]]


# ------------------------------------------------------------------------------------------- problems


def test_every_problem_of_a_file_at_once(task, tmp_path):
    f0, f1 = frame_ids(task)[:2]
    bad = [
        shape("sidewalk", SQUARE),  # 0: fine
        shape("sidewalk", [[10, 10], [40, 40], [40, 10], [10, 40]]),  # 1: bow-tie
        shape("road", [[0, 0], [10, 10], [20, 20]]),  # 2: zero area (collinear)
        shape("plaza", [[10, 10], [W + 5, 10], [W + 5, 30]]),  # 3: outside the image
        shape("lawn", [[1, 1], [5, 5]]),  # 4: too few vertices
        shape("grass_verge", SQUARE),  # 5: unknown class
        shape("sidewalk", [[40 + 15 * np.cos(a), 30 + 15 * np.sin(a)] for a in np.linspace(0, 6, 12)]),  # 6: 12 > 8
        shape("sidewalk", [[1, 1], [5, 1], [5, 5]], "rectangle"),  # 7: not a polygon
        shape("road", [["a", 1], [2, 2], [3, 1]]),  # 8: unreadable points
    ]
    labelme(tmp_path / "ann" / f"{f0}.json", f0, bad)
    labelme(tmp_path / "ann" / f"{f1}.json", f1, [shape("sidewalk", SQUARE)])
    res = import_polygons.run(replace(CFG, max_vertices=8), [tmp_path / "ann"], task, tmp_path / "out")
    probs = res.manifest["stats"]["problems"]
    by_index = {}
    for p in probs:
        assert p["file"] == f"ann/{f0}.json" and p["image"] == f0
        by_index.setdefault(p["polygon"], []).append(p["code"])
    assert by_index == {1: ["self_intersection"], 2: ["zero_area"], 3: ["outside_image"], 4: ["too_few_vertices"],
                        5: ["unknown_class"], 6: ["too_many_vertices"], 7: ["not_a_polygon"], 8: ["bad_points"]}
    bow_tie = next(p for p in probs if p["polygon"] == 1)["message"]
    assert bow_tie.startswith("shapes[1]: not simple: Self-intersection[24.5 24.5]")  # the crossing, in pixel centres
    assert "grass_verge" in next(p for p in probs if p["polygon"] == 5)["message"]
    (skip,) = res.manifest["skipped"]
    assert skip["code"] == "bad_polygon" and skip["item"] == f"ann/{f0}.json:{f0}" and skip["reason"].count("polygon ") >= 8
    assert res.counts["total"] == 1  # the other image is not lost
    assert res.manifest["stats"]["problems_by_reason"] == {c: 1 for c in ("bad_points", "not_a_polygon", "outside_image",
                                                                         "self_intersection", "too_few_vertices",
                                                                         "too_many_vertices", "unknown_class", "zero_area")}
    # --drop-bad-polygons: the image is kept with polygon 0 alone
    res = import_polygons.run(replace(CFG, max_vertices=8, drop_bad_polygons=True), [tmp_path / "ann"], task, tmp_path / "drop")
    assert res.counts["total"] == 2 and res.manifest["stats"]["polygons_dropped"] == 8
    assert validate(tmp_path / "drop", progress=False).ok


def test_malformed_files_are_named_and_the_rest_kept(task, tmp_path):
    f0, f1, f2, f3 = frame_ids(task)[:4]
    ann = tmp_path / "ann"
    labelme(ann / f"{f0}.json", f0, [shape("sidewalk", SQUARE)])
    (ann / "broken.json").write_text('{"shapes": [\n  {"label": "sidewalk",, }\n]}')
    (ann / "notlabelme.json").write_text('{"hello": 1}')
    cvat(tmp_path / "good.xml", [(f1, [("polygon", "sidewalk", "10,10;40,10;40,40")])])
    (tmp_path / "broken.xml").write_text('<?xml version="1.0"?>\n<annotations>\n  <image name="x.jpg">\n</annotations>\n')
    (tmp_path / "video.xml").write_text('<annotations><track id="0" label="x"/></annotations>')
    (tmp_path / "bomb.xml").write_text('<?xml version="1.0"?><!DOCTYPE a [<!ENTITY a "aaaa">]><annotations/>')
    coco(tmp_path / "c.json", [(f2, [("sidewalk", [[10, 10, 40, 10, 40]])])])  # an odd number of coordinates
    labelme(ann / f"{f3}.json", f3, [shape("sidewalk", SQUARE)], w=W * 2, h=H * 2)  # annotated on another size
    labelme(ann / "stranger.json", "not_a_task_frame_000001", [shape("sidewalk", SQUARE)])
    labelme(ann / "again.json", f0, [shape("sidewalk", SQUARE)])  # f0 twice
    inputs = [ann, *(tmp_path / n for n in ("good.xml", "broken.xml", "video.xml", "bomb.xml", "c.json"))]
    res = import_polygons.run(CFG, inputs, task, tmp_path / "out")
    skipped = {s["item"]: (s["code"], s["reason"]) for s in res.manifest["skipped"]}
    assert skipped["ann/broken.json"][0] == "malformed_annotation" and "line 2 column" in skipped["ann/broken.json"][1]
    assert skipped["ann/notlabelme.json"] == ("malformed_annotation", "not a LabelMe file: no 'shapes' list")
    assert skipped["broken.xml"][0] == "malformed_annotation" and "invalid XML at line 4" in skipped["broken.xml"][1]
    assert "CVAT for video" in skipped["video.xml"][1] and "DOCTYPE" in skipped["bomb.xml"][1]
    assert skipped[f"c.json:{f2}"][0] == "bad_polygon" and "bad_points" in skipped[f"c.json:{f2}"][1]
    assert skipped[f"ann/{f3}.json:{f3}"][0] == "size_mismatch"
    assert skipped["ann/stranger.json:not_a_task_frame_000001"][0] == "unknown_image"
    assert skipped[f"ann/{f0}.json:{f0}"][0] == "duplicate_image"  # again.json sorts first and is used
    assert res.counts["total"] == 2  # f0 (from again.json) and f1 (CVAT): nothing else lost
    assert validate(tmp_path / "out", progress=False).ok


def test_typed_errors(task, tmp_path):
    f0 = frame_ids(task)[0]
    labelme(tmp_path / "ann" / f"{f0}.json", f0, [shape("bogus", SQUARE)])
    with pytest.raises(NoSamplesError, match=r"bad_polygon=1.*unknown_class"):
        import_polygons.run(CFG, [tmp_path / "ann"], task, tmp_path / "out")
    assert not (tmp_path / "out").exists()
    (tmp_path / "no_task").mkdir()
    with pytest.raises(TaskError, match="frames.json"):
        import_polygons.run(CFG, [tmp_path / "ann"], tmp_path / "no_task", tmp_path / "out")
    with pytest.raises(AnnotationError, match="no such file"):
        import_polygons.run(CFG, [tmp_path / "missing"], task, tmp_path / "out")
    with pytest.raises(ConfigError, match="max_vertices"):
        replace(CFG, max_vertices=1000)
    with pytest.raises(UnsafeOutputError):
        import_polygons.run(CFG, [tmp_path / "ann"], task, task / "inside")


def test_polygon_issue_codes_match_the_validator_messages():
    bow_tie = [[0, 0], [10, 10], [10, 0], [0, 10]]
    for xy in (bow_tie, [[0, 0], [1, 1], [2, 2]], [[0, 0], [1, 0], [1, 1], [0, 0]], [[0, 0], [1, 1]]):
        issues = polygon_issues(np.array(xy, float), 20, 20, 256)
        assert [m for _, m in issues] == polygon_problems(np.array(xy, float), 20, 20, 256) and issues
    assert shapely_validity([np.array(SQUARE, float), np.array(bow_tie, float)]).tolist() == [True, False]
    assert shapely_validity([np.array(SQUARE, float)], vectorised=False).tolist() == [True]


def test_check_image_reports_in_file_order():
    images, probs = read_annotations([])
    assert images == [] and probs == []
    from socnav_data.cog.annotations import ImageAnnotations, RawPolygon

    ann = ImageAnnotations("labelme", "f.json", "x", W, H, (RawPolygon("bogus", np.array(SQUARE, float), "shapes[0]"),
                                                          RawPolygon("sidewalk", np.array(SQUARE, float) * 10, "shapes[1]")))
    checked, found = check_image(ann, W, H, 256)
    assert checked == [None, None] and [(p.polygon, p.code) for p in found] == [(0, "unknown_class"), (1, "outside_image")]
    assert str(found[1]).startswith("f.json [x] polygon 1: outside_image: shapes[1]: vertex")


# ------------------------------------------------------------------------------------------- round trip


def test_round_trip_select_annotate_import_validate(task, tmp_path):
    import shutil

    work = tmp_path / "task"
    shutil.copytree(task, work)
    for k, fid in enumerate(frame_ids(work)):
        rec = json.loads((work / "labelme" / f"{fid}.json").read_text())
        w, h = rec["imageWidth"], rec["imageHeight"]
        rec["shapes"] = [shape("sidewalk", [[0, h], [w, h], [0.6 * w, 0.5 * h], [0.4 * w, 0.5 * h]])]
        if k % 2:
            rec["shapes"].append(shape("person", [[0.45 * w, 0.7 * h], [0.55 * w, 0.7 * h], [0.5 * w, 0.9 * h]]))
        (work / "labelme" / f"{fid}.json").write_text(json.dumps(rec))
    res = import_polygons.run(CFG, [work], work, tmp_path / "out")  # the task folder itself: its labelme/
    report = validate(tmp_path / "out", progress=False)
    assert report.ok, report.problems[:5]
    assert res.counts["total"] == 8 == report.samples and not res.manifest["skipped"]
    assert res.counts["by_family"] == {"cog_traversability": 8} and res.counts["by_dataset"] == {"synthetic": 8}
    assert sum(res.counts["by_split"].values()) == 8
    frames = read_frames_index(work)
    for key, r in rows(tmp_path / "out").items():
        fid = f"{r['source_id']}_{r['source_frame_index']:06d}"
        f = frames[fid]
        assert key == f"{f['episode_id']}/{f['index']:06d}" and r["source_stamp_ns"] == f["stamp_ns"]
        assert r["recording_id"] == f["recording_id"] and r["image_jpeg"] == (work / "images" / f"{fid}.jpg").read_bytes()
        assert res.manifest["splits"][r["recording_id"]] == r["split"]
    # the family's schema is the sim auto-labels' one
    shard = next((tmp_path / "out").rglob("*.parquet"))
    assert pq.read_schema(shard).remove_metadata() == arrow_schema(label_traversability.SCHEMA).remove_metadata()
    # a rerun is skipped; a new run gives byte-identical shards
    assert import_polygons.run(CFG, [work], work, tmp_path / "out").skipped
    import_polygons.run(CFG, [work], work, tmp_path / "again")
    for f in sorted((tmp_path / "out").rglob("*.parquet")):
        assert f.read_bytes() == (tmp_path / "again" / f.relative_to(tmp_path / "out")).read_bytes()
    assert (tmp_path / "out" / "_manifest.json").read_bytes() == (tmp_path / "again" / "_manifest.json").read_bytes()


def test_benchmark_runs():
    res = subprocess.run([sys.executable, "bench/polygons.py", "--images", "40", "--repeats", "1"],
                         capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert res.returncode == 0, res.stderr
    assert "import + validation / shapely is_valid alone" in res.stdout


def test_labelme_writer_is_the_inverse_of_the_import(task, tmp_path):
    """Polygons in the schema's pixels -> LabelMe (+0.5) -> import (-0.5): the same numbers back; stamps
    and manifests (names starting with "_") in a LabelMe folder are not read as annotations."""
    from socnav_data.cog.annotations import labelme_with_polygons

    fid = frame_ids(task)[0]
    xy = np.array([[-0.5, H - 0.5], [W - 0.5, H - 0.5], [60.25, 20.0], [30.0, 20.125]])
    rec = labelme_with_polygons(json.loads((task / "labelme" / f"{fid}.json").read_text()), [("traversable", xy)])
    assert rec["shapes"][0]["points"][0] == [0.0, H] and rec["imagePath"] == f"../images/{fid}.jpg"
    (tmp_path / "ann").mkdir()
    (tmp_path / "ann" / f"{fid}.json").write_text(json.dumps(rec))
    (tmp_path / "ann" / "_demo.json").write_text('{"spec": 1}')
    res = import_polygons.run(CFG, [tmp_path / "ann"], task, tmp_path / "out")
    (row,) = rows(tmp_path / "out").values()
    assert row["polygon_xy_px"] == [xy.tolist()] and not res.manifest["skipped"]


def test_missing_or_corrupt_task_images_are_counted_skips(task, tmp_path):
    import shutil

    work = tmp_path / "task"
    shutil.copytree(task, work)
    f0, f1, f2 = frame_ids(work)[:3]
    (work / "images" / f"{f0}.jpg").unlink()
    data = (work / "images" / f"{f1}.jpg").read_bytes()
    (work / "images" / f"{f1}.jpg").write_bytes(data[: len(data) // 2])  # truncated
    for fid in (f0, f1, f2):
        labelme(tmp_path / "ann" / f"{fid}.json", fid, [shape("sidewalk", SQUARE)])
    res = import_polygons.run(CFG, [tmp_path / "ann"], work, tmp_path / "out")
    codes = {s["item"].split(":")[1]: s["code"] for s in res.manifest["skipped"]}
    assert codes == {f0: "bad_frame", f1: "bad_frame"} and res.counts["total"] == 1
    assert res.manifest["stats"]["problems_by_reason"] == {"bad_frame": 2}
