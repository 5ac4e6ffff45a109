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


def test_a_layout_error_on_the_writers_thread_is_raised_and_the_writer_keeps_going(monkeypatch, tmp_path):
    """The chunk is laid out on the writer's thread: an error there reaches the caller, nothing hangs."""
    from forcectl.io import _mcap

    def broken(channel_id, blocks, start_of):
        raise ValueError("broken index")

    with open(tmp_path / "x.mcap", "wb") as f:
        w = _mcap.McapFileWriter(f, "", thread=True)
        w.start(profile="", library="test")
        block = _mcap.single_block(1, 0, 5, b"abc")
        monkeypatch.setattr(_mcap, "_message_index", broken)
        w.write_chunk([block])
        with pytest.raises(OSError, match="cannot lay out the chunk .*broken index"):
            w.wait()
        monkeypatch.undo()
        w.write_chunk([_mcap.single_block(1, 1, 6, b"def")], wait=True)  # the thread is still there
        assert w.n_chunks == 1
        w.finish()
