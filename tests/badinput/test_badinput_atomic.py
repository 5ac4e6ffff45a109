"""forcectl.io.atomic: complete-or-absent outputs, and outputs that are inputs; fault counting of recordings."""

from __future__ import annotations

import os

import pandas as pd
import pytest

from forcectl.errors import ConfigError
from forcectl.io.atomic import atomic_output, refuse_inputs, same_file, write_text_atomic
from forcectl.study.session import fault_counts


def test_complete_or_absent(tmp_path):
    target = tmp_path / "out.json"
    target.write_text("old")
    with pytest.raises(RuntimeError), atomic_output(target) as tmp:
        assert tmp.parent == tmp_path and tmp.name.startswith(".out.json.") and tmp.suffix == ".json"
        tmp.write_text("half")
        raise RuntimeError("writer failed")
    assert target.read_text() == "old" and os.listdir(tmp_path) == ["out.json"]
    write_text_atomic(target, "new")
    assert target.read_text() == "new" and os.listdir(tmp_path) == ["out.json"]


def test_writer_that_leaves_no_file(tmp_path):
    target = tmp_path / "r.mcap"
    with pytest.raises(OSError, match="no file"), atomic_output(target) as tmp:
        tmp.unlink()
    assert not target.exists()


def test_mode_of_the_replaced_file_and_new_folders(tmp_path):
    target = tmp_path / "t.yaml"
    target.write_text("a")
    target.chmod(0o600)
    write_text_atomic(target, "b")
    assert target.stat().st_mode & 0o777 == 0o600
    deep = tmp_path / "new" / "folder" / "x.json"
    write_text_atomic(deep, "{}")
    assert deep.read_text() == "{}"


def test_same_file_and_refuse_inputs(tmp_path):
    a = tmp_path / "a.mcap"
    a.write_bytes(b"x")
    (tmp_path / "hard").hardlink_to(a)
    (tmp_path / "soft").symlink_to(a)
    assert same_file(a, tmp_path / "hard") and same_file(a, tmp_path / "soft")
    assert same_file(a, tmp_path / "." / "a.mcap") and not same_file(a, tmp_path / "b.mcap")
    with pytest.raises(ConfigError, match="also an input"):
        refuse_inputs("--output", tmp_path / "hard", [None, a])
    with pytest.raises(ConfigError, match="folder"):
        refuse_inputs("--output", tmp_path, [a])
    refuse_inputs("--output", tmp_path / "b.mcap", [a])
    refuse_inputs("--output", None, [a])


@pytest.mark.parametrize(
    ("faults", "ticks", "episodes"),
    [
        ([], 0, 0),
        (["", "", ""], 0, 0),
        (["F_T", "F_T", "", "wrist", ""], 3, 2),
        (["F_T", "", "F_T", "", "F_T"], 3, 3),
        ([None, "solver", "solver"], 2, 1),
    ],
)
def test_fault_counts(faults, ticks, episodes):
    assert fault_counts(pd.DataFrame({"fault": faults})) == (ticks, episodes)


def test_fault_counts_without_the_column():
    assert fault_counts(pd.DataFrame({"t": [0.0]})) == (0, 0)


def test_unwritable_outputs_are_refused_before_work(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(ConfigError, match="not a folder"):
        refuse_inputs("--json", blocker / "sub" / "out.json", [])
    if os.geteuid() != 0:  # root writes anywhere
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o500)
        with pytest.raises(ConfigError, match="no permission"):
            refuse_inputs("--json", ro / "out.json", [])
    refuse_inputs("--json", tmp_path / "new" / "deeper" / "out.json", [])  # folders to be created are fine
    with pytest.raises(OSError) as info, atomic_output(blocker / "out.json"):
        pass
    assert info.value.filename == str(blocker / "out.json")
