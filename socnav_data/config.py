"""Typed stage configs: `--set` overrides applied together, then the whole config checked once.

Configs are frozen dataclasses (STYLE.md 2). Their field annotations are the contract: `float | None`,
`tuple[float, float]`, `Literal[...]` and ranges written with `annotated_types` (`Annotated[float, Gt(0)]`,
aliases below). This module is the one adapter to pydantic, which checks a config against those
annotations (lax mode: the strings of `--set` become numbers and booleans) and reports every problem at
once, each naming its field. Cross-field rules stay in each dataclass's `__post_init__`; they run after
the type checks, on a config whose fields already have their declared types.

    cfg, keys = apply_overrides(PRESETS["default"], ["splits.train=0.5", "splits.val=0.25", "splits.test=0.25"])
"""

from __future__ import annotations

import dataclasses
import json
import math
import types
import typing
from functools import cache
from typing import Annotated, Any, TypeVar, Union

from annotated_types import Ge, Gt, Interval
from pydantic import TypeAdapter, ValidationError

from .errors import ConfigError

T = TypeVar("T")

# Ranges used across the stage configs.
PositiveFloat = Annotated[float, Gt(0)]
NonNegativeFloat = Annotated[float, Ge(0)]
PositiveInt = Annotated[int, Ge(1)]
NonNegativeInt = Annotated[int, Ge(0)]
Share = Annotated[float, Interval(ge=0, le=1)]
Seed = Annotated[int, Ge(0)]
NONE_WORDS = ("none", "null")


def problem_error(problems: list[tuple[str, str]], hint: str | None = None) -> ConfigError:
    """One `ConfigError` listing every (field, reason), the fields named together in its `field`."""
    if len(problems) == 1:
        return ConfigError(None, problems[0][0], problems[0][1], hint)
    listing = "".join(f"\n  {f}: {why}" for f, why in problems)
    return ConfigError(None, ", ".join(f for f, _ in problems), f"{len(problems)} problems:{listing}", hint)


def raise_problems(problems: list[tuple[str, str]]) -> None:
    """For `__post_init__` checks that collect their problems: raise them together, if any."""
    if problems:
        raise problem_error(problems)


@cache
def _hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls, include_extras=True)


def _strip(tp: Any) -> tuple[Any, bool]:
    """(the type without Annotated/Optional, whether None is allowed)."""
    while typing.get_origin(tp) is Annotated:
        tp = typing.get_args(tp)[0]
    if typing.get_origin(tp) in (Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        optional = len(args) < len(typing.get_args(tp))
        inner, _ = _strip(args[0]) if len(args) == 1 else (tp, False)
        return inner, optional
    return tp, False


def _parse(text: str, tp: Any) -> Any:
    """The Python value of a `--set` string for a field of type `tp`, before type checking."""
    inner, optional = _strip(tp)
    if optional and text.strip().lower() in NONE_WORDS:
        return None
    origin = typing.get_origin(inner) or inner
    if origin in (tuple, list):  # comma-separated: --set image_topics=/a,/b (empty: none)
        return [s.strip() for s in text.split(",") if s.strip()]
    if origin is dict:
        try:
            return json.loads(text)
        except ValueError as exc:
            raise ValueError(f"expected a JSON object: {exc}") from exc
    return text


def _set(tree: dict[str, Any], cls: type, path: list[str], text: str, key: str, problems: list[tuple[str, str]]) -> None:
    names = [f.name for f in dataclasses.fields(cls)]
    if path[0] not in names:
        problems.append((key, f"unknown config field; known here: {', '.join(names)}"))
        return
    tp = _hints(cls)[path[0]]
    inner, _ = _strip(tp)
    if dataclasses.is_dataclass(inner):
        if len(path) == 1:
            sub = ", ".join(f"{key}.{f.name}" for f in dataclasses.fields(inner))
            problems.append((key, f"is a section, not a value; set one of its fields: {sub}"))
            return
        if tree[path[0]] is None:  # an optional section this preset leaves off
            problems.append((key, f"'{path[0]}' is off (none) in this preset: pick a preset that has it"))
            return
        _set(tree[path[0]], inner, path[1:], text, key, problems)
        return
    if len(path) > 1:
        problems.append((key, f"'{path[0]}' is a value, not a section"))
        return
    try:
        tree[path[0]] = _parse(text, tp)
    except ValueError as exc:
        problems.append((key, str(exc)))


def _where(loc: tuple[Any, ...]) -> str:
    out = ""
    for part in loc:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out


def non_finite(value: Any, where: str = "") -> list[tuple[str, str]]:
    """(field, reason) of every NaN or infinity in a value: a float, a dataclass, a dict or a list/tuple
    of them, the field named as a dotted path (`scale.walking_speed_mps[0]`)."""
    if isinstance(value, float) and not math.isfinite(value):
        return [(where, f"{value} is not a finite number")]
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        value = {f.name: getattr(value, f.name) for f in dataclasses.fields(value)}
    if isinstance(value, dict):
        return [p for k, v in value.items() for p in non_finite(v, f"{where}.{k}" if where else str(k))]
    if isinstance(value, (tuple, list)):
        return [p for i, v in enumerate(value) for p in non_finite(v, f"{where}[{i}]")]
    return []


def check_config(cls: type[T], tree: dict[str, Any]) -> T:
    """Build a `cls` config from a plain tree of values, checking every field by its declared type.

    Raises `ConfigError` listing every type or range problem (and non-finite number) together; then
    the dataclasses' own `__post_init__` rules run.
    """
    try:
        cfg = TypeAdapter(cls).validate_python(tree)
    except ValidationError as exc:
        problems = []
        for err in exc.errors(include_url=False):
            got = err.get("input")
            shown = f" (got {got!r})" if not isinstance(got, (dict, list, tuple)) else ""
            problems.append((_where(err["loc"]), f"{err['msg']}{shown}"))
        raise problem_error(problems) from None
    raise_problems(non_finite(cfg))
    return cfg


def apply_overrides(cfg: T, pairs: list[str]) -> tuple[T, set[str]]:
    """Apply every `KEY=VALUE` (dotted keys into nested configs), then check the whole config once.

    Returns the new config and the keys that were set. Raises `ConfigError` naming every bad key and
    value together.
    """
    tree = dataclasses.asdict(cfg)  # type: ignore[call-overload]
    problems: list[tuple[str, str]] = []
    keys: set[str] = set()
    for pair in pairs:
        if "=" not in pair:
            problems.append((pair, "expected KEY=VALUE, e.g. --set samples.sample_rate_hz=2"))
            continue
        key, text = pair.split("=", 1)
        keys.add(key.strip())
        _set(tree, type(cfg), key.strip().split("."), text.strip(), key.strip(), problems)
    raise_problems(problems)
    return check_config(type(cfg), tree), keys
