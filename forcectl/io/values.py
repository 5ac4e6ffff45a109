"""Tick values as a recording keeps them: flat scalars, JSON-ready metadata, robot names.

A tick mapping's numpy arrays become columns ``name_0 .. name_k`` (:func:`flatten_tick`),
``None`` becomes ``""`` (no operating structure, no fault), numpy scalars become Python
scalars; each column gets its JSON-schema type (:func:`schema_type`), which fixes its
protobuf type in the ``forcectl.Tick`` schema.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import RecordingError

__all__ = ["flatten_tick", "json_default", "ns", "robot_name", "schema_type", "to_jsonable"]


def ns(t: float) -> int:
    """A time [s] as MCAP nanoseconds (0 for t <= 0)."""
    return int(t * 1e9) if t > 0 else 0


def _json_value(key: str, value: Any, out: dict[str, Any]) -> None:
    """Flatten ``value`` under ``key`` into ``out`` (arrays -> key_0..key_k)."""
    if isinstance(value, float | int | str | bool) or value is None:
        out[key] = "" if value is None else value
    elif isinstance(value, np.ndarray):
        if value.ndim == 0:
            out[key] = value.item()
        else:
            for i, v in enumerate(value.ravel().tolist()):
                out[f"{key}_{i}"] = v
    elif isinstance(value, np.generic):
        out[key] = value.item()
    elif isinstance(value, list | tuple):
        for i, v in enumerate(np.asarray(value).ravel().tolist()):
            out[f"{key}_{i}"] = v
    else:
        raise RecordingError("<tick>", f"field {key!r} has unsupported type {type(value).__name__}")


def flatten_tick(mapping: Mapping[str, Any]) -> dict[str, Any]:
    """Flatten a tick mapping to JSON-ready scalars (numpy arrays to ``name_0..name_k``).

    ``None`` becomes ``""`` (the recording convention for "no operating
    structure" / "no fault"); numpy scalars become Python scalars.
    """
    out: dict[str, Any] = {}
    for key, value in mapping.items():
        _json_value(str(key), value, out)
    return out


def robot_name(robot: Any) -> str:
    """The name a recording keeps of a robot model: its ``name``, else its URDF's stem (``"rems"``)."""
    name = getattr(robot, "name", None)
    if isinstance(name, str) and name:
        return name
    return Path(str(getattr(robot, "source", "robot"))).stem or "robot"


def json_default(v: Any) -> Any:
    """``json.dumps`` fallback: numpy scalars and arrays, else TypeError."""
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, np.ndarray):
        return v.tolist()
    raise TypeError(f"unsupported value of type {type(v).__name__}")


def schema_type(v: Any) -> str:
    """The JSON-schema type of a flat value (``boolean``, ``integer``, ``number`` or ``string``)."""
    if isinstance(v, bool):
        return "boolean"
    if isinstance(v, int):
        return "integer"
    if isinstance(v, float):
        return "number"
    return "string"


def to_jsonable(obj: Any) -> Any:
    """Metadata and event fields as JSON values (numpy to lists and scalars, paths to strings, else repr)."""
    if isinstance(obj, Mapping):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, Path):
        return str(obj)
    if isinstance(obj, float | int | str | bool) or obj is None:
        return obj
    return repr(obj)
