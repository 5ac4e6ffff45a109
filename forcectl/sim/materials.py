"""Tissue materials of the drilling physics: stiffness, damping, hardness, porosity per structure.

:class:`Material` holds one structure's contact and removal parameters
(:mod:`forcectl.sim.world` uses them: the spring-damper normal force
``F_n = max(0, K delta + D d(delta)/dt)`` and the Preston-like removal
``u = k F_n / H``); :func:`default_materials` gives the defaults per structure
of a table, with the bone hardness scalable for sensitivity studies.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

from .._checks import check_positive, finite_float
from ..config import StructureTable
from ..errors import ConfigError

__all__ = ["CORTICAL", "CRITICAL", "TRABECULAR", "Material", "default_materials"]


@dataclass(frozen=True)
class Material:
    """Mechanical parameters of one structure's tissue.

    Attributes:
        stiffness: Contact spring constant K [N/m] on the equivalent cap depth.
        damping: Contact damper D [N*s/m] on the depth rate.
        hardness: Relative hardness H in the removal law u = k F_n / H
            (dimensionless, cortical bone = 1). Ignored when not drillable.
        drillable: True for bone (eroded by the burr); False for critical
            structures (stiff, never eroded, overlap counts as injury).
        porosity: Initial remaining fraction of each voxel is drawn uniformly in
            [1 - porosity, 1] from the world's seed (trabecular bone is porous).
    """

    stiffness: float
    damping: float
    hardness: float
    drillable: bool
    porosity: float = 0.0

    def __post_init__(self) -> None:
        check_positive("material.stiffness", self.stiffness)
        check_positive("material.damping", self.damping, allow_zero=True)
        check_positive("material.hardness", self.hardness)
        p = finite_float("material.porosity", self.porosity)
        if not 0.0 <= p < 1.0:
            raise ConfigError("material.porosity", self.porosity, "must be in [0, 1)")


CORTICAL = Material(stiffness=12000.0, damping=5.0, hardness=1.0, drillable=True)
"""Cortical bone: stiff and hard (1.3 N at 0.11 mm equivalent depth)."""
TRABECULAR = Material(stiffness=9000.0, damping=3.0, hardness=0.4, drillable=True, porosity=0.3)
"""Trabecular bone: softer, 40 % of the cortical hardness, porous (30 %)."""
CRITICAL = Material(stiffness=50000.0, damping=10.0, hardness=1.0, drillable=False)
"""Critical structure (nerve, sinus wall, dura): a stiff surface that is never drilled."""


def default_materials(table: StructureTable | None = None, *, hardness_scale: float = 1.0) -> dict[str, Material]:
    """Default material per structure of ``table``.

    Critical structures get :data:`CRITICAL`; bone structures whose name
    contains "trabecular" get :data:`TRABECULAR`, other bone :data:`CORTICAL`.

    Args:
        table: Structure table (the paper's five structures when omitted).
        hardness_scale: Multiplies every bone hardness (sensitivity studies).
    """
    table = table if table is not None else StructureTable.default()
    scale = check_positive("hardness_scale", hardness_scale)
    out: dict[str, Material] = {}
    for s in table:
        if s.is_critical:
            out[s.name] = CRITICAL
        else:
            base = TRABECULAR if "trabecular" in s.name else CORTICAL
            out[s.name] = replace(base, hardness=base.hardness * scale)
    return out
