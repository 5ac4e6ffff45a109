"""The MCAP writer's message index records: the small-block path lays out the same bytes as numpy's."""

import numpy as np
import pytest


@pytest.mark.parametrize("n", [1, 3, 8, 9, 40])
def test_small_message_indexes_equal_the_numpy_layout(monkeypatch, n):
    from forcectl.io import _mcap

    rng = np.random.default_rng(n)
    times = np.sort(rng.integers(0, 2**60, n)).astype(np.uint64)
    offsets = np.cumsum(rng.integers(30, 300, n)).astype(np.uint64) - np.uint64(30)
    block = _mcap.MessageBlock(4, b"x" * int(offsets[-1] + 300), times, offsets)
    for start in (0, 12345):
        got = _mcap._message_index(4, [block], {id(block): start})
        monkeypatch.setattr(_mcap, "_SMALL_INDEX", 0)
        want = _mcap._message_index(4, [block], {id(block): start})
        monkeypatch.undo()
        assert got == want
        entries = np.frombuffer(got[15:], dtype="<u8").reshape(-1, 2)
        assert entries[:, 0].tolist() == times.tolist() and entries[:, 1].tolist() == (offsets + start).tolist()


def test_entries_given_with_the_block_equal_the_numpy_layout():
    from forcectl.io import _mcap

    rng = np.random.default_rng(0)
    entries = np.empty((40, 2), dtype="<u8")
    entries[:, 0] = np.sort(rng.integers(0, 2**60, 40))
    entries[:, 1] = np.cumsum(rng.integers(30, 300, 40)) - 30
    given = _mcap.MessageBlock(2, b"x" * int(entries[-1, 1] + 300), entries[:, 0], entries[:, 1], entries)
    plain = _mcap.MessageBlock(2, given.data, entries[:, 0].copy(), entries[:, 1].copy())
    before = entries.copy()
    for start in (0, 777):
        got = _mcap._message_index(2, [given], {id(given): start})
        assert got == _mcap._message_index(2, [plain], {id(plain): start})
    assert (entries == before).all()  # the block's own entries are left as they were
