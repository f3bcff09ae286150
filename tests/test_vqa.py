"""VQA import (socnav_data.cog.vqa, pipelines.import_vqa): LLaVA JSON and Q/A JSONL -> cog_vqa shards.

Every annotation file and image is written at test time (JPEGs and PNGs with io.images, noise pixels).
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest

from pipelines import import_vqa
from socnav_data.cog.vqa import (
    MalformedEntryError,
    Record,
    VqaFile,
    VqaFileError,
    dedup_key,
    image_from_bytes,
    normalised_question,
    parse_entry,
    row_problems,
    safe_id,
    turn_order_problem,
)
from socnav_data.errors import ConfigError, NoSamplesError, OutputExistsError
from socnav_data.io.images import decode_jpeg, encode_jpeg, encode_png
from socnav_data.io.shards import open_shard, read_rows
from socnav_data.manifest import read_manifest
from socnav_data.schemas import arrow_schema
from socnav_data.splits import split_of
from socnav_data.table_checks import table_checker
from socnav_data.validate import validate

SCHEMA = "sample.vqa.v1"


def _noise(h: int, w: int, seed: int) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 255, (h, w, 3), dtype=np.uint8)


def _smooth(h: int, w: int) -> np.ndarray:
    """A gradient (what a JPEG keeps well, unlike noise)."""
    y, x = np.mgrid[0:h, 0:w]
    return np.stack([x * 255 // max(w - 1, 1), y * 255 // max(h - 1, 1), (x + y) * 127 // max(h + w - 2, 1)], -1).astype(np.uint8)


def human(text: str) -> dict:
    return {"from": "human", "value": text}


def gpt(text: str) -> dict:
    return {"from": "gpt", "value": text}


@pytest.fixture(scope="module")
def images(tmp_path_factory) -> Path:
    """coco/0..5.jpg (24x32), gqa/0.jpg, coco/p.png (20x30, re-encoded on import), coco/bad.jpg (cut),
    coco/empty.jpg (0 bytes), coco/folder.jpg/ (a folder), coco/text.png (not an image)."""
    root = tmp_path_factory.mktemp("images")
    (root / "coco").mkdir()
    (root / "gqa").mkdir()
    for i in range(6):
        (root / "coco" / f"{i}.jpg").write_bytes(encode_jpeg(_noise(24, 32, i)))
    (root / "gqa" / "0.jpg").write_bytes(encode_jpeg(_noise(16, 16, 99)))
    (root / "coco" / "p.png").write_bytes(encode_png(_smooth(20, 30)))
    good = encode_jpeg(_noise(24, 32, 8))
    (root / "coco" / "bad.jpg").write_bytes(good[: len(good) // 2])
    (root / "coco" / "empty.jpg").write_bytes(b"")
    (root / "coco" / "folder.jpg").mkdir()
    (root / "coco" / "text.png").write_bytes(b"hello, not an image")
    return root


LLAVA = [
    {"id": "a1", "image": "coco/0.jpg",
     "conversations": [human("<image>\nWhat is this?"), gpt("A test."), human("Sure?"), gpt("Yes.")]},
    {"id": "a2", "image": "coco/0.jpg",
     "conversations": [human("what  is THIS?\n<image>"), gpt("a duplicate")]},  # [1] duplicate of [0]
    {"id": "a3", "conversations": [human("hi"), gpt("hello")]},  # [2] text-only
    {"id": "a4", "image": "coco/p.png", "conversations": [human("<image>\nColour?"), gpt("Noise.")]},  # [3] re-encoded
    {"id": "a5", "image": "coco/missing.jpg", "conversations": [human("<image>\nX?"), gpt("Y.")]},  # [4]
    {"id": "a6", "image": "coco/bad.jpg", "conversations": [human("<image>\nX?"), gpt("Y.")]},  # [5] truncated
    {"id": "a1", "image": "coco/1.jpg", "conversations": [human("<image>\nQ?"), gpt("A.")]},  # [6] id taken: a1.6
    {"id": "a7", "image": "../outside.jpg", "conversations": [human("<image>\nQ?"), gpt("A.")]},  # [7]
    {"id": "a8", "image": ["coco/2.jpg", "coco/3.jpg"], "conversations": [human("<image><image>\nQ?"), gpt("A.")]},  # [8]
    {"id": "a9", "image": "coco/2.jpg", "conversations": [gpt("I start."), human("<image>\nQ?")]},  # [9] malformed
    {"id": 10, "image": "gqa/0.jpg",
     "conversations": [{"from": "system", "value": "Be brief."}, human("<image>"), gpt("Noise.")]},  # [10]
    {"id": "x/y z", "image": "coco/0.jpg", "conversations": [human("<image>\nAnother question?"), gpt("Same image.")]},  # [11]
    {"image": "coco/empty.jpg", "conversations": [human("<image>\nQ?"), gpt("A.")]},  # [12] unreadable
    {"image": "coco/folder.jpg", "conversations": [human("<image>\nQ?"), gpt("A.")]},  # [13] missing (a folder)
    {"image": "coco/text.png", "conversations": [human("<image>\nQ?"), gpt("A.")]},  # [14] unreadable
    {"image": "coco/3.jpg", "conversations": [human("<image>\nNo id?"), gpt("Index key.")]},  # [15] key llava/000015
    "not an object",  # [16]
]
LLAVA_SKIPS = {
    "llava.json[1]": "duplicate", "llava.json[2]": "no_image", "llava.json[4]": "image_missing",
    "llava.json[5]": "image_unreadable", "llava.json[7]": "image_outside", "llava.json[8]": "multi_image",
    "llava.json[9]": "malformed_entry", "llava.json[12]": "image_unreadable", "llava.json[13]": "image_missing",
    "llava.json[14]": "image_unreadable", "llava.json[16]": "malformed_entry",
}
SMALL = replace(import_vqa.PRESETS["default"], rows_per_file=3, row_group_rows=2)


@pytest.fixture(scope="module")
def llava_file(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("ann") / "llava.json"
    path.write_text(json.dumps(LLAVA))
    return path


@pytest.fixture(scope="module")
def llava_out(tmp_path_factory, llava_file, images) -> tuple[Path, import_vqa.StageResult]:
    out = tmp_path_factory.mktemp("runs") / "vqa"
    return out, import_vqa.run(SMALL, llava_file, images, out, progress=False, unit_records=4)


def all_rows(out: Path) -> list[dict]:
    rows = []
    for f in read_manifest(out)["files"]:
        rows.extend(read_rows(out / f["path"], list(range(f["samples"]))))
    return rows


def test_llava_rows_turns_images_and_keys(llava_out, images):
    out, res = llava_out
    rows = {r["key"]: r for r in all_rows(out)}
    assert sorted(rows) == ["llava/000015", "llava/10", "llava/a1", "llava/a1.6", "llava/a4", "llava/x_y_z"]
    a1 = rows["llava/a1"]
    assert a1["turn_roles"] == ["user", "assistant", "user", "assistant"]
    assert a1["turn_texts"] == ["What is this?", "A test.", "Sure?", "Yes."]
    src = (images / "coco" / "0.jpg").read_bytes()
    assert a1["image_jpeg"] == src and not a1["reencoded"]  # a JPEG is copied as its bytes
    assert a1["image_sha256"] == a1["recording_id"] == hashlib.sha256(src).hexdigest()
    assert (a1["image_width"], a1["image_height"]) == (32, 24)
    assert a1["family"] == "cog_vqa" and a1["dataset"] == "llava" and a1["source_dataset"] == "llava"
    assert a1["license"] == "unknown" and a1["source_id"] == "a1" and a1["source_image"] == "coco/0.jpg"
    png = rows["llava/a4"]
    assert png["reencoded"] and png["image_jpeg"][:2] == b"\xff\xd8"
    assert png["image_sha256"] == hashlib.sha256((images / "coco" / "p.png").read_bytes()).hexdigest()
    pixels = decode_jpeg(png["image_jpeg"]).astype(int)
    assert pixels.shape == (20, 30, 3) and np.abs(pixels - _smooth(20, 30)).mean() < 3  # quality 95
    sys_row = rows["llava/10"]
    assert sys_row["source_id"] == "10" and sys_row["turn_roles"] == ["system", "user", "assistant"]
    assert sys_row["turn_texts"] == ["Be brief.", "", "Noise."]  # a user turn of only <image>: empty
    assert rows["llava/x_y_z"]["source_id"] == "x/y z"  # path-safe key, the id kept as given
    assert rows["llava/000015"]["source_id"] is None
    assert rows["llava/a1.6"]["source_image"] == "coco/1.jpg"  # a repeated id: made unique in file order
    for r in rows.values():
        assert r["split"] == split_of(r["image_sha256"], SMALL.splits)


def test_every_skip_reason_is_counted_and_named(llava_out):
    _, res = llava_out
    m = res.manifest
    assert {s["item"]: s["code"] for s in m["skipped"]} == LLAVA_SKIPS
    assert [s["item"] for s in m["skipped"]] == sorted(LLAVA_SKIPS, key=lambda w: int(w.split("[")[1][:-1]))  # file order
    st = m["stats"]
    assert st["records"] == len(LLAVA) and st["rows"] == 6 and st["duplicates"] == 1
    assert st["skipped"] == {"duplicate": 1, "image_missing": 2, "image_outside": 1, "image_unreadable": 3,
                             "malformed_entry": 2, "multi_image": 1, "no_image": 1}
    assert st["turns"] == 4 + 2 + 2 + 3 + 2 + 2 and st["reencoded"] == 1 and st["images"] == 5
    reasons = {s["item"]: s["reason"] for s in m["skipped"]}
    assert "llava.json[0]" in reasons["llava.json[1]"]  # which row a duplicate duplicates
    assert "coco/missing.jpg" in reasons["llava.json[4]"] and "truncated" in reasons["llava.json[5]"]
    assert "turn 0 is assistant" in reasons["llava.json[9]"]
    assert "/" not in "".join(reasons.values()).replace("coco/", "").replace("../", "")  # no absolute paths


def test_manifest_counts_files_and_summary(llava_out):
    out, res = llava_out
    m = read_manifest(out)
    assert m["kind"] == SCHEMA and m["stage"] == "import_vqa"
    splits = {}
    for r in all_rows(out):
        splits[r["split"]] = splits.get(r["split"], 0) + 1
    assert m["counts"] == {"total": 6, "by_family": {"cog_vqa": 6}, "by_dataset": {"llava": 6},
                           "by_split": dict(sorted(splits.items()))}
    assert sum(f["samples"] for f in m["files"]) == 6
    for f in m["files"]:
        assert f["path"].startswith(f"cog_vqa/{f['split']}-") and f["samples"] <= 3
        assert open_shard(out / f["path"]).metadata.num_row_groups == -(-f["samples"] // 2)
    assert [i["id"] for i in m["inputs"]] == ["annotations/llava.json", "images"]
    assert m["config"]["dataset"] == "llava"  # the resolved name is what the hash covers
    assert "rows=6" in res.summary and "duplicate=1" in res.summary


def test_shards_pass_the_table_checker_and_validate(llava_out):
    out, _ = llava_out
    check = table_checker(SCHEMA)
    for f in read_manifest(out)["files"]:
        table = pa.Table.from_pylist(read_rows(out / f["path"], list(range(f["samples"]))), schema=arrow_schema(SCHEMA))
        assert check(table) == []
        assert row_problems(table, table.column("key").to_pylist()) == []
    report = validate(out, progress=False)
    assert report.ok, [str(p) for p in report.problems]
    assert report.samples == 6


def test_row_problems_name_what_the_schema_cannot(llava_out):
    out, _ = llava_out
    rows = [r for r in all_rows(out) if not r["reencoded"]][:2]
    rows[0]["turn_texts"] = rows[0]["turn_texts"][:-1]
    rows[0]["turn_roles"] = ["user", "user"]
    rows[1]["recording_id"] = "0" * 64
    rows[1]["key"] = "other/" + rows[1]["key"].split("/")[1]
    rows[1]["image_jpeg"] = rows[1]["image_jpeg"] + b"\x00"
    table = pa.Table.from_pylist(rows, schema=arrow_schema(SCHEMA))
    got = {(r, f) for r, f, _ in row_problems(table, table.column("key").to_pylist())}
    assert got == {(0, "turn_texts"), (0, "turn_roles"), (1, "recording_id"), (1, "key"), (1, "image_sha256")}


def test_rerun_is_skipped_and_overwrite_gives_identical_bytes(llava_out, llava_file, images, tmp_path):
    out, first = llava_out
    again = import_vqa.run(SMALL, llava_file, images, out, progress=False)
    assert again.skipped and "up to date" in again.summary
    other = tmp_path / "vqa"
    # Other unit sizes, a fresh folder: the same bytes, manifest included.
    import_vqa.run(SMALL, llava_file, images, other, progress=False, unit_records=1)
    import_vqa.run(SMALL, llava_file, images, other, progress=False, overwrite=True, unit_records=100)
    names = sorted(p.relative_to(out).as_posix() for p in out.rglob("*") if p.is_file())
    assert names == sorted(p.relative_to(other).as_posix() for p in other.rglob("*") if p.is_file())
    for name in names:
        assert (out / name).read_bytes() == (other / name).read_bytes(), name
    with pytest.raises(OutputExistsError, match="other config"):
        import_vqa.run(replace(SMALL, license="cc-by-4.0"), llava_file, images, other, progress=False)


def test_a_killed_run_resumes_from_its_finished_units(llava_file, images, tmp_path, monkeypatch):
    real = import_vqa._merge

    def killed(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(import_vqa, "_merge", killed)
    with pytest.raises(KeyboardInterrupt):
        import_vqa.run(SMALL, llava_file, images, tmp_path / "vqa", progress=False, unit_records=5)
    monkeypatch.setattr(import_vqa, "_merge", real)
    res = import_vqa.run(SMALL, llava_file, images, tmp_path / "vqa", progress=False, unit_records=5)
    assert res.resumed == 4 and res.counts["total"] == 6
    assert not (tmp_path / ".vqa.partial").exists()


JSONL = [
    json.dumps({"id": "q1", "image": "coco/4.jpg", "question": "How many?", "answer": "Two."}),
    "",
    "{not json",  # line 3
    json.dumps({"image": "coco/4.jpg", "question": "Colour?"}),  # line 4: no answer
    json.dumps({"image": "coco/4.jpg", "question": "  how MANY? ", "answer": "2"}),  # line 5: duplicate of line 1
    json.dumps({"image": "coco/5.jpg", "question": "Where?", "answer": "Here."}),  # line 6: key dataset/000006
    json.dumps({"id": "c1", "image": "coco/5.jpg", "conversations": [human("<image>\nWhat?"), gpt("Noise.")]}),
    json.dumps({"id": "q2", "question": "No picture?", "answer": "None."}),  # line 8
    json.dumps({"id": "q3", "image": "coco/4.jpg", "question": "", "answer": "?"}),  # line 9: empty question
    json.dumps([1, 2]),  # line 10
]


def test_jsonl_import_with_dataset_licence_and_source(tmp_path, images):
    path = tmp_path / "My-QA.set.jsonl"
    path.write_text("\n".join(JSONL) + "\n")
    cfg = replace(SMALL, dataset="coco_qa", license="cc-by-4.0", source_dataset="coco")
    res = import_vqa.run(cfg, path, images, tmp_path / "out", progress=False)
    rows = {r["key"]: r for r in all_rows(tmp_path / "out")}
    assert sorted(rows) == ["coco_qa/000006", "coco_qa/c1", "coco_qa/q1"]
    assert rows["coco_qa/q1"]["turn_texts"] == ["How many?", "Two."]
    assert rows["coco_qa/c1"]["turn_texts"] == ["What?", "Noise."]
    assert {r["license"] for r in rows.values()} == {"cc-by-4.0"}
    assert {r["source_dataset"] for r in rows.values()} == {"coco"}
    skips = {s["item"]: s["code"] for s in res.manifest["skipped"]}
    assert skips == {"My-QA.set.jsonl:3": "malformed_line", "My-QA.set.jsonl:4": "malformed_entry",
                     "My-QA.set.jsonl:5": "duplicate", "My-QA.set.jsonl:8": "no_image",
                     "My-QA.set.jsonl:9": "malformed_entry", "My-QA.set.jsonl:10": "malformed_entry"}
    assert res.manifest["stats"]["records"] == 9  # the empty line is no record
    assert validate(tmp_path / "out", progress=False).ok
    # Default name: the file's stem, made a dataset name.
    res = import_vqa.run(SMALL, path, images, tmp_path / "out2", progress=False)
    assert res.counts["by_dataset"] == {"my_qa_set": 3}


def test_source_dataset_from_the_image_folder(tmp_path, llava_file, images):
    res = import_vqa.run(replace(import_vqa.PRESETS["llava_mix"], rows_per_file=3), llava_file, images,
                         tmp_path / "out", progress=False)
    assert res.manifest["stats"]["by_source_dataset"] == {"coco": 5, "gqa": 1}


def test_one_image_never_spans_splits(tmp_path):
    images = tmp_path / "img"
    images.mkdir()
    lines = []
    for i in range(12):
        (images / f"{i}.jpg").write_bytes(encode_jpeg(_noise(8, 8, 100 + i)))
        lines += [json.dumps({"image": f"{i}.jpg", "question": f"Question {q}?", "answer": "A."}) for q in range(4)]
    path = tmp_path / "qa.jsonl"
    path.write_text("\n".join(lines))
    res = import_vqa.run(replace(SMALL, rows_per_file=1000), path, images, tmp_path / "out", progress=False)
    splits: dict[str, set[str]] = {}
    for r in all_rows(tmp_path / "out"):
        splits.setdefault(r["image_sha256"], set()).add(r["split"])
    assert len(splits) == 12 and all(len(s) == 1 for s in splits.values())
    assert res.counts["total"] == 48 and len(res.counts["by_split"]) >= 2


@pytest.mark.parametrize("name, text, match", [
    ("broken.json", '[{"id": 1,', "invalid JSON"),
    ("object.json", '{"id": 1, "image": "a.jpg"}', "a JSON dict, expected a list"),
    ("binary.jsonl", "\x00\x01\x02", "binary data"),
    ("latin.json", None, "not UTF-8"),
])
def test_a_malformed_file_raises_naming_it(tmp_path, images, name, text, match):
    path = tmp_path / name
    if text is None:
        path.write_bytes(b'[{"id": "caf\xe9"}]')
    else:
        path.write_text(text)
    with pytest.raises(VqaFileError, match=match) as info:
        import_vqa.run(SMALL, path, images, tmp_path / "out", progress=False)
    assert info.value.path == str(path) and name in str(info.value)
    assert not (tmp_path / "out").exists()


def test_nothing_importable_is_a_no_samples_error(tmp_path, images):
    path = tmp_path / "text.json"
    path.write_text(json.dumps([{"id": "t", "conversations": [human("hi"), gpt("hello")]}]))
    with pytest.raises(NoSamplesError, match="no_image=1"):
        import_vqa.run(SMALL, path, images, tmp_path / "out", progress=False)
    assert not (tmp_path / "out").exists() and not (tmp_path / ".out.partial").exists()


def test_config_is_checked():
    with pytest.raises(ConfigError, match="dataset"):
        replace(SMALL, dataset="Has Caps")
    with pytest.raises(ConfigError, match="license"):
        replace(SMALL, license=" ")
    from socnav_data.config import apply_overrides

    cfg, _ = apply_overrides(import_vqa.PRESETS["default"], ["license=cc-by-4.0", "format=jsonl", "jpeg_quality=90"])
    assert (cfg.license, cfg.format, cfg.jpeg_quality) == ("cc-by-4.0", "jsonl", 90)
    with pytest.raises(ConfigError, match="jpeg_quality"):
        apply_overrides(import_vqa.PRESETS["default"], ["jpeg_quality=0"])


def test_parsing_rules():
    rec = Record("f.json[0]", 0, {"image": "a.jpg", "conversations": [human("Q?\n<image>"), gpt("A.")]})
    e = parse_entry(rec)
    assert e.roles == ("user", "assistant") and e.texts == ("Q?", "A.") and e.source_id is None
    for bad in ([human("Q?"), gpt("A."), human("Again?")], [gpt("A.")], [human("Q?"), {"from": "robot", "value": "x"}],
                [human("Q?"), gpt("  ")], [human("Q?"), {"from": "gpt"}]):
        with pytest.raises(MalformedEntryError, match=r"f.json\[0\]"):
            parse_entry(Record("f.json[0]", 0, {"image": "a.jpg", "conversations": bad}))
    with pytest.raises(MalformedEntryError, match="id"):
        parse_entry(Record("f", 0, {"id": True, "image": "a.jpg", "question": "q", "answer": "a"}))
    assert turn_order_problem(["system", "user", "assistant"]) is None
    assert "without an answer" in turn_order_problem(["user", "assistant", "user"])
    assert normalised_question(["  What  IS\nthis? "], ["user"]) == "what is this?"
    assert dedup_key("ab", ["Q"], ["user"]) == dedup_key("ab", [" q "], ["user"]) != dedup_key("ac", ["Q"], ["user"])
    assert safe_id("a/b c") == "a_b_c" and safe_id(".hidden") == "_hidden" and safe_id("") is None
    long = safe_id("x" * 300)
    assert len(long) == 100 and long != safe_id("x" * 301)


def test_image_rules():
    jpeg = encode_jpeg(_noise(5, 7, 1))
    img = image_from_bytes(jpeg, "a.jpg", "w")
    assert (img.width, img.height, img.reencoded, img.jpeg) == (7, 5, False, jpeg)
    png = image_from_bytes(encode_png(_noise(5, 7, 1)), "a.png", "w", quality=50)
    assert png.reencoded and decode_jpeg(png.jpeg).shape == (5, 7, 3)


def test_format_detection(tmp_path):
    path = tmp_path / "lines.txt"
    path.write_text(2 * (json.dumps({"image": "a.jpg", "question": "q", "answer": "a"}) + "\n"))
    with pytest.raises(VqaFileError, match="invalid JSON.*suffix .jsonl"):
        VqaFile(path)  # not .jsonl: read as a JSON list
    assert [r.where for r in VqaFile(path, "jsonl").records()] == ["lines.txt:1", "lines.txt:2"]
    with pytest.raises(VqaFileError, match="no such file"):
        VqaFile(tmp_path / "none.json")
