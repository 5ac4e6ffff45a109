"""The tick encoder's records, byte for byte against a layout written field by field in Python."""

import struct

import numpy as np
import pytest

from forcectl.io.tickcodec import FIRST_FIELD, TickEncoder


def _varint(v):
    out = bytearray()
    while v >= 0x80:
        out.append((v & 0x7F) | 0x80)
        v >>= 7
    out.append(v)
    return bytes(out)


def _reference(columns, types, channel, rows, sequence0):
    """Each row's MCAP message record: numeric fields in column order (zeros too), then the non-empty strings."""
    records, times, offsets = [], [], []
    pos = 0
    for k, row in enumerate(rows):
        body = b""
        for i, (kind, v) in enumerate(zip(types, row, strict=True)):
            tag = _varint(((FIRST_FIELD + i) << 3) | (0 if kind == "boolean" else 1))
            if kind == "number":
                body += tag + struct.pack("<d", v)
            elif kind == "integer":
                body += tag + struct.pack("<q", v)
            elif kind == "boolean":
                body += tag + bytes([bool(v)])
        for i, (kind, v) in enumerate(zip(types, row, strict=True)):
            if kind == "string" and v:
                raw = v.encode()
                body += _varint(((FIRST_FIELD + i) << 3) | 2) + _varint(len(raw)) + raw
        t = row[columns.index("t")]
        ns = int(t * 1e9) if t > 0 else 0
        rec = struct.pack("<BQHIQQ", 5, 22 + len(body), channel, (sequence0 + k) & 0xFFFFFFFF, ns, ns) + body
        records.append(rec)
        times.append(ns)
        offsets.append(pos)
        pos += len(rec)
    return b"".join(records), times, offsets


def _rows(rng, n, strings):
    rows = []
    regimes = ["free", "contact", "high", ""] if strings == "changing" else ["contact"]
    for k in range(n):
        rows.append(
            [
                0.002 * k,  # t, 0 at the first tick (log time 0)
                float(rng.standard_normal()),
                regimes[(k // 3) % len(regimes)],
                int(rng.integers(-5, 5)),
                bool(k % 2),
                0.0 if k % 4 else -0.0,
                "tegmen" if k % 7 else "",
                float("nan") if k == 5 else 1.5,
            ]
        )
    return rows


COLUMNS = ["t", "x", "regime", "n", "flag", "zero", "operating", "y"]
TYPES = ["number", "number", "string", "integer", "boolean", "number", "string", "number"]


@pytest.mark.parametrize("strings", ["changing", "constant"])
@pytest.mark.parametrize("n", [1, 9, 50])
def test_records_are_the_field_by_field_layout(strings, n):
    rng = np.random.default_rng(n)
    rows = _rows(rng, n, strings)
    if strings == "constant":
        for r in rows:
            r[6] = "tegmen"
    enc = TickEncoder(COLUMNS, TYPES, channel_id=3)
    for sequence0 in (1, 2**32 - 3):
        block = enc.encode(rows, sequence0)
        data, times, offsets = _reference(COLUMNS, TYPES, 3, rows, sequence0)
        assert block.data == data
        assert block.log_times_ns.tolist() == times and block.offsets.tolist() == offsets
        assert block.entries.tolist() == [[t, o] for t, o in zip(times, offsets, strict=True)]


def test_records_without_string_columns():
    cols, types = ["t", "a", "b"], ["number", "integer", "boolean"]
    rows = [[0.5 + k, k * 7, k % 3 == 0] for k in range(12)]
    block = TickEncoder(cols, types, channel_id=1).encode(rows, 10)
    assert block.data == _reference(cols, types, 1, rows, 10)[0]
