"""A controller run with a latched fault, recorded and killed with SIGKILL, reads back up to its last chunk."""

import textwrap

import numpy as np
import pytest
from sigkill_helpers import run_and_sigkill

from forcectl.io import read_recording

CHILD = textwrap.dedent(
    """
    import sys, numpy as np
    from forcectl.io import SessionRecorder
    from forcectl.safety.injection import Scenario, run_scenario

    rec = SessionRecorder(sys.argv[1], {"run": "safety-kill"}, chunk_duration_s=0.1)
    state = {"n": 0, "faulted": False}

    def on_tick(r):
        rec.write_tick({"t": r.t, "dq": np.asarray(r.dq), "sigma": r.sigma, "stopped": bool(r.stopped),
                        "fault": "" if r.fault is None else r.fault.signal})
        if r.fault is not None and not state["faulted"]:
            state["faulted"] = True
            rec.write_event(r.t, "fault", str(r.fault), signal=r.fault.signal)
        state["n"] += 1
        if state["n"] == 600:
            print("ready", flush=True)
        if state["n"] % 50 == 0:
            with open(sys.argv[2], "w") as fh:
                fh.write(repr(r.t))

    # a corrupted joint reading at 0.45 s latches a fault; the loop keeps running (and recording) until killed
    run_scenario(Scenario("kill", "fault", 0.002, onset_s=0.4, q_fault=(3, float("nan")), duration_s=120.0),
                 on_tick=on_tick)
    """
)


@pytest.mark.serial  # SIGKILLs a running session process
def test_sigkill_mid_run_keeps_the_fault_and_loses_at_most_100_ms(tmp_path):
    path = tmp_path / "killed.mcap"
    last_t = run_and_sigkill(CHILD, path, tmp_path / "progress.txt")
    r = read_recording(path)
    assert r.truncated and r.metadata == {"run": "safety-kill"}
    t = r.ticks["t"].to_numpy()
    np.testing.assert_allclose(np.diff(t), 0.002, atol=1e-9)
    assert t[-1] >= last_t - 0.1 - 0.002 - 1e-9  # at most 100 ms (+ one tick) lost
    # the fault survived the kill: the event, and every tick from it on stopped with zero velocity
    ev = r.events[r.events["kind"] == "fault"]
    assert len(ev) == 1 and ev["signal"].iloc[0] == "q"
    t_fault = float(ev["t"].iloc[0])
    assert abs(t_fault - (0.05 + 0.4 + 0.002)) < 0.0021
    after = r.ticks[r.ticks["t"] >= t_fault - 1e-9]
    assert len(after) > 10 and (after["fault"] == "q").all() and after["stopped"].all()
    dq = after[[c for c in r.ticks.columns if c.startswith("dq_")]].to_numpy()
    assert dq.shape[1] == 5 and not np.any(dq)
