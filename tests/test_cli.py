"""The forcectl command driven as a user would: report and thresholds on recordings, config files, bad input."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
import yaml

from forcectl.cli import main
from forcectl.config import StructureTable
from forcectl.io.recording import SessionRecorder, read_recording


def write_recording(path, *, seed=0, assist=False, nerve_force=1.1, n=600, operating_name="facial_nerve"):
    """A 500 Hz recording: half on the nerve at ``nerve_force``, half on cortical bone, with sigma and U."""
    rng = np.random.default_rng(seed)
    with SessionRecorder(path, {"surgeon": "test", "assist": assist, "seed": seed, "control_rate_hz": 500.0}) as rec:
        for i in range(n):
            t = i * 0.002
            on_nerve = i < n // 2
            f = (nerve_force if on_nerve else 1.6) + 0.05 * rng.standard_normal()
            U = 0.8 if on_nerve else 1.3
            rec.write_tick(
                {
                    "t": t,
                    "tip": np.array([0.0, 0.0, -t * 1e-3]),
                    "force_norm": float(abs(f)),
                    "sigma": 0.7 if f < U else 0.5,
                    "regime": "contact" if f < U else "decay",
                    "operating": operating_name if on_nerve else "cortical_bone",
                    "U": U,
                    "drill_on": True,
                    "fault": "",
                }
            )
    return path


@pytest.fixture
def recordings(tmp_path):
    a = write_recording(tmp_path / "a.mcap", seed=0, assist=False, nerve_force=1.2)
    b = write_recording(tmp_path / "b.mcap", seed=1, assist=True, nerve_force=0.8)
    return a, b


def test_help_on_every_command(capsys):
    assert main(["--help"]) == 0
    for cmd in ("demo", "simulate", "study", "report", "thresholds"):
        assert main([cmd, "--help"]) == 0
        out = capsys.readouterr().out
        assert f"forcectl {cmd}" in out and "--config" in out


def test_report_prints_tables_writes_json_and_figures(tmp_path, recordings, capsys):
    out = tmp_path / "rep"
    js = tmp_path / "m.json"
    assert main(["report", *map(str, recordings), "--out-dir", str(out), "--json", str(js)]) == 0
    text = capsys.readouterr().out
    assert "facial_nerve" in text and "Pooled" in text
    data = json.loads(js.read_text())
    share = data["sessions"]["a"]["structures"]["facial_nerve"]["time_above_limit"]
    assert share == pytest.approx(1.0)  # 1.2 N +- 0.05 N is above the 1.0 N limit throughout
    assert data["pooled"]["with"]["structures"]["facial_nerve"]["time_above_limit"] == pytest.approx(0.0)
    assert data["sessions"]["a"]["structures"]["tegmen"]["time_above_limit"] is None
    for stem in ("force_sets", "tip_a", "decay_a"):
        assert (out / f"{stem}.png").stat().st_size > 1000
        assert (out / f"{stem}.svg").exists()


def test_thresholds_writes_a_table_the_controller_loads(tmp_path, recordings, capsys):
    out = tmp_path / "table.yaml"
    assert main(["thresholds", *map(str, recordings), "-o", str(out)]) == 0
    assert "facial_nerve" in capsys.readouterr().out
    table = StructureTable.from_yaml(out)
    assert table["facial_nerve"].force_threshold == pytest.approx((1.2 + 0.8) / 2, abs=0.01)
    assert table["cortical_bone"].force_threshold == pytest.approx(1.6, abs=0.01)
    assert table["tegmen"].force_threshold == StructureTable.default()["tegmen"].force_threshold
    from forcectl.admittance import RobotModel
    from forcectl.controller import SituationalAwareController

    ctl = SituationalAwareController(RobotModel.rems(), table=table)
    assert ctl.table.thresholds[0] == pytest.approx(table["facial_nerve"].force_threshold)
    assert ctl.classifier.table is table


def test_config_file_with_command_line_override(tmp_path, recordings, capsys):
    cfg = tmp_path / "cfg.yaml"
    js1, js2 = tmp_path / "1.json", tmp_path / "2.json"
    cfg.write_text(yaml.safe_dump({"report": {"json": str(js1), "no_figures": True, "structures": ["facial_nerve"]}}))
    assert main(["report", *map(str, recordings), "--config", str(cfg)]) == 0
    assert js1.exists()
    assert "tegmen" not in capsys.readouterr().out
    assert main(["report", *map(str, recordings), "--config", str(cfg), "--json", str(js2)]) == 0
    assert js2.exists()


def _error_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err  # one clear line, no traceback
    assert err[0].startswith("forcectl: error:")
    return err[0]


def test_missing_file(tmp_path, capsys):
    assert main(["report", str(tmp_path / "nope.mcap")]) == 1
    line = _error_line(capsys)
    assert "nope.mcap" in line and "no such file" in line


def test_corrupt_recording(tmp_path, capsys):
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"this is not an mcap file at all" * 10)
    assert main(["thresholds", str(bad)]) == 1
    assert "bad.mcap" in _error_line(capsys)


def test_unknown_structure_name(tmp_path, recordings, capsys):
    assert main(["report", str(recordings[0]), "--structures", "facial_nerve,brainstem"]) == 1
    line = _error_line(capsys)
    assert "brainstem" in line and "facial_nerve" in line
    odd = write_recording(tmp_path / "odd.mcap", operating_name="cochlea")
    assert main(["report", str(odd), "--no-figures"]) == 1
    line = _error_line(capsys)
    assert "odd.mcap" in line and "cochlea" in line


def test_invalid_config_values(tmp_path, recordings, capsys):
    cfg = tmp_path / "cfg.yaml"
    cfg.write_text(yaml.safe_dump({"study": {"seeds": -3}}))
    assert main(["study", "--config", str(cfg)]) == 1
    line = _error_line(capsys)
    assert "cfg.yaml" in line and "seeds" in line and "-3" in line
    cfg.write_text(yaml.safe_dump({"report": {"colour": "red"}}))
    assert main(["report", str(recordings[0]), "--config", str(cfg)]) == 1
    line = _error_line(capsys)
    assert "colour" in line and "unknown option" in line
    cfg.write_text("study: [unclosed")
    assert main(["study", "--config", str(cfg)]) == 1
    assert "not valid YAML" in _error_line(capsys)
    assert main(["study", "--duration", "abc"]) == 2  # a bad value on the command line is a usage error
    line = _error_line(capsys)
    assert "--duration" in line and "abc" in line
    assert main(["report", str(recordings[0]), "--operating-column", "closest"]) == 2
    assert "closest" in _error_line(capsys)


def test_bad_table_file(tmp_path, recordings, capsys):
    t = tmp_path / "t.yaml"
    t.write_text(yaml.safe_dump({"structures": [{"name": "x", "kind": "bone", "margin_mm": 0, "threshold_N": -1}]}))
    assert main(["report", str(recordings[0]), "--table", str(t)]) == 1
    line = _error_line(capsys)
    assert "t.yaml" in line and "-1" in line


def test_debug_shows_the_traceback(tmp_path):
    with pytest.raises(Exception, match="no such file"):
        main(["--debug", "report", str(tmp_path / "nope.mcap")])


def test_usage_error_exit_status(capsys):
    assert main(["frobnicate"]) == 2
    assert main(["report"]) == 2


def test_subprocess_entry_point(tmp_path, recordings):
    ok = subprocess.run(
        [sys.executable, "-m", "forcectl", "thresholds", *map(str, recordings), "-o", str(tmp_path / "t.yaml")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert ok.returncode == 0, ok.stderr
    assert (tmp_path / "t.yaml").exists()
    bad = subprocess.run(
        [sys.executable, "-m", "forcectl", "report", str(tmp_path / "missing.mcap")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert bad.returncode == 1
    assert "Traceback" not in bad.stderr
    assert bad.stderr.strip().count("\n") == 0 and "missing.mcap" in bad.stderr


def test_simulate_on_a_loaded_label_map(tmp_path, capsys):
    import nibabel as nib

    from forcectl.io.recording import read_recording
    from forcectl.twin import temporal_bone_phantom

    ph = temporal_bone_phantom()
    affine_mm = ph.affine.copy()
    affine_mm[:3, :] *= 1e3
    nii = tmp_path / "phantom.nii.gz"
    nib.save(nib.Nifti1Image(ph.labels.astype(np.int16), affine_mm), str(nii))
    mapping = tmp_path / "map.yaml"
    mapping.write_text(yaml.safe_dump({v[0]: k for k, v in ph.label_values.items()}))
    out = tmp_path / "s.mcap"
    args = ["simulate", "--anatomy", str(nii), "--anatomy-mapping", str(mapping), "--duration", "0.2", "-o", str(out)]
    assert main([*args, "--no-assist", "--seed", "3"]) == 0
    rec = read_recording(out)
    assert rec.metadata["assist"] is False and rec.metadata["seed"] == 3
    assert str(nii) in str(rec.metadata["anatomy"])
    assert len(rec.ticks) > 50
    capsys.readouterr()
    assert main(["simulate", "--anatomy", str(nii), "-o", str(out)]) == 1
    assert "anatomy-mapping" in _error_line(capsys)
    assert main(["simulate", "--anatomy", str(tmp_path / "none.nii"), "-o", str(out)]) == 1
    assert "none.nii" in _error_line(capsys)
    assert main(["simulate", "--duration", "0.1"]) == 2
    assert "--output" in _error_line(capsys)


def test_simulate_scene_writes_the_anatomy_for_foxglove(tmp_path):
    pytest.importorskip("skimage")
    from mcap.reader import make_reader

    plain, scene = tmp_path / "plain.mcap", tmp_path / "scene.mcap"
    assert main(["simulate", "--duration", "0.05", "--no-progress", "-o", str(plain)]) == 0
    assert main(["simulate", "--duration", "0.05", "--no-progress", "--scene", "-o", str(scene)]) == 0

    def anatomy_messages(path):
        with open(path, "rb") as f:
            return sum(1 for _ in make_reader(f).iter_messages(topics=["/forcectl/scene/anatomy"]))

    assert anatomy_messages(scene) >= 1
    assert anatomy_messages(plain) == 0
    import foxglove_schemas_protobuf.SceneUpdate_pb2 as su

    with open(scene, "rb") as f:
        tool = [m.data for _, _, m in make_reader(f).iter_messages(topics=["/forcectl/scene/tool"])]
    assert tool and len(su.SceneUpdate.FromString(tool[-1]).entities[0].cylinders) == 1  # the shaft
    assert read_recording(scene).metadata["robot"] == "rems"  # the replay's tool follows the REMS's joints
