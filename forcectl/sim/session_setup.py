"""Setting up a simulated session: its checked inputs, anatomy and plan, simulated backends and recording.

The parts :func:`forcectl.sim.runner.run_session` composes before its loop runs: the checked
numbers and surgeon profile (:func:`checked_inputs`), the anatomy cropped to the plan
(:func:`anatomy_and_plan`, :func:`session_anatomy`), the simulated backends (:func:`simulated_setup`) and the recording
with its metadata (:func:`session_metadata`, :func:`session_recorder`). ``settings`` is the run's
own settings by metadata key (lengths [m], times [s], rates [Hz]).
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from typing import Any

import numpy as np

from .._checks import check_positive
from ..errors import ConfigError
from ..twin.anatomy import Anatomy
from .backends import (
    CONTROL_RATE_HZ,
    PHYSICS_RATE_HZ,
    SENSOR_RATE_HZ,
    SimulatedSetup,
    derived_data,
)
from .plan import DrillingPlan, crop_to_plan
from .surgeons import SurgeonProfile, surgeon_profile
from .world import Material

__all__ = [
    "anatomy_and_plan",
    "checked_inputs",
    "session_anatomy",
    "session_metadata",
    "session_recorder",
    "simulated_setup",
]


def session_anatomy(anatomy: Anatomy, plan: DrillingPlan) -> Anatomy:
    """The anatomy a session runs on: cropped to the plan's path (once per anatomy and plan; see crop_to_plan)."""
    path_key = np.concatenate([r.waypoints for r in plan.regions]).tobytes() + plan.approach.tobytes()
    cropped: Anatomy = derived_data(anatomy, ("crop", path_key), lambda: crop_to_plan(anatomy, plan))
    return cropped


def checked_inputs(
    duration: float,
    fault_reset_s: float | None,
    registration_error_rms: float,
    surgeon: str | SurgeonProfile,
    force_bound_scale: float,
    hardness_scale: float,
) -> tuple[float, float | None, float, SurgeonProfile, float]:
    """The session's checked numbers and surgeon profile, in :func:`~forcectl.sim.runner.run_session`'s order of checks.

    Args:
        duration: Simulated time [s] after the tare.
        fault_reset_s: Delay of the operator's reset after a latched fault [s], or None.
        registration_error_rms: RMS registration error of the twin [m].
        surgeon: A profile name or a :class:`SurgeonProfile`.
        force_bound_scale: Multiplies the surgeon's hand-force bound.
        hardness_scale: Multiplies every bone hardness of the default materials.

    Returns:
        ``(duration [s], fault_reset_s [s] or None, registration_error_rms [m], profile, hardness_scale)``.

    Raises:
        ConfigError: A number out of range or an unknown profile.
    """
    duration = check_positive("duration", duration)
    if fault_reset_s is not None:
        fault_reset_s = check_positive("fault_reset_s", fault_reset_s)
    registration_error_rms = check_positive("registration_error_rms", registration_error_rms, allow_zero=True)
    profile = surgeon_profile(surgeon)
    if force_bound_scale != 1.0:
        profile = profile.scaled(force_bound=force_bound_scale)
    hardness_scale = check_positive("hardness_scale", hardness_scale)
    return duration, fault_reset_s, registration_error_rms, profile, hardness_scale


def anatomy_and_plan(
    anatomy: Anatomy | None, plan: DrillingPlan | None, burr_radius: float
) -> tuple[Anatomy, DrillingPlan]:
    """The session's anatomy (cropped to the plan) and plan.

    Args:
        anatomy: The true anatomy; None builds ``temporal_bone_phantom()`` (seed 0).
        plan: Drilling plan; None: :meth:`DrillingPlan.from_anatomy` (once per anatomy and burr).
        burr_radius: Burr radius [m] of the default plan.

    Returns:
        ``(anatomy, plan)``: the anatomy cropped by :func:`session_anatomy`, and the plan.

    Raises:
        ConfigError: ``anatomy`` is neither an :class:`~forcectl.twin.Anatomy` nor None.
    """
    if anatomy is None:
        from ..twin.phantom import temporal_bone_phantom

        anatomy = temporal_bone_phantom()
    if not isinstance(anatomy, Anatomy):
        raise ConfigError("anatomy", type(anatomy).__name__, "expected a forcectl.twin.Anatomy or None (phantom)")
    if plan is None:
        anat = anatomy
        plan = derived_data(
            anat, ("plan", burr_radius), lambda: DrillingPlan.from_anatomy(anat, burr_radius=burr_radius)
        )
    return session_anatomy(anatomy, plan), plan


def simulated_setup(
    anatomy: Anatomy,
    profile: SurgeonProfile,
    plan: DrillingPlan,
    settings: Mapping[str, Any],
    materials: dict[str, Material] | None,
    backend: str | None,
    fixtures: bool | None,
) -> SimulatedSetup:
    """The simulated backends of a session (robot, sensors, world, surgeon, controller).

    Args:
        anatomy: The session's (cropped) true anatomy.
        profile: The surgeon's profile.
        plan: The drilling plan.
        settings: The run's own settings by metadata key (:func:`~forcectl.sim.runner.run_session` builds them;
            lengths in [m], times in [s], rates in [Hz]).
        materials: World materials per structure, or None (the defaults).
        backend: QP backend of the admittance solver, or None.
        fixtures: Virtual fixtures of the controller, or None (its default).

    Returns:
        The :class:`~forcectl.sim.backends.SimulatedSetup`.
    """
    return SimulatedSetup(
        anatomy,
        profile,
        plan,
        assist=settings["assist"],
        seed=settings["seed"],
        registration_error_rms=settings["registration_error_rms_m"],
        burr_radius=settings["burr_radius_m"],
        materials=materials,
        removal_coefficient=settings["removal_coefficient"],
        hardness_scale=settings["hardness_scale"],
        region_time=settings["region_time_s"],
        deep_share=settings["deep_share"],
        backend=backend,
        twin_refresh_hz=settings["twin_refresh_hz"],
        recovery=settings["recovery"],
        fixtures=fixtures,
    )


def session_recorder(
    recording: str | os.PathLike[str],
    meta: dict[str, Any],
    setup: SimulatedSetup,
    anatomy: Anatomy,
    burr_radius: float,
    scene: bool,
    realtime: bool,
) -> Any:
    """The session's :class:`~forcectl.io.recording.SessionRecorder` (with the Foxglove scene when ``scene``).

    Paced (``realtime``), the writer thread writes each chunk while the loop sleeps. Unpaced, the
    loop never sleeps and that thread would take the GIL mid-tick, so the loop writes the chunks
    itself, between ticks (the same bytes).
    """
    from ..io.recording import SessionRecorder

    options: dict[str, Any] = {}
    if scene:  # the anatomy, the drilled bone and the tool for Foxglove's 3D panel (needs the view extra)
        from ..view.drilled import scene_options

        options = scene_options(anatomy, burr_radius, robot=setup.model)
    return SessionRecorder(recording, meta, writer_thread=realtime, **options)


def session_metadata(
    setup: SimulatedSetup, anatomy: Anatomy, plan: DrillingPlan, profile: SurgeonProfile, options: dict[str, Any]
) -> dict[str, Any]:
    """The recording's metadata of a session (``options``: the run's own settings, by metadata key)."""
    return {
        "surgeon": profile.name,
        "surgeon_profile": {k: getattr(profile, k) for k in profile.__dataclass_fields__},
        "assist": options["assist"],
        "condition": ("with" if options["assist"] else "without")
        + ("+fixtures" if setup.controller.fixtures is not None else ""),
        "fixtures": setup.controller.fixtures is not None,
        "seed": options["seed"],
        "duration_s": options["duration_s"],
        "anatomy": anatomy.source,
        "structures": list(anatomy.structures.names),
        "registration_error_rms_m": options["registration_error_rms_m"],
        "T_base_from_patient": setup.T_bp.tolist(),
        "T_patient_from_base_twin": np.asarray(setup.T_twin).tolist(),
        "rates_hz": {"physics": PHYSICS_RATE_HZ, "control": CONTROL_RATE_HZ, "sensors": SENSOR_RATE_HZ},
        "burr_radius_m": options["burr_radius_m"],
        "removal_coefficient": options["removal_coefficient"],
        "hardness_scale": options["hardness_scale"],
        "force_bound_scale": options["force_bound_scale"],
        "plan": list(plan.names),
        "region_time_s": options["region_time_s"],
        "deep_share": options["deep_share"],
        "twin_refresh_hz": options["twin_refresh_hz"],
        "fault_reset_s": options["fault_reset_s"],
        "recovery": options["recovery"],
    }
