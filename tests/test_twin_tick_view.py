"""The twin's tick read later (``DigitalTwin.tick_view``) is the state ``update`` returns at that tick.

The controller's compiled tick runs the twin's kernel itself and keeps a
``TwinTick``, which builds the ``TwinState`` and the classification only when
asked; drilling, refreshes and later ticks in between must change none of it.
"""

from __future__ import annotations

import dataclasses
import os

import numpy as np

from forcectl.twin.phantom import temporal_bone_phantom
from forcectl.twin.state import TwinState, TwinTick
from forcectl.twin.twin import DigitalTwin
from forcectl.twin.twin_kernel import twin_tick

INTERPRETED = os.environ.get("NUMBA_DISABLE_JIT") == "1"
TICKS = 60 if INTERPRETED else 240


def _same(a, b) -> bool:
    if isinstance(a, np.ndarray):
        return isinstance(b, np.ndarray) and np.array_equal(a, b)
    return a == b


def test_a_tick_view_read_after_later_ticks_is_the_state_of_its_tick():
    anatomy = temporal_bone_phantom(seed=0)
    eager = DigitalTwin(anatomy, refresh_rate_hz=100.0)
    lazy = DigitalTwin(anatomy, refresh_rate_hz=100.0)
    states, views = [], []
    for k in range(TICKS):  # down into the bone and along it, drilling: removal, injury counts, refreshes
        t = 0.002 * k
        p = np.array([2e-4 * np.sin(k / 20.0), 0.0, 1.5e-3 - 2.5e-3 * k / TICKS])
        F = 0.9 if k % 7 else 0.1  # in and out of contact
        states.append(eager.update(p, F, t))
        mode, refresh_due = lazy.begin_tick(t)
        out = np.empty(len(lazy.names) + 6)
        x, y, z = lazy.base_to_patient(p)
        found = twin_tick(x, y, z, mode, F, refresh_due, out, *lazy.tick_kernel_state)
        out.setflags(write=False)
        views.append(lazy.tick_view(out, found, F, t, refresh_due))
        assert lazy.t == eager.t == t
    assert any(s.fields_refreshed for s in states) and any(s.removed_voxels for s in states)
    assert len({s.operating for s in states}) > 1
    for k, (s, v) in enumerate(zip(states, views, strict=True)):  # read only now
        assert isinstance(v, TwinTick)
        assert v.classification == s.classification, k
        assert np.array_equal(v.distances, s.distances), k
        state = v.state
        assert state is v.state  # built once
        for f in dataclasses.fields(TwinState):
            assert _same(getattr(state, f.name), getattr(s, f.name)), (k, f.name)
        for a in (state.distances, state.tip_patient, state.normal):
            assert not a.flags.writeable
    assert np.array_equal(eager.burr.removed_voxels, lazy.burr.removed_voxels)
