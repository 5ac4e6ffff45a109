"""The drilling balance of the simulated world: steady contact force scales with the admittance gain.

Feeds a burr into a cortical-bone slab at v = sigma * G * F_H for several sigma
and prints the steady contact force next to the balance v * H / k.
"""

import numpy as np

from forcectl.config import StructureTable
from forcectl.sim import DrillingWorld, default_materials
from forcectl.twin.anatomy import Anatomy

VOXEL_M = 0.2e-3  # voxel edge [m]
G = 0.005  # admittance gain [m/(s*N)]
F_H = 0.4  # hand force [N]
K_REMOVAL = 1.5e-3  # Preston coefficient [m/(N*s)]


def slab() -> Anatomy:
    labels = np.zeros((40, 40, 140), dtype=np.int16)
    labels[:, :, :130] = 4  # cortical bone below 26 mm
    for i, v in enumerate((1, 2, 3, 5)):  # the other structures as single voxels (non-empty table)
        labels[i, 0, 139] = v
    names = {"facial_nerve": 1, "tegmen": 2, "sigmoid_sinus": 3, "cortical_bone": 4, "trabecular_bone": 5}
    return Anatomy.from_spacing(labels, [VOXEL_M] * 3, StructureTable.default(), names)


def main() -> None:
    anatomy = slab()
    hardness = default_materials()["cortical_bone"].hardness
    print("sigma  feed [mm/s]  steady F_T [N]  v*H/k [N]")
    for sigma in (0.3, 0.5, 0.7, 1.0):
        v = sigma * G * F_H
        world = DrillingWorld(anatomy, removal_coefficient=K_REMOVAL)
        p = np.array([20 * VOXEL_M, 20 * VOXEL_M, 129.5 * VOXEL_M + 1.05e-3])  # burr 50 um above the surface
        steps = int(min(12e-3 / v, 4.0) * 1000)
        forces = []
        for n in range(steps):
            p[2] -= v * 1e-3
            forces.append(world.step((n + 1) * 1e-3, 1e-3, p, [0.0, 0.0, -v], True).normal_force)
        print(f"{sigma:5.1f}  {v * 1e3:11.2f}  {np.mean(forces[-steps // 3 :]):14.3f}  {v * hardness / K_REMOVAL:9.3f}")


if __name__ == "__main__":
    main()
