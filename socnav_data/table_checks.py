"""JSON Schema compiled into vectorised Arrow checks over whole tables (row groups).

`validate` and the shard writers check millions of rows; a per-row validator over Python dicts costs
~100 us a row here, a pyarrow.compute kernel over a column costs nanoseconds a value. The compiler
supports exactly the keywords our row schemas use and refuses any other, so a schema change can never
be skipped silently. Types, fixed list sizes and nullability are enforced by the Arrow schema itself;
on top of the JSON Schema, every float value must be finite (JSON has no NaN; Arrow does).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import cache
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from .errors import ConfigError
from .schemas import allows_null, load_schema

# Keywords that carry no constraint on values, or that the Arrow schema enforces by itself.
_INERT = {"description", "title", "type", "x-arrow", "x-nullable", "contentMediaType", "$comment"}
_SUPPORTED = _INERT | {"enum", "const", "pattern", "minLength", "maxLength", "minimum", "maximum",
                       "exclusiveMinimum", "exclusiveMaximum", "items", "minItems", "maxItems"}


@dataclass(frozen=True)
class Violation:
    """Rows of a table breaking one rule of one column."""

    rows: np.ndarray  # sorted unique row indices
    field: str
    message: str


Check = Callable[[pa.Array], list[tuple[np.ndarray, str]]]  # element indices, message


def _mask_indices(mask: pa.Array) -> np.ndarray:
    """Indices where a boolean array is true (nulls count as false)."""
    return np.flatnonzero(pc.fill_null(mask, False).to_numpy(zero_copy_only=False))


def _sample(arr: pa.Array, idx: np.ndarray) -> str:
    vals = [repr(arr[int(i)].as_py()) for i in idx[:3]]
    return ", ".join(vals) + (" ..." if idx.shape[0] > 3 else "")


def _compile(prop: dict[str, Any], where: str) -> Check:
    unknown = set(prop) - _SUPPORTED
    if unknown:
        raise ConfigError(None, where, f"schema keyword(s) {sorted(unknown)} not supported by the table checker")
    item_check = _compile(prop["items"], f"{where}.items") if "items" in prop else None
    rules: list[tuple[Callable[[pa.Array], pa.Array], str]] = []
    if "enum" in prop:
        allowed = pa.array(prop["enum"])
        rules.append((lambda a: pc.invert(pc.is_in(a, value_set=allowed)), f"not one of {prop['enum']}"))
    if "const" in prop:
        rules.append((lambda a: pc.not_equal(a, prop["const"]), f"must be {prop['const']!r}"))
    if "pattern" in prop:
        rules.append((lambda a: pc.invert(pc.match_substring_regex(a, prop["pattern"])),
                      f"does not match {prop['pattern']}"))
    if "minLength" in prop:
        rules.append((lambda a: pc.less(pc.utf8_length(a), prop["minLength"]), f"shorter than {prop['minLength']}"))
    if "maxLength" in prop:
        rules.append((lambda a: pc.greater(pc.utf8_length(a), prop["maxLength"]), f"longer than {prop['maxLength']}"))
    for key, fn, text in (("minimum", pc.less, "below minimum"), ("maximum", pc.greater, "above maximum"),
                          ("exclusiveMinimum", pc.less_equal, "not above"),
                          ("exclusiveMaximum", pc.greater_equal, "not below")):
        if key in prop:
            rules.append((lambda a, fn=fn, v=prop[key]: fn(a, v), f"{text} {prop[key]}"))

    nullable = allows_null(prop)

    def check(arr: pa.Array) -> list[tuple[np.ndarray, str]]:
        out: list[tuple[np.ndarray, str]] = []
        if arr.null_count and not nullable:
            out.append((_mask_indices(arr.is_null()), "null"))
        if pa.types.is_floating(arr.type):
            bad = _mask_indices(pc.invert(pc.is_finite(arr)))
            if bad.size:
                out.append((bad, f"NaN or infinite ({_sample(arr, bad)})"))
        for rule, text in rules:
            bad = _mask_indices(rule(arr))
            if bad.size:
                out.append((bad, f"{text} ({_sample(arr, bad)})"))
        if pa.types.is_fixed_size_list(arr.type) or pa.types.is_list(arr.type):
            if pa.types.is_list(arr.type):
                lengths = pc.list_value_length(arr)
                for key, fn in (("minItems", pc.less), ("maxItems", pc.greater)):
                    if key in prop:
                        bad = _mask_indices(fn(lengths, prop[key]))
                        if bad.size:
                            out.append((bad, f"has {'fewer' if key == 'minItems' else 'more'} than {prop[key]} items"))
            if item_check is not None:
                # flatten() skips null rows; list_parent_indices skips them alike, so indices map back.
                parents = pc.list_parent_indices(arr).to_numpy(zero_copy_only=False)
                child = arr.flatten()
                for idx, text in item_check(child):
                    text = text if text.startswith("an item") else f"an item is {text}"
                    out.append((np.unique(parents[idx]), text))
        return out

    return check


@cache
def table_checker(schema_name: str) -> Callable[[pa.Table], list[Violation]]:
    """A function checking a table of rows of `schema_name` column by column.

    Columns missing from the table are not checked here (the Arrow schema comparison reports them);
    binary columns carry no value constraints (images are checked by decoding).
    """
    schema = load_schema(schema_name)
    checks = {name: _compile(prop, name) for name, prop in schema["properties"].items()}

    def run(table: pa.Table) -> list[Violation]:
        out: list[Violation] = []
        for name, check in checks.items():
            if name not in table.column_names:
                continue
            col = table.column(name).combine_chunks()
            for idx, text in check(col):
                out.append(Violation(np.unique(idx), name, text))
        return out

    return run
