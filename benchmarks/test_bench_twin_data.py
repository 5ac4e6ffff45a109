"""Anatomy data benchmarks: phantom build, PNG-stack and .seg.nrrd loading, beside baselines.

Run: python -m pytest benchmarks/test_bench_twin_data.py --benchmark-enable -q
Baselines (same run): the bare ``edt`` transform of the phantom's tissue mask and a
full-volume tube rasterisation (phantom); decoding the PNG files with pillow
alone (PNG loader); ``nrrd.read`` alone (segmentation loader).
"""

from __future__ import annotations

import edt
import nrrd
import numpy as np
import pytest
from PIL import Image

from forcectl.twin.loaders import color_table, load_png_stack, load_slicer_segmentation
from forcectl.twin.phantom import PhantomParams, phantom_geometry, temporal_bone_phantom
from forcectl.twin.registration import register_points

JHU = color_table("jhu-temporal-bone")


# -- phantom ---------------------------------------------------------------------------
def test_phantom_build(benchmark):
    a = benchmark(temporal_bone_phantom, 0)
    assert a.shape == (120, 120, 80)


def test_phantom_baseline_edt_only(benchmark):
    """The irreducible part of the build: one edt of the 120 x 120 x 80 tissue mask."""
    tissue = np.zeros((120, 120, 80), dtype=bool)
    tissue[5:115, 5:115, 5:70] = True
    d = benchmark(edt.edt, tissue, anisotropy=(2e-4, 2e-4, 2e-4))
    assert d.max() > 0


def test_phantom_baseline_full_volume_tubes(benchmark):
    """Naive rasterisation: distance of every voxel to every centre-line segment of both tubes."""
    p = PhantomParams()
    g = phantom_geometry(0, p)
    h = p.voxel_size
    x = (np.arange(120) - 59.5) * h
    z = 2e-3 - (80 - np.arange(80) - 0.5) * h
    P = np.stack(np.meshgrid(x, x, z, indexing="ij"), axis=-1).reshape(-1, 3)

    def run():
        out = []
        for name, cl in g.centerlines.items():
            best = np.full(len(P), np.inf)
            for a, b in zip(cl[:-1], cl[1:], strict=True):
                ab = b - a
                t = np.clip(((P - a) @ ab) / (ab @ ab), 0, 1)
                np.minimum(best, np.sum((P - (a + t[:, None] * ab)) ** 2, axis=1), out=best)
            out.append(best <= g.radii[name] ** 2)
        return out

    masks = benchmark.pedantic(run, rounds=2, iterations=1)
    assert all(m.any() for m in masks)


# -- PNG stack ---------------------------------------------------------------------------
N_SLICES, ROWS, COLS = 48, 192, 192


@pytest.fixture(scope="module")
def png_folder(tmp_path_factory):
    folder = tmp_path_factory.mktemp("png")
    rng = np.random.default_rng(0)
    r, c = np.mgrid[0:ROWS, 0:COLS]
    for k in range(N_SLICES):
        img = np.zeros((ROWS, COLS, 4), dtype=np.uint8)
        bone = (r > 8) & (r < ROWS - 8) & (c > 8) & (c < COLS - 8)
        img[bone, :3] = JHU.colors["bone"]
        img[bone, 3] = 255
        nerve = (r - 90) ** 2 + (c - 60 - k) ** 2 < 64
        img[nerve, :3] = JHU.colors["facial_nerve"]
        sinus = (r - 120) ** 2 + (c - 140) ** 2 < 400
        img[sinus, :3] = JHU.colors["sigmoid_sinus_and_dura"]
        # anti-aliased rim: jittered colours within the tolerance on the nerve boundary
        rim = ((r - 90) ** 2 + (c - 60 - k) ** 2 >= 64) & ((r - 90) ** 2 + (c - 60 - k) ** 2 < 90)
        img[rim, :3] = np.clip(np.array(JHU.colors["facial_nerve"]) + rng.integers(-8, 9, (rim.sum(), 3)), 0, 255)
        Image.fromarray(img, mode="RGBA").save(folder / f"slice{k}.png")
    return folder


def test_png_stack_load(benchmark, png_folder):
    table_kw = {"missing_structures": "drop"}
    a = benchmark.pedantic(load_png_stack, (png_folder,), {"spacing": (1e-4, 1e-4, 2e-4), **table_kw}, rounds=3)
    rep = a.metadata["load_report"]
    assert a.shape == (COLS, ROWS, N_SLICES) and rep.nearest_color_voxels > 0


def test_png_stack_baseline_decode_only(benchmark, png_folder):
    files = sorted(png_folder.glob("*.png"))

    def run():
        return [np.asarray(Image.open(f).convert("RGBA")) for f in files]

    out = benchmark.pedantic(run, rounds=3)
    assert len(out) == N_SLICES


# -- .seg.nrrd -----------------------------------------------------------------------------
SEG_SHAPE = (192, 192, 128)


@pytest.fixture(scope="module")
def seg_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("seg") / "big.seg.nrrd"
    data = np.zeros((2, *SEG_SHAPE), dtype=np.uint8)
    data[0, 10:-10, 10:-10, 10:-10] = 1  # bone, one label
    data[1, 80:90, 40:150, 60:66] = 1  # nerve
    data[1, 30:60, 30:160, 70:100] = 2  # sinus
    data[1, 20:170, 160:175, 90:95] = 3  # tegmen
    h = {
        "space": "left-posterior-superior",
        "space directions": np.vstack([np.full((1, 3), np.nan), np.diag([0.2, 0.2, 0.2])]),
        "kinds": ["list", "domain", "domain", "domain"],
        "space origin": [0.0, 0.0, 0.0],
        "encoding": "raw",
    }
    for i, (name, value, layer) in enumerate(
        [("Bone", 1, 0), ("Facial Nerve", 1, 1), ("Sigmoid Sinus", 2, 1), ("Tegmen", 3, 1)]
    ):
        h.update({f"Segment{i}_Name": name, f"Segment{i}_LabelValue": str(value), f"Segment{i}_Layer": str(layer)})
    nrrd.write(str(path), data, h)
    return path


def test_seg_nrrd_load(benchmark, seg_file):
    a = benchmark.pedantic(load_slicer_segmentation, (seg_file,), rounds=3)
    assert a.shape == SEG_SHAPE and a.metadata["load_report"].overlap_voxels > 0


def test_seg_nrrd_baseline_read_only(benchmark, seg_file):
    data, _ = benchmark.pedantic(nrrd.read, (str(seg_file),), rounds=3)
    assert data.shape == (2, *SEG_SHAPE)


# -- registration -----------------------------------------------------------------------------
def test_register_points_8(benchmark):
    rng = np.random.default_rng(0)
    m = rng.uniform(-0.05, 0.05, (8, 3))
    reg = benchmark(register_points, m, m + 0.01)
    assert reg.fre_rmse < 1e-12
