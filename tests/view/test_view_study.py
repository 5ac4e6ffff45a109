"""``forcectl study --scene``: every session's recording carries the Foxglove scene, named by profile/condition/seed."""

import pytest

pytest.importorskip("skimage")
pytest.importorskip("foxglove_schemas_protobuf")

from forcectl.cli import main  # noqa: E402
from forcectl.io import read_recording  # noqa: E402
from forcectl.io.scene import ANATOMY_TOPIC, TOOL_TOPIC  # noqa: E402


def _topics(path):
    from mcap.reader import make_reader

    with open(path, "rb") as fh:
        return {c.topic: n for c, n in _counts(make_reader(fh))}


def _counts(reader):
    summary = reader.get_summary()
    for cid, n in summary.statistics.channel_message_counts.items():
        yield summary.channels[cid], n


def test_study_scene_writes_the_scene_into_every_recording(tmp_path):
    out = tmp_path / "study"
    args = ["study", "--profiles", "novice", "--seeds", "1", "--duration", "0.05", "--serial", "--no-figures"]
    assert main([*args, "--no-progress", "--scene", "--out-dir", str(out)]) == 0
    names = sorted(p.name for p in (out / "recordings").glob("*.mcap"))
    assert names == ["novice-with-s000.mcap", "novice-without-s000.mcap"]
    for name in names:
        path = out / "recordings" / name
        topics = _topics(path)
        assert topics[ANATOMY_TOPIC] >= 1 and topics[TOOL_TOPIC] >= 1 and topics["/forcectl/tick"] >= 20
        rec = read_recording(path)
        assert rec.metadata["robot"] == "rems" and rec.metadata["study_spec"]["options"] == [["scene", True]]


def test_study_scene_refuses_anatomies(capsys):
    assert main(["study", "--scene", "--anatomies", "2", "--seeds", "1", "--duration", "0.05"]) == 2
    assert "--scene" in capsys.readouterr().err
