"""Drill straight down through the phantom (and its facial nerve) with the digital twin; print what it sees."""

from __future__ import annotations

import numpy as np

from forcectl.twin import DigitalTwin, temporal_bone_phantom


def main() -> None:
    anatomy = temporal_bone_phantom(seed=0)  # 120 x 120 x 80 voxels of 0.2 mm, bone top at z = 0
    twin = DigitalTwin(anatomy, burr_radius=1e-3)  # 2 mm burr; identity registration (base = patient)
    dt = 0.002  # control period [s] (500 Hz)
    force = 1.0  # |F_T| while drilling [N]
    start = np.array([1.5e-3, 3.0e-3, 1.5e-3])  # burr centre [m], above the bone over the facial nerve
    feed = np.array([0.0, 0.0, -4e-3])  # downward feed velocity [m/s]
    state = twin.update(start, 0.0, 0.0)
    for k in range(1, 1501):
        state = twin.update(start + feed * k * dt, force, k * dt)
        if k % 250 == 0:
            d = ", ".join(f"{n}={state.distance(n) * 1e3:+.2f}" for n in state.names)
            print(
                f"t={state.t:.2f} s  depth={-state.tip_patient[2] * 1e3:5.2f} mm  operating={state.operating}  [{d}] mm"
            )
    removed = sum(state.removed_volume_mm3.values())
    print(f"removed {removed:.1f} mm^3 of bone; injury voxels {dict(state.injury_voxels)}")


if __name__ == "__main__":
    main()
