"""Simulation: ground-truth drilling physics, simulated surgeons and the multi-rate runner."""

from __future__ import annotations

from .plan import DrillingPlan, PlanRegion
from .runner import RateLimiter, SessionResult, TickStats, placement, run_session
from .surgeons import PROFILES, SimulatedSurgeon, SurgeonProfile, surgeon_profile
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
    "PROFILES",
    "TRABECULAR",
    "Contact",
    "DrillingPlan",
    "DrillingWorld",
    "Material",
    "PlanRegion",
    "RateLimiter",
    "SessionResult",
    "SimulatedSurgeon",
    "SurgeonProfile",
    "TickStats",
    "WorldState",
    "cap_depth",
    "cap_volume",
    "default_materials",
    "placement",
    "run_session",
    "surgeon_profile",
]
