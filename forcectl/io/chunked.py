"""The earlier tick formats, still written on request and always read: chunked ``forcectl.TickBatch`` and per-tick JSON.

* ``tick_format="json"`` / ``"binary"``: one ``forcectl.TickBatch`` JSON message per
  chunk holding its ticks column-wise (``"columns"``: JSON arrays, or base64 of the
  little-endian float64 values for the numeric columns with ``"format": "b64f8"``).
* ``tick_format="per_tick"``: one JSON object per tick (schema ``forcectl.Tick`` as a JSON schema).

Foxglove cannot plot the chunked layout (a message holds ~50 ticks); the default
``"foxglove"`` format (:mod:`forcectl.io.tickcodec`) replaced it.
"""

from __future__ import annotations

import base64
import json
from collections.abc import Sequence
from typing import Any

import numpy as np

from ._mcap import MessageBlock, single_block
from .values import json_default, ns

__all__ = ["BATCH_SCHEMA", "batch_block", "json_schema", "json_tick_blocks"]

BATCH_SCHEMA = {
    "type": "object",
    "title": "forcectl.TickBatch",
    "description": "Control ticks of one chunk, column-wise (see forcectl.io.chunked).",
    "properties": {
        "t0": {"type": "number"},
        "n": {"type": "integer"},
        "format": {"type": "string", "enum": ["json", "b64f8"]},
        "types": {"type": "object"},
        "columns": {"type": "object"},
    },
    "required": ["t0", "n", "format", "columns"],
}


def json_schema(name: str, columns: Sequence[str], types: Sequence[str]) -> bytes:
    """The JSON schema of the tick channel: ``forcectl.Tick`` (per tick) or ``forcectl.TickBatch``."""
    if name == "forcectl.Tick":
        props = {k: {"type": v} for k, v in zip(columns, types, strict=True)}
        schema: dict[str, Any] = {"type": "object", "title": name, "properties": props, "required": ["t"]}
    else:
        schema = BATCH_SCHEMA
    return json.dumps(schema).encode()


def batch_block(
    rows: list[list[Any]],
    columns: Sequence[str],
    types: Sequence[str],
    binary: bool,
    t0: float,
    channel_id: int,
    sequence: int,
) -> MessageBlock:
    """The ``forcectl.TickBatch`` message of ``rows`` (``binary``: numeric columns as base64 float64)."""
    out: dict[str, Any] = {}
    if binary:
        # column-wise in one transpose; numeric columns as one (n_numeric, n_rows) float64 block
        by_col = list(zip(*rows, strict=True))
        numeric = [i for i, k in enumerate(types) if k in ("number", "integer")]
        packed: dict[int, str] = {}
        if numeric:
            arr = np.array([by_col[i] for i in numeric], dtype="<f8")
            for j, i in enumerate(numeric):
                packed[i] = base64.b64encode(arr[j].tobytes()).decode()
        for i, name in enumerate(columns):
            out[name] = packed[i] if i in packed else list(by_col[i])
    else:
        out = dict(zip(columns, map(list, zip(*rows, strict=True)), strict=True))
    msg = {
        "t0": t0,
        "n": len(rows),
        "format": "b64f8" if binary else "json",
        "types": dict(zip(columns, types, strict=True)),
        "columns": out,
    }
    data = json.dumps(msg, default=json_default).encode()
    return single_block(channel_id, sequence, ns(t0), data)


def json_tick_blocks(
    rows: list[list[Any]], columns: Sequence[str], t_index: int, channel_id: int, sequence0: int
) -> list[MessageBlock]:
    """One JSON object per tick (``tick_format="per_tick"``), sequence numbers from ``sequence0``."""
    return [
        single_block(
            channel_id,
            sequence0 + k,
            ns(float(r[t_index])),
            json.dumps(dict(zip(columns, r, strict=True)), default=json_default).encode(),
        )
        for k, r in enumerate(rows)
    ]
