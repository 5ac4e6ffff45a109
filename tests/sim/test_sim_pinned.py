"""Simulated sessions are pinned: refactors of the simulator, the loop and the safety layer keep them bit for bit.

Two short sessions (the phantom with an erratic surgeon and the assistance, a drawn anatomy with a
novice without it) are recorded and every recorded column except the timing columns
(``compute_s``, ``period_s``) is hashed. The digests were computed on the code before the
simulated backends stepped the world in their own kernel and the hand checked its values in
its kernel; a change that means to change the sessions updates them (and says so in its
commit message), any other change must leave them as they are. The figures depend on the
floating-point arithmetic of this platform (x86-64, the pinned NumPy and numba); interpreted
runs (``NUMBA_DISABLE_JIT=1``) are compared with the compiled ones by the agreement tests.

``python tests/sim/test_sim_pinned.py`` prints the digests of the current code.
"""

from __future__ import annotations

import hashlib
import os
import platform
import sys
import tempfile
from pathlib import Path

import pytest

from forcectl.io.recording import read_recording
from forcectl.sim import DrillingPlan, run_session

TIMING_COLUMNS = ("compute_s", "period_s")
DURATION_S = 1.0

#: name -> (anatomy, surgeon, assist, seed)
SESSIONS = {
    "phantom-erratic-with": ("phantom", "erratic", True, 5),
    "drawn1-novice-without": ("drawn1", "novice", False, 2),
}

PINNED = {
    "phantom-erratic-with": "c462528688b6846ab568b975d18645bdeda504c61f9dcc4e96f2b9c912fa4107",
    "drawn1-novice-without": "5a57c29fd546ba34999ccfd987e5f9cbe7b39221a497f044246f02165fae19c1",
}


def recording_digest(path: str | os.PathLike[str]) -> str:
    """SHA-256 over every recorded column but the timing ones, in column order (name, then values)."""
    ticks = read_recording(path).ticks
    h = hashlib.sha256()
    for col in ticks.columns:
        if col in TIMING_COLUMNS:
            continue
        v = ticks[col].to_numpy()
        h.update(col.encode())
        h.update(v.tobytes() if v.dtype.kind in "fiub" else "\x00".join(map(str, v)).encode())
    return h.hexdigest()


def _anatomy(name: str):
    if name == "phantom":
        from forcectl.twin.phantom import temporal_bone_phantom

        return temporal_bone_phantom()
    from forcectl.twin.family import drawn_anatomy

    return drawn_anatomy(int(name.removeprefix("drawn")))


def session_digest(key: str, folder: Path) -> str:
    """Record the pinned session ``key`` into ``folder`` and return its digest."""
    anatomy_name, surgeon, assist, seed = SESSIONS[key]
    anatomy = _anatomy(anatomy_name)
    path = folder / f"{key}.mcap"
    plan = DrillingPlan.from_anatomy(anatomy)
    run_session(anatomy, surgeon, assist, seed=seed, duration=DURATION_S, recording=path, plan=plan, progress=False)
    return recording_digest(path)


@pytest.mark.skipif(
    os.environ.get("NUMBA_DISABLE_JIT") == "1" or platform.machine() not in ("x86_64", "AMD64"),
    reason="the digests are of compiled runs on x86-64",
)
@pytest.mark.parametrize("key", sorted(SESSIONS))
def test_session_recording_is_pinned(tmp_path, key):
    assert session_digest(key, tmp_path) == PINNED[key]


if __name__ == "__main__":
    with tempfile.TemporaryDirectory() as tmp:
        for name in sorted(SESSIONS):
            print(f'    "{name}": "{session_digest(name, Path(tmp))}",', file=sys.stdout)
