"""Signed distance fields on their own: distances and normals along a line through the phantom."""

from __future__ import annotations

import numpy as np

from forcectl.twin import SignedDistanceField, temporal_bone_phantom


def main() -> None:
    anatomy = temporal_bone_phantom(seed=0)  # 0.2 mm voxels; bone top surface at z = 0 m
    fields = SignedDistanceField.build(anatomy, burr_radius=1e-3)  # band = 1.5 mm + 1 mm + 0.5 mm
    print(f"band {fields.band * 1e3:.1f} mm, {fields.nbytes / 1e6:.1f} MB for {fields.n_structures} fields")
    for z in np.linspace(2e-3, -8e-3, 11):  # tip centre height [m], straight down at x = 1.5 mm, y = 3 mm
        p = np.array([1.5e-3, 3.0e-3, z])
        d = fields.distances(p)  # centre distances [m], table order
        closest = int(np.argmin(d))
        _, normal = fields.distance_and_gradient(p, closest)  # unit outward normal of the closest
        print(
            f"z={z * 1e3:+5.1f} mm  closest={fields.names[closest]:<16} d={d[closest] * 1e3:+5.2f} mm  "
            f"normal={np.round(normal, 2)}"
        )


if __name__ == "__main__":
    main()
