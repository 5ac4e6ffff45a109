"""Load a 3D Slicer segmentation and register its fiducials (synthetic files unless paths are given).

Usage: python examples/twin_load_slicer.py [SEGMENTATION.seg.nrrd]
"""

from __future__ import annotations

import json
import sys
import tempfile
from pathlib import Path

import nrrd
import numpy as np

from forcectl.twin import load_slicer_markups, register_points, temporal_bone_phantom
from forcectl.twin.loaders import load_slicer_segmentation

FLE = 0.25e-3  # m, simulated fiducial localisation error (per axis)


def write_synthetic_segmentation(path: Path) -> None:
    """Write the phantom as a Slicer-style .seg.nrrd (LPS, millimetres)."""
    a = temporal_bone_phantom(voxel_size=0.4e-3)
    header = {
        "space": "left-posterior-superior",
        "space directions": a.affine[:3, :3].T * 1e3,
        "space origin": a.affine[:3, 3] * 1e3,
        "kinds": ["domain"] * 3,
    }
    for i, name in enumerate(a.structures.names):
        header[f"Segment{i}_ID"] = f"Segment_{i}"
        header[f"Segment{i}_Name"] = name.replace("_", " ").title()
        header[f"Segment{i}_LabelValue"] = str(a.label_values[name][0])
        header[f"Segment{i}_Layer"] = "0"
    nrrd.write(str(path), np.asarray(a.labels), header)


def main() -> None:
    work = Path(tempfile.mkdtemp(prefix="forcectl_slicer_"))
    if len(sys.argv) == 2:
        seg = Path(sys.argv[1])
    else:
        seg = work / "phantom.seg.nrrd"
        write_synthetic_segmentation(seg)
    anatomy = load_slicer_segmentation(seg)
    print(anatomy.metadata["load_report"].summary())

    # fiducials on the image (a markups file) and the same points measured by a tracker
    rng = np.random.default_rng(0)
    lo, hi = anatomy.bounds()
    image_pts_mm = rng.uniform(lo, hi, (6, 3)) * 1e3
    markups = {
        "markups": [
            {
                "type": "Fiducial",
                "coordinateSystem": anatomy.convention,
                "controlPoints": [{"label": f"F-{i + 1}", "position": p.tolist()} for i, p in enumerate(image_pts_mm)],
            }
        ]
    }
    (work / "fiducials.mrk.json").write_text(json.dumps(markups))
    fid = load_slicer_markups(work / "fiducials.mrk.json")
    angle = np.deg2rad(20.0)
    R = np.array([[np.cos(angle), -np.sin(angle), 0], [np.sin(angle), np.cos(angle), 0], [0, 0, 1]])
    tracker = fid.points @ R.T + np.array([0.3, -0.1, 0.05]) + rng.normal(0, FLE, fid.points.shape)
    reg = register_points(fid.points, tracker)
    print(f"registered {reg.n_points} fiducials: FRE RMS {reg.fre_rmse * 1e3:.3f} mm")
    print("T_tracker_from_patient =\n", np.round(reg.transform, 4))


if __name__ == "__main__":
    main()
