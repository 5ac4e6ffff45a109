"""Simulation: ground-truth drilling physics, simulated surgeons and the multi-rate runner.

The concepts a user composes: a whole simulated session, :func:`run_session`
(its :class:`SessionResult`); the world's true physics, :class:`DrillingWorld`,
built from :class:`Material` s (:func:`default_materials`); the
:class:`DrillingPlan` a :class:`SimulatedSurgeon` follows with a
:class:`SurgeonProfile` (by name: :func:`surgeon_profile`).

Helpers stay importable from their modules: the material presets
(``CORTICAL``, ``TRABECULAR``, ``CRITICAL``) in :mod:`forcectl.sim.materials`,
the world's ``Contact`` and ``WorldState`` in :mod:`forcectl.sim.world` (its
kernels, with the spherical-cap helpers ``cap_depth`` / ``cap_volume``, in
:mod:`forcectl.sim.world_kernel`), ``PlanRegion`` in
:mod:`forcectl.sim.plan`, the calibrated ``PROFILES`` in
:mod:`forcectl.sim.surgeons`, the pacing (``RateLimiter``, ``TickStats``) in
:mod:`forcectl.sim.pacing` and the anatomy's ``placement`` in
:mod:`forcectl.sim.runner`.
"""

from __future__ import annotations

from .materials import Material, default_materials
from .plan import DrillingPlan
from .runner import SessionResult, run_session
from .surgeons import SimulatedSurgeon, SurgeonProfile, surgeon_profile
from .world import DrillingWorld

__all__ = [
    "DrillingPlan",
    "DrillingWorld",
    "Material",
    "SessionResult",
    "SimulatedSurgeon",
    "SurgeonProfile",
    "default_materials",
    "run_session",
    "surgeon_profile",
]
