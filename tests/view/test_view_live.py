"""The live path with the real control loop: the simulator's ControlLoop feeds the view through its subscriber."""

import socket

import numpy as np
import pytest
from view_helpers import free_port

pytest.importorskip("viser")
pytest.importorskip("skimage")

from forcectl.cli import main  # noqa: E402
from forcectl.io import read_recording  # noqa: E402
from forcectl.sim.runner import run_session  # noqa: E402
from forcectl.view.app import SessionView, ViewSubscriber  # noqa: E402


@pytest.mark.slow
def test_simulated_session_feeds_the_view_every_tick(tmp_path, phantom):
    view = SessionView(phantom, {}, port=free_port())
    try:
        sub = ViewSubscriber(view)
        res = run_session(phantom, duration=1.0, recording=tmp_path / "s.mcap", subscribers=[sub], progress=False)
        rec = read_recording(tmp_path / "s.mcap")
        assert view.n_fed == res.n_ticks == len(rec.ticks)  # the queue was large enough: nothing dropped
        view.render()
        last = rec.ticks.iloc[-1]
        assert view.gui_sigma.value == f"{last['sigma']:.3f}" and view.gui_t.value == f"{last['t']:.3f}"
        assert view.gui_regime.value == last["regime"]
        T = np.asarray(rec.metadata["T_base_from_patient"])
        np.testing.assert_allclose(view._R_pb, T[:3, :3].T)  # the registration reached the view first
    finally:
        view.close()


def test_simulate_view_port_in_use_fails_before_work(tmp_path, capsys):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        out = tmp_path / "x.mcap"
        args = ["simulate", "--duration", "1", "-o", str(out), "--view", "--view-port", str(port), "--no-progress"]
        assert main(args) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"port {port}" in err[0]
    assert not out.exists()


@pytest.mark.slow
@pytest.mark.serial  # a wall-clock lab run judged by how many ticks reached the view
def test_run_view_feeds_the_view_and_records_the_scene(tmp_path, monkeypatch):
    """``forcectl run --view`` on the simulated lab: the view gets the robot model and the registration,
    every tick is offered to it, and the recording carries the tool and the drilled bone like simulate's."""
    from pathlib import Path

    import forcectl.view.live as live_mod
    from forcectl.io.scene import ANATOMY_TOPIC, TOOL_TOPIC
    from forcectl.view.replay import robot_of

    started = {}
    real_start = live_mod.start_live_view

    def spy(*args, **kwargs):
        started["live"] = real_start(*args, **kwargs)
        return started["live"]

    monkeypatch.setattr(live_mod, "start_live_view", spy)
    out = tmp_path / "lab.mcap"
    config = Path(__file__).resolve().parents[2] / "examples" / "lab-sim.yaml"
    port = free_port()
    args = ["run", "--config", str(config), "--recording", str(out), "--duration", "1.5", "--engage", "api"]
    assert main([*args, "--view", "--view-port", str(port)]) == 0
    view, _ = started["live"]
    rec = read_recording(out)
    assert view.n_fed > 0.9 * len(rec.ticks) > 0  # fed through the loop's queue (a few may be dropped)
    assert view.robot is not None and robot_of(rec.metadata) is not None  # the shaft follows the joints
    T = np.asarray(rec.metadata["T_base_from_patient"])
    np.testing.assert_allclose(view._R_pb, T[:3, :3].T)  # the lab's registration reached the view
    from mcap.reader import make_reader

    with open(out, "rb") as fh:
        counts = {}
        for _, channel, _ in make_reader(fh).iter_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
    assert counts[TOOL_TOPIC] >= 20 and counts[ANATOMY_TOPIC] >= 1  # the tool at 30 Hz, the bone's tiles


def test_run_view_port_in_use_fails_before_the_robot_starts(tmp_path, capsys, monkeypatch):
    from pathlib import Path

    import forcectl.lab as lab_pkg

    def no_lab(*args, **kwargs):
        raise AssertionError("the lab was started although the view's port is taken")

    monkeypatch.setattr(lab_pkg, "run_lab", no_lab)
    config = Path(__file__).resolve().parents[2] / "examples" / "lab-sim.yaml"
    out = tmp_path / "lab.mcap"
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        args = ["run", "--config", str(config), "--recording", str(out), "--view", "--view-port", str(port)]
        assert main(args) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"port {port}" in err[0]
    assert not out.exists()
