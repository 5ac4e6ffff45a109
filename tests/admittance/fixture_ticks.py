"""Record virtual-fixture ticks of two simulated sessions: the inputs of ``VirtualFixtures.rows`` and its rows.

``python tests/admittance/fixture_ticks.py OUT.npz`` runs a 40 s novice session
on the phantom and a 30 s erratic session on drawn anatomy 1 (both assisted,
fixtures on) with ``VirtualFixtures.rows`` wrapped, and stores 210 of the ticks
it was called on, evenly spread (150 with rows, 40 with a distance and a feed
row, 20 without rows: the distances, the tip, the contact, J, F_T, and the
rows, active fixtures and feed row it gave) with the twins' registrations. ``data/fixture_ticks.npz`` was written so by the
NumPy implementation of the rows, before they were compiled; the tests
require the kernel to give the same rows from the same inputs. Run on the
current code, only ticks whose rows are still built in Python are recorded.
"""

from __future__ import annotations

import sys
from typing import Any

import numpy as np

import forcectl.admittance.fixtures as fx
from forcectl.sim import DrillingPlan, run_session
from forcectl.twin.family import drawn_anatomy
from forcectl.twin.phantom import temporal_bone_phantom

SESSIONS = (("phantom", "novice", 0, 40.0), ("drawn1", "erratic", 2, 30.0))


def record(rec: list[dict[str, Any]]) -> None:
    """Wrap ``VirtualFixtures.rows`` so that every call appends its inputs and outputs to ``rec``."""
    rows = fx.VirtualFixtures.rows

    def recording(self: Any, state: Any, J: Any, F_T: Any = None) -> Any:
        out = rows(self, state, J, F_T)
        rec.append(
            {
                "registration": self.twin.registration,
                "burr_radius": self.twin.burr_radius,
                "distances": np.array(state.distances),
                "tip": np.array(state.tip_patient),
                "contact": bool(state.classification.in_contact),
                "J": np.array(J),
                "F_T": np.array(F_T),
                "rows": out,
                "active": sum(1 << self.names.index(n) for n in self.active),
                "feed": -1 if self.feed is None else self.names.index(self.feed),
            }
        )
        return out

    fx.VirtualFixtures.rows = recording  # type: ignore[method-assign]


def evenly(items: list[Any], n: int) -> list[Any]:
    return [items[i] for i in np.linspace(0, len(items) - 1, min(n, len(items))).astype(int)] if items else []


def main(path: str) -> None:
    rec: list[dict[str, Any]] = []
    record(rec)
    out: dict[str, np.ndarray] = {}
    for key, surgeon, seed, duration in SESSIONS:
        anatomy = temporal_bone_phantom() if key == "phantom" else drawn_anatomy(1)
        rec.clear()
        plan = DrillingPlan.from_anatomy(anatomy)
        run_session(anatomy, surgeon, True, seed=seed, duration=duration, plan=plan, progress=False)
        with_rows = [r for r in rec if r["rows"] is not None]
        both = [r for r in with_rows if r["active"] and r["feed"] >= 0]  # a distance row and the feed row
        ticks = evenly(with_rows, 150) + evenly(both, 40) + evenly([r for r in rec if r["rows"] is None], 20)
        nf = int(anatomy.structures.fixture_mask.sum())
        nv = ticks[0]["J"].shape[1]
        A = np.full((len(ticks), nf + 1, nv), np.nan)
        b = np.full((len(ticks), nf + 1), np.nan)
        for i, r in enumerate(ticks):
            if r["rows"] is not None:
                A[i, : r["rows"][0].shape[0]] = r["rows"][0]
                b[i, : r["rows"][1].size] = r["rows"][1]
        out[f"{key}-registration"] = ticks[0]["registration"]
        out[f"{key}-burr_radius"] = np.array(ticks[0]["burr_radius"])
        for name in ("distances", "tip", "contact", "J", "F_T", "active", "feed"):
            out[f"{key}-{name}"] = np.array([r[name] for r in ticks])
        out[f"{key}-rows"] = np.array([0 if r["rows"] is None else r["rows"][1].size for r in ticks])
        out[f"{key}-A"], out[f"{key}-b"] = A, b
        print(key, len(rec), "calls,", len(with_rows), "with rows")
    np.savez_compressed(path, **out)


if __name__ == "__main__":
    main(sys.argv[1])
