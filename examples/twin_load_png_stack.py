"""Load an RGBA PNG slice stack with the JHU colour table (a synthetic stack unless a folder is given).

Usage: python examples/twin_load_png_stack.py [FOLDER SX_MM SY_MM SZ_MM]
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import numpy as np
from PIL import Image

from forcectl.twin.loaders import PlaneSplit, color_table, load_png_stack

SPACING = (0.2e-3, 0.2e-3, 0.3e-3)  # m, column / row / slice
TEGMEN_Z = 4.0e-3  # m: the part of "sinus + dura" above this plane is the tegmen


def write_synthetic_stack(folder: Path) -> None:
    """A bone block with a nerve, and one "sinus + dura" label whose upper part is the tegmen."""
    jhu = color_table("jhu-temporal-bone").colors
    r, c = np.mgrid[0:64, 0:64]
    for k in range(30):
        img = np.zeros((64, 64, 4), dtype=np.uint8)
        inside = (r > 2) & (r < 61) & (c > 2) & (c < 61)
        img[inside] = (*jhu["bone"], 255)
        img[(r - 30) ** 2 + (c - 20) ** 2 < 9] = (*jhu["facial_nerve"], 255)
        if 8 <= k < 24:
            img[(r > 40) & (r < 50) & (c > 35) & (c < 55)] = (*jhu["sigmoid_sinus_and_dura"], 255)
        img[30, 23] = (250, 220, 60, 255)  # an anti-aliased pixel between nerve and bone
        Image.fromarray(img, mode="RGBA").save(folder / f"slice_{k:03d}.png")


def main() -> None:
    if len(sys.argv) == 5:
        folder = Path(sys.argv[1])
        spacing = tuple(float(x) * 1e-3 for x in sys.argv[2:5])  # mm -> m
    else:
        folder = Path(tempfile.mkdtemp(prefix="forcectl_png_"))
        write_synthetic_stack(folder)
        spacing = SPACING
    split = PlaneSplit(above="tegmen", below="sigmoid_sinus", point=(0.0, 0.0, TEGMEN_Z), normal=(0.0, 0.0, 1.0))
    mapping = {"bone": "bone", "facial_nerve": "facial_nerve", "sigmoid_sinus_and_dura": split}
    anatomy = load_png_stack(folder, colors="jhu-temporal-bone", spacing=spacing, mapping=mapping)
    print(anatomy.metadata["load_report"].summary())
    print("voxel (10, 20, 5) is at", np.round(anatomy.voxel_to_world((10, 20, 5)) * 1e3, 3), "mm")


if __name__ == "__main__":
    main()
