"""A small assisted-vs-unassisted study on the phantom, in parallel with Dask, with the paper-style table."""

from __future__ import annotations

import tempfile
from pathlib import Path

from forcectl.report import render, time_above_limit_table
from forcectl.study import AnatomySource, run_study

PROFILES = ("novice",)  # surgeon profiles to compare
SEEDS = 3  # pairs per profile (same seed, surgeon and anatomy with and without assistance)
DURATION = 10.0  # simulated seconds per session [s]
WORKERS = 2  # local Dask worker processes (one per core on this machine)


def main() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        result = run_study(
            profiles=PROFILES,
            seeds=SEEDS,
            duration=DURATION,
            anatomy=AnatomySource(phantom_seed=0),  # built on each worker
            workers=WORKERS,
            out_dir=Path(tmp) / "recordings",
        )
        render(time_above_limit_table(result).drop(columns=["note"]), "share of drilling time above the safety limit")
        for note in result.notes:
            print("note:", note)
        print(f"{len(result.outcomes)} sessions in {result.wall_time_s:.1f} s on {result.workers} workers")
        result.write_json(Path(tmp) / "study.json")


if __name__ == "__main__":
    main()
