"""A family of temporal-bone anatomies drawn over documented ranges, the sinus and tegmen as sheets.

One procedural phantom is one anatomy; a study that only ever sees it learns
nothing about anatomies that differ. :func:`drawn_anatomy` draws an anatomy's
parameters from :class:`FamilyRanges` (uniformly, from the seed) so that a set of
drawn anatomies covers what real temporal bones do:

* bone cover over each critical structure (the bone between the outer surface and
  the structure's shallowest point) from a few tenths of a millimetre to several
  millimetres; structures are clipped only below ``min_cover`` (0.2 mm) of bone
  depth, so thin cover really is thin, and a cover below the cortical thickness
  puts the dura directly under the cortical shell, with no trabecular bone between;
* the sigmoid sinus and the tegmen as extended curved sheets
  (:class:`~forcectl.twin.sheets.Sheet`), not tubes: the sinus a 2.5-4.5 mm thick
  plate over a 6-10 mm wide posterior strip of the block, shallowest at its apex,
  descending inferiorly (-y) and curving away from the surface towards its anterior
  edge, where it dips 2-5 mm; the tegmen (middle-fossa dura) a 0.8-1.6 mm sheet over
  the 4-8 mm wide superior strip (+y), shallowest along its inferior edge, tilted
  deeper towards +y and curving 0.5-2.5 mm deeper towards both x edges. The two
  meet at the sinodural angle (the sinus strip ends where the tegmen strip begins);
* the facial nerve as the phantom's curved tube (0.7 mm radius) under 2-6 mm of bone;
* cortical thickness 0.8-2.2 mm, mastoid size (block 20-28 mm wide, 10-14 mm high);
* left and right sides: a left anatomy is the right one mirrored in x (the sinus on
  the +x side); the plan is derived from the labels, so it follows.

What the family does not model: pneumatisation (air cells), a curved outer cortex,
a procidentia or a dehiscence (structures reaching the surface), the labyrinth and
ossicles. The ranges are an engineering choice meant to bracket the anatomical
variation of the structures' cover and extent, not measurements of a population.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from ..config import StructureTable
from ..errors import AnatomyError, ConfigError
from .anatomy import Anatomy
from .phantom import (
    PHANTOM_LABELS,
    PHANTOM_SURFACE_Z,
    PhantomParams,
    axis_coords,
    bone_block,
    phantom_geometry,
    tube_mask,
)
from .sheets import Sheet, sheet_mask

__all__ = ["FAMILY_RANGES", "DrawnParams", "FamilyRanges", "draw_params", "drawn_anatomy"]

_MM = 1e-3


@dataclass(frozen=True)
class FamilyRanges:
    """Ranges (low, high) of the drawn parameters [m unless stated]; see the module docstring.

    Attributes:
        cover_sinus: Bone cover over the sigmoid sinus (its apex) [m].
        cover_tegmen: Bone cover over the tegmen (its apex) [m].
        cover_nerve: Bone cover over the facial nerve [m].
        sinus_thickness: Thickness of the sinus sheet [m].
        sinus_width: Width of the posterior strip the sinus sheet spans (along x) [m].
        sinus_dip: Depth the sinus sheet gains from its apex to its anterior edge [m].
        sinus_descent_deg: Inferior descent of the sinus sheet (along -y) [deg].
        tegmen_thickness: Thickness of the tegmen sheet [m].
        tegmen_width: Width of the superior strip the tegmen spans (along y) [m].
        tegmen_tilt_deg: Tilt of the tegmen, deeper towards +y [deg].
        tegmen_dip: Depth the tegmen gains from its apex to the x edges of the block [m].
        cortical_thickness: Depth of the cortical shell [m].
        width: Width (x and y) of the bone block [m].
        bone_height: Height of the bone block [m].
        left_share: Probability that an anatomy is a left side.
    """

    cover_sinus: tuple[float, float] = (0.3 * _MM, 4.0 * _MM)
    cover_tegmen: tuple[float, float] = (0.3 * _MM, 3.5 * _MM)
    cover_nerve: tuple[float, float] = (2.0 * _MM, 6.0 * _MM)
    sinus_thickness: tuple[float, float] = (2.5 * _MM, 4.5 * _MM)
    sinus_width: tuple[float, float] = (6.0 * _MM, 10.0 * _MM)
    sinus_dip: tuple[float, float] = (2.0 * _MM, 5.0 * _MM)
    sinus_descent_deg: tuple[float, float] = (3.0, 12.0)
    tegmen_thickness: tuple[float, float] = (0.8 * _MM, 1.6 * _MM)
    tegmen_width: tuple[float, float] = (4.0 * _MM, 8.0 * _MM)
    tegmen_tilt_deg: tuple[float, float] = (5.0, 25.0)
    tegmen_dip: tuple[float, float] = (0.5 * _MM, 2.5 * _MM)
    cortical_thickness: tuple[float, float] = (0.8 * _MM, 2.2 * _MM)
    width: tuple[float, float] = (20 * _MM, 28 * _MM)
    bone_height: tuple[float, float] = (10 * _MM, 14 * _MM)
    left_share: float = 0.5

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if f.name == "left_share":
                if not 0.0 <= float(v) <= 1.0:
                    raise ConfigError("family.left_share", v, "expected a probability in [0, 1]")
                continue
            lo, hi = (float(x) for x in v)
            if not (np.isfinite(lo) and np.isfinite(hi) and 0 <= lo <= hi):
                raise ConfigError(f"family.{f.name}", v, "expected 0 <= low <= high")
        for name in ("sinus_descent_deg", "tegmen_tilt_deg"):
            if getattr(self, name)[1] >= 60:
                raise ConfigError(f"family.{name}", getattr(self, name), "must stay below 60 degrees")


#: The default ranges.
FAMILY_RANGES = FamilyRanges()


@dataclass(frozen=True)
class DrawnParams:
    """The parameters of one drawn anatomy (right side; a left one is mirrored in x).

    Attributes:
        phantom: The bone block, the cortical shell and the facial nerve
            (:class:`~forcectl.twin.phantom.PhantomParams`; its sinus and tegmen
            fields are unused: the family draws those as the sheets below).
        sinus: The sigmoid sinus sheet (phantom frame) [m].
        tegmen: The tegmen sheet [m].
        side: "right" or "left".
    """

    phantom: PhantomParams
    sinus: Sheet
    tegmen: Sheet
    side: str


def _sheets(p: PhantomParams, u: dict[str, float]) -> tuple[Sheet, Sheet]:
    """The sinus and tegmen sheets of a block (``p``) from the drawn values ``u``."""
    # the sheets stay inside the block, the cortical shell closed over its cut faces
    inset = p.cortical_thickness + 0.5 * _MM
    half_x = p.size[0] / 2 - p.side_air - inset
    half_y = p.size[1] / 2 - p.side_air - inset
    y_t = half_y - u["tegmen_width"]  # the sinodural angle: the sinus strip ends where the tegmen's begins
    x_lo, x_hi = -half_x, -half_x + u["sinus_width"]
    x0 = x_lo + u["sinus_apex"] * (x_hi - x_lo)
    y0 = y_t - u["sinus_apex_y"] * (y_t + half_y)
    sinus = Sheet(
        region=((x_lo, x_hi), (-half_y, y_t)),
        apex=(x0, y0),
        cover=u["cover_sinus"],
        thickness=u["sinus_thickness"],
        slope=(0.0, 0.0, float(np.tan(np.deg2rad(u["sinus_descent_deg"]))), 0.0),
        # posteriorly it deepens a third as much as towards its anterior edge; 1.5 mm up to the sinodural angle
        curvature=(
            u["sinus_dip"] / 3 / (x0 - x_lo) ** 2,
            u["sinus_dip"] / (x_hi - x0) ** 2,
            0.0,
            1.5 * _MM / (y_t - y0) ** 2,
        ),
    )
    tx0 = u["tegmen_apex"] * half_x
    tegmen = Sheet(
        region=((-half_x, half_x), (y_t, half_y)),
        apex=(tx0, y_t),
        cover=u["cover_tegmen"],
        thickness=u["tegmen_thickness"],
        slope=(0.0, 0.0, 0.0, float(np.tan(np.deg2rad(u["tegmen_tilt_deg"])))),
        curvature=(u["tegmen_dip"] / (tx0 + half_x) ** 2, u["tegmen_dip"] / (half_x - tx0) ** 2, 0.0, 0.0),
    )
    return sinus, tegmen


def draw_params(seed: int, ranges: FamilyRanges = FAMILY_RANGES, voxel_size: float = 0.2e-3) -> DrawnParams:
    """The parameters of drawn anatomy ``seed``: every range drawn uniformly from the seed.

    The apexes are drawn too: the sinus apex at 30-60 % of its strip's width from the
    posterior edge and 20-50 % of its length below the sinodural angle, the tegmen apex
    within the middle 60 % of the block along x. The nerve's depth is its drawn
    cover plus its radius.
    """
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0xA7A])).uniform
    u: dict[str, float] = {}
    for f in dataclasses.fields(ranges):
        if f.name != "left_share":
            lo, hi = getattr(ranges, f.name)
            u[f.name] = float(rng(lo, hi))
    u["sinus_apex"], u["sinus_apex_y"], u["tegmen_apex"] = (
        float(rng(0.3, 0.6)),
        float(rng(0.2, 0.5)),
        float(rng(-0.3, 0.3)),
    )
    side = "left" if float(rng(0.0, 1.0)) < ranges.left_share else "right"
    nerve_r = 0.7 * _MM
    width, height = u["width"], u["bone_height"]
    phantom = PhantomParams(
        voxel_size=voxel_size,
        size=(width + 2 * _MM, width + 2 * _MM, height + 3 * _MM),
        bone_height=height,
        cortical_thickness=u["cortical_thickness"],
        min_cover=0.2 * _MM,
        nerve_radius=nerve_r,
        nerve_depth=u["cover_nerve"] + nerve_r,
        jitter=0.2 * _MM,
    )
    sinus, tegmen = _sheets(phantom, u)
    return DrawnParams(phantom, sinus, tegmen, side)


def drawn_anatomy(
    seed: int,
    *,
    structures: StructureTable | None = None,
    ranges: FamilyRanges = FAMILY_RANGES,
    voxel_size: float = 0.2e-3,
) -> Anatomy:
    """Anatomy number ``seed`` of the family (module docstring), deterministic from the seed.

    Args:
        seed: The draw.
        structures: Control table with the five default structure names (default
            :meth:`StructureTable.default`).
        ranges: The ranges drawn from.
        voxel_size: Isotropic voxel edge [m].

    Returns:
        An :class:`Anatomy` (source ``"drawn(seed=N)"``, labels
        :data:`~forcectl.twin.phantom.PHANTOM_LABELS`, convention "RAS") whose
        metadata holds the drawn ``params`` (:class:`DrawnParams`), the ``side`` and
        the bone ``cover`` [m] over each critical structure as built (from the labels:
        surface height minus the structure's top).

    Raises:
        AnatomyError: The draw leaves a structure empty (e.g. ranges narrowed so far
            that a sheet lies below the block).
    """
    params = draw_params(seed, ranges, voxel_size)
    p = params.phantom
    table = structures or StructureTable.default()
    missing = [n for n in PHANTOM_LABELS if n not in table]
    extra = [n for n in table.names if n not in PHANTOM_LABELS]
    if missing or extra:
        raise ConfigError(
            "structures", table.names, f"a drawn anatomy has exactly the structures {list(PHANTOM_LABELS)}"
        )
    x, y, z, origin = axis_coords(p)
    geo = phantom_geometry(seed, p)
    labels, deep = bone_block(p, geo, x, y, z)
    labels[sheet_mask(params.tegmen, x, y, z, PHANTOM_SURFACE_Z) & deep] = PHANTOM_LABELS["tegmen"]
    labels[sheet_mask(params.sinus, x, y, z, PHANTOM_SURFACE_Z) & deep] = PHANTOM_LABELS["sigmoid_sinus"]
    nerve = tube_mask(x, y, z, np.asarray(geo.centerlines["facial_nerve"]), geo.radii["facial_nerve"])
    labels[nerve & deep] = PHANTOM_LABELS["facial_nerve"]  # the nerve wins where it meets a sheet
    src = f"drawn(seed={seed})"
    present = np.bincount(labels.ravel(), minlength=len(PHANTOM_LABELS) + 1)
    for name, v in PHANTOM_LABELS.items():
        if present[v] == 0:
            raise AnatomyError(src, name, f"the drawn parameters leave this structure empty ({params})")
    if params.side == "left":
        labels = np.ascontiguousarray(labels[::-1, :, :])
    h = p.voxel_size
    base = Anatomy.from_spacing(
        labels,
        (h, h, h),
        table,
        {k: (v,) for k, v in PHANTOM_LABELS.items()},
        origin=origin,
        convention="RAS",
        source=src,
    )
    meta = {"params": params, "side": params.side, "seed": seed, "cover": _cover(base)}
    return Anatomy(labels, base.affine.copy(), table, dict(base.label_values), "RAS", src, meta)


def _cover(a: Anatomy) -> dict[str, float]:
    """Bone cover [m] over each critical structure: bone surface z minus the structure's highest voxel top."""
    labels = np.asarray(a.labels)
    nk = labels.shape[2]
    z = a.voxel_to_world(np.stack([np.zeros(nk), np.zeros(nk), np.arange(nk)], 1))[:, 2]
    h = float(a.spacing[2])
    tissue_k = np.flatnonzero((labels > 0).any(axis=(0, 1)))
    surface = float(z[tissue_k.max()]) + h / 2
    out: dict[str, float] = {}
    for s in a.structures:
        if not s.is_critical:
            continue
        k = np.flatnonzero(np.isin(labels, a.label_values[s.name]).any(axis=(0, 1)))
        out[s.name] = surface - (float(z[k.max()]) + h / 2)
    return out
