"""The solver reproduces, bit for bit, the outputs pinned before its workspaces became named records."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from pinned_solves import CASES, outputs

PINNED = Path(__file__).parent / "data" / "pinned_solves.npz"


@pytest.fixture(scope="module")
def now() -> dict[str, np.ndarray]:
    return outputs()


@pytest.mark.parametrize(("robot", "backend"), CASES)
def test_solver_outputs_equal_the_pinned_ones_exactly(now, robot, backend):
    """dq, objective, box, enforced rows, status and relaxation over 60 warm-started ticks, and one QP."""
    pinned = np.load(PINNED)
    keys = [k for k in pinned.files if k.startswith(f"{robot}-{backend}-")]
    assert len(keys) == 8
    for k in keys:
        np.testing.assert_array_equal(now[k], pinned[k], err_msg=k, strict=True)
    statuses = set(pinned[f"{robot}-{backend}-status"])
    if robot == "rems":
        assert statuses == {"solved", "relaxed: retreat"}  # the ticks reach the relaxation too
