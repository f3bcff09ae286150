"""Load the versioned JSON Schemas in `schemas/`, compile validators, derive Arrow schemas.

Validation is two-speed: a compiled `fastjsonschema` validator answers yes/no per record (fast enough
for millions of rows); only a failing record is re-checked with `jsonschema` to list every problem.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from functools import cache
from pathlib import Path
from typing import Any

import fastjsonschema
import jsonschema
import pyarrow as pa

from .errors import ConfigError, SchemaError

# Point-goal sample layouts: v1 copies six JPEG columns into every row; v2 (written by default) stores
# each frame once per row group. Readers take both (`io.shards.row_jpegs`).
POINT_GOAL_V1 = "sample.point_goal.v1"
POINT_GOAL_V2 = "sample.point_goal.v2"
POINT_GOAL_KINDS = (POINT_GOAL_V1, POINT_GOAL_V2)

_ARROW_SCALARS = {
    "int32": pa.int32(),
    "int64": pa.int64(),
    "float32": pa.float32(),
    "float64": pa.float64(),
    "binary": pa.binary(),
    "string": pa.string(),
    "bool": pa.bool_(),
}


def schemas_dir() -> Path:
    """The folder holding the JSON Schemas: `SOCNAV_SCHEMAS_DIR`, else the repository's `schemas/`
    (a checkout or editable install), else the copy a wheel ships as `socnav_data.schema_files`."""
    env = os.environ.get("SOCNAV_SCHEMAS_DIR")
    if env:
        path = Path(env)
    else:
        here = Path(__file__).resolve().parent
        path = here.parent / "schemas"
        if not path.is_dir():
            path = here / "schema_files"
    if not (path / "sample.point_goal.v1.json").is_file():
        raise ConfigError(path, None, "schema folder not found", "set SOCNAV_SCHEMAS_DIR to the repo's schemas/")
    return path


@cache
def load_schema(name: str) -> dict[str, Any]:
    """Load `schemas/{name}.json`, e.g. `load_schema("episode.v1")`."""
    path = schemas_dir() / f"{name}.json"
    try:
        return json.loads(path.read_text())
    except FileNotFoundError as exc:
        raise ConfigError(path, None, f"unknown schema '{name}'") from exc


def binary_fields(name: str) -> list[str]:
    """Properties of a row schema stored as Arrow binary (checked by decoding, not by JSON Schema)."""
    props = load_schema(name)["properties"]
    return [k for k, v in props.items() if v.get("x-arrow") == "binary"]


def _record_schema(name: str) -> dict[str, Any]:
    """The schema with binary properties removed: what rows are checked against once bytes are dropped."""
    schema = dict(load_schema(name))
    drop = set(binary_fields(name))
    schema["properties"] = {k: v for k, v in schema["properties"].items() if k not in drop}
    schema["required"] = [k for k in schema.get("required", []) if k not in drop]
    return schema


@cache
def compiled_validator(name: str) -> Callable[[Any], Any]:
    """A compiled validator for records of schema `name` (binary properties excluded)."""
    return fastjsonschema.compile(_record_schema(name))


@cache
def _detail_validator(name: str) -> jsonschema.protocols.Validator:
    schema = _record_schema(name)
    cls = jsonschema.validators.validator_for(schema)
    return cls(schema)


def record_problems(name: str, record: Any) -> list[tuple[str, str]]:
    """Every schema problem of one record as (field path, message); empty when it is valid."""
    try:
        compiled_validator(name)(record)
        return []
    except fastjsonschema.JsonSchemaException:
        pass
    out = []
    for err in sorted(_detail_validator(name).iter_errors(record), key=lambda e: list(e.absolute_path)):
        field = ".".join(str(p) for p in err.absolute_path) or "<record>"
        out.append((field, err.message))
    return out or [("<record>", "rejected by the compiled validator")]


def check_record(name: str, record: Any, path: str | Path | None) -> None:
    """Raise `SchemaError` naming every problem of `record` against schema `name`."""
    problems = record_problems(name, record)
    if problems:
        fields = ", ".join(f for f, _ in problems)
        detail = "; ".join(f"{f}: {m}" for f, m in problems)
        raise SchemaError(path, fields, f"does not match {name}: {detail}")


def _arrow_type(prop: dict[str, Any]) -> pa.DataType:
    hint = prop.get("x-arrow")
    if hint:
        return _ARROW_SCALARS[hint]
    if "enum" in prop:
        return pa.string()
    typ = prop.get("type")
    if isinstance(typ, list):  # ["T", "null"]: an optional value, a nullable column of T
        kinds = [t for t in typ if t != "null"]
        if len(kinds) != 1:
            raise ConfigError(None, str(prop), "a type list must be one type and null")
        typ = kinds[0]
    if typ == "integer":
        return pa.int64()
    if typ == "number":
        return pa.float64()
    if typ == "boolean":
        return pa.bool_()
    if typ == "string":
        return pa.string()
    if typ == "array":
        inner = _arrow_type(prop["items"])
        size = prop.get("minItems")
        if size is not None and size == prop.get("maxItems"):
            return pa.list_(inner, size)
        return pa.list_(inner)
    raise ConfigError(None, str(prop), "no Arrow type for this schema property")


def allows_null(prop: dict[str, Any]) -> bool:
    """Whether a property admits null (an optional value: its column may hold nulls): a JSON type list
    with "null", or `x-nullable` on a binary property (which has no JSON type)."""
    typ = prop.get("type")
    return (isinstance(typ, list) and "null" in typ) or bool(prop.get("x-nullable"))



@cache
def arrow_schema(name: str) -> pa.Schema:
    """The Arrow schema of a shard of records `name`, in the JSON Schema's property order."""
    schema = load_schema(name)
    props = schema["properties"]
    required = set(schema.get("required", [])) | {b for b in binary_fields(name) if not allows_null(props[b])}
    fields = [
        pa.field(key, _arrow_type(prop), nullable=key not in required or allows_null(prop))
        for key, prop in schema["properties"].items()
    ]
    return pa.schema(fields, metadata={b"socnav.schema": name.encode()})
