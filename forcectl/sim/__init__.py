"""Simulation: ground-truth drilling physics, simulated surgeons and the multi-rate runner."""

from __future__ import annotations

from .world import (
    CORTICAL,
    CRITICAL,
    TRABECULAR,
    Contact,
    DrillingWorld,
    Material,
    WorldState,
    cap_depth,
    cap_volume,
    default_materials,
)

__all__ = [
    "CORTICAL",
    "CRITICAL",
    "TRABECULAR",
    "Contact",
    "DrillingWorld",
    "Material",
    "WorldState",
    "cap_depth",
    "cap_volume",
    "default_materials",
]
