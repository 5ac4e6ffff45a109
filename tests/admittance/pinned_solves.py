"""Seeded solver ticks whose outputs are pinned bit for bit (``data/pinned_solves.npz``).

The ticks run in order through one solver per (robot, backend), so the box
solver's warm start carries from tick to tick as in a session. Each tick mixes
what a control tick hands the solver: a safety window (writable or read-only,
sometimes absent), the Jacobian given or not, and virtual-fixture rows, some of
which cannot all hold (the relaxations). ``python tests/admittance/pinned_solves.py
OUT.npz`` writes the outputs of the forcectl on the path; the pinned file was
written by the solver before its workspaces became named records, and
``test_admittance_pinned.py`` requires the current solver to reproduce it exactly.
"""

from __future__ import annotations

import sys
from collections.abc import Iterator
from typing import Any

import numpy as np

from forcectl.admittance import AdmittanceSolver, RobotModel

DT = 0.002
CASES = (("rems", "boxqp"), ("panda", "boxqp"), ("ur5", "boxqp"), ("rems", "daqp"))
N_TICKS = 60


def robot(name: str) -> RobotModel:
    """The robot model of a case."""
    return RobotModel.rems() if name == "rems" else RobotModel.from_example_robot_data(name)


def ticks(model: RobotModel, seed: int) -> Iterator[dict[str, Any]]:
    """The seeded ticks: keyword arguments of ``solve_result`` (q, F_H, sigma, dt first)."""
    rng = np.random.default_rng(seed)
    lo, hi = np.array(model.q_lower), np.array(model.q_upper)
    nv = model.nv
    q = rng.uniform(lo + 0.2 * (hi - lo), hi - 0.2 * (hi - lo))
    for k in range(N_TICKS):
        q = np.clip(q + rng.normal(size=q.size) * 0.01 * (hi - lo), lo, hi)  # a wandering configuration
        F = rng.normal(size=6) * np.array([8.0, 8.0, 8.0, 0.3, 0.3, 0.3])
        kw: dict[str, Any] = {"q": q.copy(), "F_H": F, "sigma": float(rng.choice([0.3, 0.7, 1.0, 1.7])), "dt": DT}
        if k % 3 != 0:  # the safety window around a previous command
            c = rng.normal(size=nv) * 0.01
            wl, wu = c - 0.02, c + 0.02
            if k % 3 == 2:
                wl.setflags(write=False)
                wu.setflags(write=False)
            kw["dq_lower"], kw["dq_upper"] = wl, wu
        if k % 2 == 0:
            kw["J"] = model.jacobian(q)
        if k % 4 == 1:  # fixture rows n' J_p dq >= b: approach bounds, now and then a retreat too fast to hold
            m = int(rng.integers(1, 4))
            N = rng.normal(size=(m, 3))
            N /= np.linalg.norm(N, axis=1, keepdims=True)
            kw["A_ineq"] = N @ model.jacobian(q)[:3]
            kw["b_ineq"] = rng.choice([-0.004, -0.001, 0.0, 0.002, 0.5], size=m)
        yield kw


def outputs() -> dict[str, np.ndarray]:
    """Every case's dq, objective, box, enforced right-hand side, status and relaxation, tick by tick."""
    out: dict[str, np.ndarray] = {}
    for seed, (name, backend) in enumerate(CASES):
        model = robot(name)
        solver = AdmittanceSolver(model, backend=backend)
        rows: dict[str, list[Any]] = {k: [] for k in ("dq", "objective", "lower", "upper", "b", "status", "relax")}
        for kw in ticks(model, seed):
            r = solver.solve_result(**kw)
            rows["dq"].append(r.dq)
            rows["objective"].append(r.objective)
            rows["lower"].append(r.lower)
            rows["upper"].append(r.upper)
            rows["b"].append(np.full(3, np.nan) if r.b_ineq is None else np.pad(r.b_ineq, (0, 3 - r.b_ineq.size)))
            rows["status"].append(r.status)
            rows["relax"].append(r.relaxation)
        H, f, lower, upper = solver.qp(model.q_neutral, [2.0, -1.0, 0.5, 0.1, 0.0, 0.0], 1.0, DT)
        rows["qp"] = [np.concatenate([H.ravel(), f, lower, upper])]
        for k, v in rows.items():
            out[f"{name}-{backend}-{k}"] = np.array(v)
    return out


if __name__ == "__main__":
    np.savez(sys.argv[1], **outputs())
