"""The JSON Schemas and the Arrow schema derived from them agree; compiled and detailed validators agree."""

import json

import fastjsonschema
import pyarrow as pa
import pytest

from socnav_data.schemas import (
    arrow_schema,
    binary_fields,
    compiled_validator,
    load_schema,
    record_problems,
    schemas_dir,
)

SAMPLE = "sample.point_goal.v1"


def test_every_schema_file_is_valid_json_schema():
    import jsonschema

    names = sorted(p.stem for p in schemas_dir().glob("*.json"))
    assert {"episode.v1", "manifest.v1", SAMPLE} <= set(names)
    for name in names:
        schema = load_schema(name)
        jsonschema.validators.validator_for(schema).check_schema(schema)
        assert schema["$id"] == name


def test_arrow_schema_follows_the_json_schema():
    js = load_schema(SAMPLE)
    arrow = arrow_schema(SAMPLE)
    assert arrow.names == list(js["properties"])
    assert set(binary_fields(SAMPLE)) == {f"obs_jpeg_{k}" for k in range(js["x-history"])}
    for name, prop in js["properties"].items():
        typ = arrow.field(name).type
        kind = prop.get("type")
        if isinstance(kind, list):  # ["T", "null"]: an optional value, a nullable column of T
            assert arrow.field(name).nullable and "null" in kind
            kind = next(k for k in kind if k != "null")
        if prop.get("x-arrow") == "binary":
            assert typ == pa.binary()
        elif kind == "array":
            if "minItems" in prop and prop.get("minItems") == prop.get("maxItems"):
                assert pa.types.is_fixed_size_list(typ) and typ.list_size == prop["minItems"]
            else:
                assert pa.types.is_list(typ)
        elif kind == "integer":
            assert pa.types.is_integer(typ)
        elif kind == "number":
            assert pa.types.is_floating(typ)
        elif kind == "boolean":
            assert typ == pa.bool_()
        else:
            assert typ == pa.string()
    assert not any(arrow.field(n).nullable for n in js["required"])


def _good_row():
    return {
        "key": "ep/000001", "family": "real", "dataset": "scand", "split": "train", "episode_id": "ep",
        "recording_id": "bag", "anchor_stamp_ns": 5, "history_stamp_ns": [0] * 6, "history_mask": [True] * 6,
        "history_xy_m": [[0.0, 0.0]] * 6, "history_yaw_rad": [0.0] * 6, "future_stamp_ns": [0] * 5,
        "future_mask": [True] * 5, "future_xy_m": [[0.0, 0.0]] * 5, "future_yaw_rad": [0.0] * 5,
        "goal_xy_m": [1.0, 0.0], "goal_stamp_ns": 9, "goal_path_m": 1.0, "goal_arrived": False,
        "scale_method": "ground_truth", "scale_m_per_unit": 1.0, "scale_confidence": 1.0, "tags": [],
        "image_width": 4, "image_height": 3,
    }


@pytest.mark.parametrize(
    "field, value",
    [("split", "holdout"), ("history_mask", [True] * 5), ("future_xy_m", [[0.0]] * 5), ("scale_confidence", 1.5),
     ("key", "no slash"), ("tags", ["Bad Tag"]), ("image_width", 0), ("goal_arrived", "yes")],
)
def test_compiled_and_detailed_validators_agree(field, value):
    row = _good_row()
    assert record_problems(SAMPLE, row) == []
    compiled_validator(SAMPLE)(row)
    row[field] = value
    problems = record_problems(SAMPLE, row)
    assert problems and problems[0][0].split(".")[0] == field
    with pytest.raises(fastjsonschema.JsonSchemaException):
        compiled_validator(SAMPLE)(row)


def test_missing_and_extra_fields_are_named():
    row = _good_row()
    del row["goal_path_m"]
    row["surprise"] = 1
    text = json.dumps(record_problems(SAMPLE, row))
    assert "goal_path_m" in text and "surprise" in text
