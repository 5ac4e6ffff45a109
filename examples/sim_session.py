"""One simulated novice session on the phantom, with and without assistance, and its force metrics."""

import sys
import tempfile
from pathlib import Path

from forcectl.config import StructureTable
from forcectl.io.recording import read_recording
from forcectl.metrics import compute_metrics
from forcectl.sim import run_session

DURATION_S = float(sys.argv[1]) if len(sys.argv) > 1 else 20.0  # simulated seconds


def main() -> None:
    table = StructureTable.default()
    with tempfile.TemporaryDirectory() as tmp:
        for assist in (False, True):
            path = Path(tmp) / f"novice-{'with' if assist else 'without'}.mcap"
            res = run_session(surgeon="novice", assist=assist, seed=0, duration=DURATION_S, recording=path)
            metrics = compute_metrics(read_recording(path), table)
            shares = {k: f"{v:.1%}" for k, v in metrics.time_above_limit.items()}
            print(f"assist={assist}: {res.realtime_factor:.2f}x real time, mean sigma {res.mean_sigma:.2f}")
            print(f"  share of drilling time above the safety limit: {shares}")
            print(f"  injured voxels: {res.injury_voxels}")


if __name__ == "__main__":
    main()
