"""Build the procedural temporal-bone phantom and print its geometry (no data download)."""

from __future__ import annotations

import numpy as np

from forcectl.twin import temporal_bone_phantom
from forcectl.twin.phantom import PHANTOM_SURFACE_Z

SEED = 0  # geometric jitter of the phantom
VOXEL_SIZE = 0.2e-3  # m


def main() -> None:
    anatomy = temporal_bone_phantom(seed=SEED, voxel_size=VOXEL_SIZE)
    geo = anatomy.metadata["phantom"]
    print(f"{anatomy.source}: shape {anatomy.shape}, spacing {anatomy.spacing * 1e3} mm, {anatomy.convention}")
    print(
        f"bone top surface at z = {PHANTOM_SURFACE_Z * 1e3:.1f} mm; block {geo.bone_min * 1e3} .. {geo.bone_max * 1e3} mm"
    )
    for name in anatomy.structures.names:
        n = int(anatomy.mask(name).sum())
        print(f"  {name:16s} {n:7d} voxels = {n * anatomy.voxel_volume_mm3():8.1f} mm^3")
    for name, target in geo.targets.items():
        ijk = tuple(np.rint(anatomy.world_to_voxel(target)).astype(int))
        print(f"  target for {name:16s} at {np.round(target * 1e3, 2)} mm (label {anatomy.labels[ijk]})")
    for name in geo.top_points:
        print(f"  {name} lies {geo.cover_depth(name) * 1e3:.2f} mm under the surface")


if __name__ == "__main__":
    main()
