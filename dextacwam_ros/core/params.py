"""Node parameters from dataclasses: one field = one ROS parameter, its doc = the parameter description.

A config dataclass declares each field with `param(default, doc)`. `fields_of(cls, prefix)` lists
(ROS name, default, doc) for a node to declare, `build(cls, values, prefix)` checks the values it got
back (type, unknown names) and builds the instance, so defaults, descriptions and validation live in
one place. ROS-free.
"""

from __future__ import annotations

import dataclasses
import math
import types
from collections.abc import Mapping
from typing import Any, TypeVar, get_args, get_origin, get_type_hints

from dextacwam_ros.core.errors import ParamError

C = TypeVar("C")


def param(default: Any, doc: str, choices: tuple[str, ...] = ()) -> Any:
    """A dataclass field that is a node parameter (lists are copied per instance)."""
    meta = {"doc": doc, "choices": tuple(choices)}
    if isinstance(default, list):
        return dataclasses.field(default_factory=lambda d=tuple(default): list(d), metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def _default(f: dataclasses.Field[Any]) -> Any:
    if f.default is not dataclasses.MISSING:
        return f.default
    return f.default_factory()  # type: ignore[misc]


def fields_of(cls: type, prefix: str = "") -> list[tuple[str, Any, str]]:
    """(ROS parameter name, default, description) of every param() field of a config dataclass."""
    out = []
    for f in dataclasses.fields(cls):
        if "doc" not in f.metadata:
            continue
        doc = f.metadata["doc"]
        if f.metadata.get("choices"):
            doc = f"{doc} (one of: {', '.join(f.metadata['choices'])})"
        out.append((prefix + f.name, _default(f), doc))
    return out


def _coerce(where: str, hint: Any, value: Any) -> Any:
    members = get_args(hint) if isinstance(hint, types.UnionType) else ()
    if members:  # e.g. float | list[float]: the first member the value fits
        for m in members:
            try:
                return _coerce(where, m, value)
            except ParamError:
                continue
        raise ParamError(f"{where}: expected {hint}, got {value!r}")
    if get_origin(hint) is list and isinstance(value, (list, tuple)) and get_args(hint):
        return [_coerce(f"{where}[{i}]", get_args(hint)[0], v) for i, v in enumerate(value)]
    if hint is bool:
        if not isinstance(value, bool):
            raise ParamError(f"{where}: expected true/false, got {value!r}")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not float(value).is_integer():
            raise ParamError(f"{where}: expected an integer, got {value!r}")
        return int(value)
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(float(value)):
            raise ParamError(f"{where}: expected a finite number, got {value!r}")
        return float(value)
    if hint is str:
        if not isinstance(value, str):
            raise ParamError(f"{where}: expected a string, got {value!r}")
        return value
    if isinstance(value, (list, tuple)):
        return list(value)
    raise ParamError(f"{where}: expected a list, got {value!r}")


def build(cls: type[C], values: Mapping[str, Any], prefix: str = "") -> C:
    """The config from ROS parameter values (names with `prefix`); unknown names, wrong types and values
    outside a field's choices raise ParamError naming the parameter. Missing names keep their defaults."""
    hints = get_type_hints(cls)
    fields = {prefix + f.name: f for f in dataclasses.fields(cls) if "doc" in f.metadata}
    unknown = sorted(set(values) - set(fields))
    if unknown:
        raise ParamError(f"{cls.__name__}: unknown parameter(s) {unknown}; known: {sorted(fields)}")
    kw: dict[str, Any] = {}
    for name, value in values.items():
        f = fields[name]
        v = _coerce(f"{cls.__name__}.{name}", hints[f.name], value)
        choices = f.metadata.get("choices")
        if choices and v not in choices:
            raise ParamError(f"{cls.__name__}.{name}: {v!r} is not one of {list(choices)}")
        kw[f.name] = v
    obj = cls(**kw)
    check = getattr(obj, "check", None)
    if callable(check):
        check()
    return obj
