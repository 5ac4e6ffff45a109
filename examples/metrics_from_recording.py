"""Force metrics of a recording: contact / high / undesired sets and the share of time above the safety limit."""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np

from forcectl.config import StructureTable
from forcectl.io import SessionRecorder, read_recording
from forcectl.metrics import compute_metrics, derive_thresholds

RATE_HZ = 500.0  # control rate of the recording [Hz]
DURATION = 4.0  # recorded time [s]
NERVE_FORCE = 1.1  # mean |F_T| while drilling near the facial nerve [N] (its safety limit is 1.0 N)
BONE_FORCE = 1.2  # mean |F_T| on cortical bone [N] (safety limit 1.5 N)
NOISE = 0.25  # standard deviation of the force [N]


def write_example(path: Path, seed: int = 0) -> None:
    """Write a recording: first half on cortical bone, second half near the nerve."""
    rng = np.random.default_rng(seed)
    n = int(DURATION * RATE_HZ)
    with SessionRecorder(path, {"surgeon": "example", "assist": False, "control_rate_hz": RATE_HZ}) as rec:
        for i in range(n):
            nerve = i >= n // 2
            force = abs((NERVE_FORCE if nerve else BONE_FORCE) + NOISE * rng.standard_normal())
            rec.write_tick(
                {
                    "t": i / RATE_HZ,
                    "force_norm": force,
                    "operating": "facial_nerve" if nerve else "cortical_bone",
                    "drill_on": True,
                }
            )


def main() -> None:
    table = StructureTable.default()
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "session.mcap"
        write_example(path)
        rec = read_recording(path)
        metrics = compute_metrics(rec, table)
        print(metrics.to_dataframe()[["structure", "set", "time_share", "mean_force_N", "max_force_N"]].dropna())
        for name, share in metrics.time_above_limit.items():
            if not np.isnan(share):
                print(f"{name}: {share:.1%} of drilling time above {table.safety_limit(name):.1f} N")
        # thresholds = mean contact force per structure over these sessions
        est = derive_thresholds([rec], table)
        print("derived thresholds [N]:", {k: round(v, 3) for k, v in est.thresholds.items()})


if __name__ == "__main__":
    main()
