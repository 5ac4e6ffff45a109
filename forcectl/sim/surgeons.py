r"""Simulated surgeons: a bounded hand-force model driving the tool along a drilling plan.

The surgeon wants the burr to follow the plan at an intended speed and applies
the hand wrench that gets it there. The model (patient axes, SI units):

* A *reference point* ``x_ref`` (where the surgeon means the burr to be) moves
  towards the current waypoint at the intended speed ``v_int``; it may lead the
  burr by at most ``force_bound / stiffness`` (the surgeon does not let the
  intention run away from the tool).
* Hand force: a spring-damper on the lag,
  :math:`F = K (x_{ref} - p) + D (v_{ref} - \dot p)`, clipped to ``force_bound``,
  plus physiological tremor (three sinusoids per axis at 8-12 Hz, random phases)
  and slow drift (Ornstein-Uhlenbeck). When the robot slows down, the lag
  grows and the surgeon pushes harder, up to the bound: that works against the
  assistance, as real surgeons do.
* Intended speed: ``free_speed`` in air; in contact ``feed_speed`` (times
  ``critical_speed_factor`` on regions over critical structures), divided by
  :math:`1 + b \max(0, \hat F - F_c)` (back-off): :math:`\hat F` the felt
  tool-tissue force through a first-order lag of ``reaction_time``, ``F_c`` the
  comfort force (lower over critical structures), ``b`` how much the surgeon
  backs off.
* The robot's resistance: in hand-over-hand control the surgeon feels the robot
  stiffen when the assistance lowers its gain (the cue the method relies on). The
  resistance is the part of the hand force that does not turn into motion at the
  admittance the surgeon is used to (``familiar_admittance``, the robot's unscaled
  gain G): :math:`R = \max(0, |F_H| - |\dot p| / G)`, perceived through the same lag
  of ``reaction_time`` and weighted by ``resistance_weight``; the back-off acts on
  :math:`\max(\hat F, \hat R)`. With sigma = 1 the robot moves at ``G F_H`` and
  ``R`` is about zero, so unassisted sessions barely feel it; the surgeon still pushes
  harder as the lag grows (above), but no longer as if the robot had not changed.
* Erratic moves: Poisson events (``erratic_rate`` per second) during which the
  surgeon ignores the back-off and moves at ``erratic_speed`` for
  ``erratic_duration`` towards the waypoint (into the anatomy).

Progress through the plan: each region gets ``region_time`` seconds; inside a
region the waypoints are followed in order (a waypoint is reached within
``reach_tolerance``, or given up after ``waypoint_timeout``), and the deepest
level's sweep repeats until the region's time is over; the surgeon then
retracts to the region's entry point and moves to the next region (cycling).
With ``deep_share`` > 0 the last ``deep_share`` of a critical region's time
belongs to its deepest level (skeletonising): a surgeon still on the upper levels
(or widening) then, at the next waypoint, goes straight to the nearer end of the
region's skeletonising line (``PlanRegion.deep_path``; without one, the final
cycle) and sweeps it to and fro until the region's time is over, leaving the
rest of the widening undone (0, the default, keeps the plan's order).

Torques are zero: the surgeon holds the drill's orientation.

State and speed: the hand's state and constants are one :data:`SURGEON_DTYPE`
record and the plan one :data:`REGION_DTYPE` record per region plus the
waypoints (records stored as bytes, :mod:`forcectl._records`); a step of the hand
(plan progress, intended speed, reference point, spring-damper, tremor, drift)
is one compiled kernel, :func:`~forcectl.sim.surgeon_kernel.surgeon_step`, on them. The random draws stay in
Python, on the same generator and in the same order: the drift noise in blocks
of 1024 x 3, and the exponential draw of the next erratic move before the step
that starts one.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, NoReturn

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._checks import as_finite_vector, check_positive, finite_float
from .._records import record_bytes, records
from ..config import AdmittanceParams
from ..errors import ConfigError, InputError
from ._inputs import finite_vector3, vector3
from .plan import DrillingPlan
from .surgeon_kernel import REGION_DTYPE, SURGEON_DTYPE, HandStatus, surgeon_step

__all__ = [
    "PROFILES",
    "REGION_DTYPE",
    "SURGEON_DTYPE",
    "WITHDRAWAL_FORCE_N",
    "SimulatedSurgeon",
    "SurgeonProfile",
    "surgeon_profile",
    "surgeon_step",
]

TREMOR_BAND_HZ = (8.0, 12.0)
#: The surgeon's pull on the tool while withdrawing it after a force fault [N]
#: (between the plan's approach and the felt tissue force: :meth:`SimulatedSurgeon.withdrawal_wrench`).
WITHDRAWAL_FORCE_N = 2.0
# below this length of approach + felt direction the two (nearly) cancel: pull along the approach
_BISECTOR_MIN = 1e-6
_NOISE_ROWS = 1024  # drift-noise draws per block (3 each)


@dataclass(frozen=True)
class SurgeonProfile:
    """Parameters of a simulated surgeon (SI units).

    Attributes:
        name: Profile name.
        feed_speed: Intended burr speed in contact with bone [m/s].
        free_speed: Intended speed in air [m/s].
        critical_speed_factor: Multiplies ``feed_speed`` on regions over a critical structure.
        force_bound: Largest hand force the surgeon applies [N].
        stiffness: Spring K of the hand on the lag [N/m].
        damping: Damper D of the hand on the velocity error [N*s/m].
        comfort_force: Felt force below which the surgeon does not back off, on bone [N].
        comfort_force_critical: The same over a critical structure [N].
        backoff: b, how strongly the intended speed falls above the comfort force [1/N].
        reaction_time: Time constant of the felt-force perception [s].
        tremor_amplitude: RMS tremor force per axis [N] (8-12 Hz).
        drift_amplitude: RMS slow drift force per axis [N].
        drift_time_constant: Correlation time of the drift [s].
        erratic_rate: Rate of sudden fast moves [1/s] (0: none).
        erratic_speed: Intended speed during a fast move [m/s].
        erratic_duration: Length of a fast move [s].
        contact_force: Felt force above which the surgeon considers the burr in contact [N].
        resistance_weight: Share, in [0, 1], of the robot's resistance (the hand force that
            does not turn into motion at ``familiar_admittance``) the surgeon reads as a felt
            force for the back-off (module docstring). 0: the robot's stiffening goes unnoticed.
        familiar_admittance: The robot's admittance the surgeon is used to [m/(s*N)]: its
            unscaled gain G (default the controller's default translational gain).
    """

    name: str
    feed_speed: float
    free_speed: float
    critical_speed_factor: float
    force_bound: float
    stiffness: float
    damping: float
    comfort_force: float
    comfort_force_critical: float
    backoff: float
    reaction_time: float
    tremor_amplitude: float
    drift_amplitude: float
    drift_time_constant: float
    erratic_rate: float = 0.0
    erratic_speed: float = 0.0
    erratic_duration: float = 0.0
    contact_force: float = 0.15
    resistance_weight: float = 0.0
    familiar_admittance: float = AdmittanceParams.translational_gain

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ConfigError("surgeon.name", self.name, "must be a non-empty string")
        positive = (
            "feed_speed",
            "free_speed",
            "critical_speed_factor",
            "force_bound",
            "stiffness",
            "reaction_time",
            "drift_time_constant",
            "contact_force",
            "familiar_admittance",
        )
        for f in dataclasses.fields(self):
            if f.name == "name":
                continue
            v = finite_float(f"surgeon.{f.name}", getattr(self, f.name))
            check_positive(f"surgeon.{f.name}", v, allow_zero=f.name not in positive)
        if self.resistance_weight > 1.0:
            raise ConfigError("surgeon.resistance_weight", self.resistance_weight, "must be in [0, 1]")
        if self.erratic_rate > 0 and (self.erratic_speed <= 0 or self.erratic_duration <= 0):
            raise ConfigError(
                "surgeon.erratic_speed", self.erratic_speed, "erratic moves need a speed and a duration > 0"
            )

    def scaled(self, *, force_bound: float = 1.0, feed_speed: float = 1.0) -> SurgeonProfile:
        """A copy with the force bound and the feed speed multiplied (sensitivity studies)."""
        return dataclasses.replace(
            self,
            force_bound=self.force_bound * check_positive("force_bound scale", force_bound),
            feed_speed=self.feed_speed * check_positive("feed_speed scale", feed_speed),
        )


PROFILES: Mapping[str, SurgeonProfile] = {
    "attending": SurgeonProfile(
        name="attending",
        feed_speed=6.0e-3,
        free_speed=8e-3,
        critical_speed_factor=0.6,
        force_bound=2.0,
        stiffness=2000.0,
        damping=20.0,
        comfort_force=1.2,
        comfort_force_critical=0.7,
        backoff=8.0,
        reaction_time=0.08,
        tremor_amplitude=0.03,
        drift_amplitude=0.03,
        drift_time_constant=2.0,
        resistance_weight=1.0,
    ),
    "novice": SurgeonProfile(
        name="novice",
        feed_speed=7.0e-3,
        free_speed=12e-3,
        critical_speed_factor=0.8,
        force_bound=3.0,
        stiffness=2000.0,
        damping=20.0,
        comfort_force=1.6,
        comfort_force_critical=1.2,
        backoff=1.0,
        reaction_time=0.2,
        tremor_amplitude=0.08,
        drift_amplitude=0.1,
        drift_time_constant=2.0,
        resistance_weight=1.0,
    ),
    "erratic": SurgeonProfile(
        name="erratic",
        feed_speed=6.0e-3,
        free_speed=15e-3,
        critical_speed_factor=0.9,
        force_bound=4.0,
        stiffness=2500.0,
        damping=20.0,
        comfort_force=1.6,
        comfort_force_critical=1.2,
        backoff=1.0,
        reaction_time=0.2,
        tremor_amplitude=0.1,
        drift_amplitude=0.15,
        drift_time_constant=1.5,
        erratic_rate=0.4,
        erratic_speed=12e-3,
        erratic_duration=0.3,
        resistance_weight=1.0,
    ),
}
"""The calibrated surgeon profiles by name (``attending``, ``novice``, ...; see :func:`surgeon_profile`); not retuned after calibration."""


def surgeon_profile(surgeon: str | SurgeonProfile) -> SurgeonProfile:
    """Resolve a profile name of :data:`PROFILES` (or pass a profile through)."""
    if isinstance(surgeon, SurgeonProfile):
        return surgeon
    if isinstance(surgeon, str) and surgeon in PROFILES:
        return PROFILES[surgeon]
    raise ConfigError(
        "surgeon", surgeon, f"unknown surgeon profile; expected one of {sorted(PROFILES)} or a SurgeonProfile"
    )


class SimulatedSurgeon:
    """A surgeon's hand: hand wrench from the plan, the tool's motion and the felt force.

    Args:
        profile: The surgeon's parameters (read into the kernel's arrays at construction).
        plan: The drilling plan (patient frame).
        rng: Random generator (tremor phases and frequencies, drift, erratic moves).
        region_time: Time spent on each region of the plan [s]. Default 12.
        reach_tolerance: Distance at which a waypoint counts as reached [m]. Default 0.3 mm.
        waypoint_timeout: Time after which an unreached waypoint is given up [s]. Default 4.
        deep_share: Share of a critical region's time kept for its deepest level, in [0, 1)
            (module docstring). Default 0: the plan's order whatever the time.
    """

    def __init__(
        self,
        profile: SurgeonProfile,
        plan: DrillingPlan,
        rng: np.random.Generator,
        *,
        region_time: float = 12.0,
        reach_tolerance: float = 0.3e-3,
        waypoint_timeout: float = 4.0,
        deep_share: float = 0.0,
    ):
        if not isinstance(profile, SurgeonProfile):
            raise ConfigError("profile", profile, "expected a SurgeonProfile")
        if not isinstance(plan, DrillingPlan):
            raise ConfigError("plan", plan, "expected a DrillingPlan")
        self.profile = profile
        self.plan = plan
        times = (
            check_positive("region_time", region_time),
            check_positive("reach_tolerance", reach_tolerance),
            check_positive("waypoint_timeout", waypoint_timeout),
        )
        self._rng = rng
        self._surgeon = _surgeon_record(profile, rng, times, len(plan.regions))
        self._record()["deep_share"] = _check_share(deep_share)
        self._regions, self._waypoints = _plan_records(plan)
        self._noise = np.empty((0, 3))
        self._noise_i = 0
        self._region = 0  # the record's region after the last step (the kernel returns it)
        h = self._record()
        h["erratic_end"] = -1.0
        h["erratic_next"] = self._draw_erratic(0.0)

    def _record(self) -> np.void:
        """The hand's :data:`SURGEON_DTYPE` record (a view: writing it writes the state)."""
        return records(self._surgeon, SURGEON_DTYPE)[0]

    @property
    def region_time(self) -> float:
        """Time spent on each region of the plan [s] (assignable)."""
        return float(self._record()["region_time"])

    @region_time.setter
    def region_time(self, value: float) -> None:
        self._record()["region_time"] = check_positive("region_time", value)

    @property
    def deep_share(self) -> float:
        """Share of a critical region's time kept for its deepest level (assignable; module docstring)."""
        return float(self._record()["deep_share"])

    @deep_share.setter
    def deep_share(self, value: float) -> None:
        self._record()["deep_share"] = _check_share(value)

    @property
    def reach_tolerance(self) -> float:
        """Distance at which a waypoint counts as reached [m] (assignable)."""
        return float(self._record()["reach_tolerance"])

    @reach_tolerance.setter
    def reach_tolerance(self, value: float) -> None:
        self._record()["reach_tolerance"] = check_positive("reach_tolerance", value)

    @property
    def waypoint_timeout(self) -> float:
        """Time after which an unreached waypoint is given up [s] (assignable)."""
        return float(self._record()["waypoint_timeout"])

    @waypoint_timeout.setter
    def waypoint_timeout(self, value: float) -> None:
        self._record()["waypoint_timeout"] = check_positive("waypoint_timeout", value)

    # -- plan progress -------------------------------------------------------
    def _draw_erratic(self, t: float) -> float:
        rate = self.profile.erratic_rate
        return t + float(self._rng.exponential(1.0 / rate)) if rate > 0 else math.inf

    def _target(self) -> NDArray[np.float64]:
        h = self._record()
        reg = records(self._regions, REGION_DTYPE)[int(h["region"])]
        wp = int(h["waypoint"])
        if wp < 0:
            return np.asarray(reg["entry"])
        return np.asarray(self._waypoints[int(reg["first"]) + wp])

    @property
    def region(self) -> str:
        """Structure of the region being worked on."""
        return self.plan.regions[self._region].structure

    @property
    def target(self) -> NDArray[np.float64]:
        """Current waypoint (3,) [m], patient frame (a copy)."""
        return self._target().copy()

    @property
    def drill_on(self) -> bool:
        """True while the drill spins (always, in these sessions: the burr runs during the whole session)."""
        return True

    # -- the hand ---------------------------------------------------------------
    def withdrawal_wrench(self, felt_force: ArrayLike | None = None) -> NDArray[np.float64]:
        """The hand wrench (6,) [N, N*m] of a surgeon pulling the tool back out (patient axes).

        After a latched force fault the robot admits only withdrawal along the
        tissue force (:mod:`forcectl.safety.recovery`). A surgeon pulls the tool
        back the way it came *and* away from the load felt through it: the pull,
        :data:`WITHDRAWAL_FORCE_N` [N], is along the bisector of the plan's
        approach direction ``a`` (from the bone towards the surgeon) and the felt
        tissue force's direction ``f / |f|``, :math:`(a + f/|f|) / |a + f/|f||`,
        no torque. Without a felt force (None, zero, or one pointing straight
        against the approach) the pull is along ``a`` alone.

        Why not the approach alone: a burr wedged sideways against bone feels a
        mostly lateral force; a pull along the approach is then perpendicular to
        it, the recovery law (which moves only along the tissue force) admits
        nothing and the burr stays loaded, so every reset is refused. The
        bisector has a component of about ``0.7 * WITHDRAWAL_FORCE_N`` along the
        felt force whatever the wedge, so the robot backs the burr out of the
        wall. The caller keeps calling :meth:`hand_wrench` meanwhile so the
        hand's state (reference point, tremor, drift) moves on with time.

        Args:
            felt_force: Tissue force on the tool (3,) [N], patient axes, or None.

        Raises:
            InputError: ``felt_force`` is not a finite 3-vector.
        """
        a = self.plan.approach
        d = a
        if felt_force is not None:
            f = finite_vector3("felt_force", felt_force)
            fn = math.sqrt(float(f @ f))
            if fn > 0.0:
                s = a + f / fn
                sn = math.sqrt(float(s @ s))
                if sn > _BISECTOR_MIN:
                    d = s / sn
        out = np.zeros(6)
        out[:3] = WITHDRAWAL_FORCE_N * d
        return out

    def hand_wrench(
        self, t: float, tip_position: ArrayLike, tip_velocity: ArrayLike, felt_force: float | ArrayLike
    ) -> NDArray[np.float64]:
        """Hand wrench (6,) [N, N*m] at the tool tip, patient axes, at time ``t`` [s].

        Args:
            t: Time [s], non-decreasing between calls.
            tip_position: Burr centre (3,) [m], patient frame.
            tip_velocity: Burr velocity (3,) [m/s], patient frame.
            felt_force: Tool-tissue force the surgeon feels: its magnitude [N] or the (3,) vector.
        """
        p = vector3("tip_position", tip_position)
        v = vector3("tip_velocity", tip_velocity)
        tt = _float("t", t)
        felt = _felt_value(felt_force)
        out = np.empty(6)
        while True:  # the kernel checks every value first; it asks for the random draws in the stream's order
            status, ni, region = surgeon_step(
                self._surgeon, self._regions, self._waypoints, self._noise, self._noise_i, tt, p, v, felt, out
            )
            if status == HandStatus.OK:
                self._noise_i = ni
                self._region = int(region)
                return out
            if status == HandStatus.DRAW_ERRATIC:  # its exponential draw comes before this step's drift draw
                h = self._record()
                h["erratic_end"] = tt + self.profile.erratic_duration
                h["erratic_next"] = self._draw_erratic(tt)
            elif status == HandStatus.DRAW_NOISE:
                self._noise = self._rng.standard_normal((_NOISE_ROWS, 3))
                self._noise_i = 0
            else:
                self._refuse(status, tt, tip_position, tip_velocity, felt_force)

    # -- compiled callers (the simulated backends step the hand in their own kernel) --------------
    @property
    def kernel_state(self) -> tuple[NDArray[np.uint8], NDArray[np.uint8], NDArray[np.float64]]:
        """The hand's record, the plan's records and the waypoints, shared, never replaced.

        The first three arguments of :func:`~forcectl.sim.surgeon_kernel.surgeon_step`,
        for compiled callers that step the hand in their own kernel (the simulated
        backends, :func:`forcectl.sim.physics.physics_kernel`). The kernel checks its
        values itself; a caller whose call did not step (any status but ``OK``, also
        the draws) steps through :meth:`hand_wrench` instead, which draws in the
        stream's order. A call that stepped is reported with :meth:`kernel_stepped`.
        """
        return self._surgeon, self._regions, self._waypoints

    @property
    def kernel_noise(self) -> tuple[NDArray[np.float64], int]:
        """The drift's noise triples and the index of the next unused one (``surgeon_step``'s ``noise``, ``ni``)."""
        return self._noise, self._noise_i

    def kernel_stepped(self, noise_index: int, region: int) -> None:
        """Take the result of a ``surgeon_step`` call that stepped (status ``OK``) on :attr:`kernel_state`.

        Args:
            noise_index: The kernel's index of the next unused noise triple.
            region: The kernel's region index after the step.
        """
        self._noise_i = noise_index
        self._region = region

    def _refuse(self, status: int, t: float, tip_position: Any, tip_velocity: Any, felt_force: Any) -> NoReturn:
        """Raise the error of a refused step (its :class:`HandStatus`), naming the value."""
        if status == HandStatus.BAD_TIP:
            finite_vector3("tip_position", tip_position)
        elif status == HandStatus.BAD_VELOCITY:
            finite_vector3("tip_velocity", tip_velocity)
        elif status == HandStatus.BAD_FELT:
            _felt_magnitude(felt_force)
        elif status == HandStatus.BAD_TIME:
            finite_float("t", t)
        elif status == HandStatus.BACKWARDS:
            raise ConfigError("t", t, f"time went backwards (last call at {self.last_step_time})")
        raise InputError("hand_wrench", "unknown status of a refused step", value=int(status))

    @property
    def last_step_time(self) -> float | None:
        """Time of the last step [s], None before the first."""
        h = self._record()
        return float(h["t_last"]) if h["started"] else None

    @property
    def erratic_until(self) -> float:
        """End of the current (or last) erratic move [s]; -1 before the first."""
        return float(self._record()["erratic_end"])


def _float(name: str, value: float) -> float:
    """``value`` as a float (finiteness is checked by the kernel); the config error for text, bools, None."""
    if isinstance(value, (str, bytes, bytearray, bool)):
        return finite_float(name, value)  # raises
    try:
        return float(value)
    except (TypeError, ValueError):
        return finite_float(name, value)  # raises


def _felt_value(felt_force: float | ArrayLike) -> float:
    """The felt force's magnitude [N] for the kernel (which checks that it is finite); the error for bad input."""
    nd = getattr(felt_force, "ndim", None)  # arrays and numpy scalars have one; Python numbers and lists do not
    if nd == 0 or (nd is None and not isinstance(felt_force, (list, tuple))):
        return abs(_float("felt_force", felt_force))  # type: ignore[arg-type]
    return _felt_magnitude(felt_force)


def _number(name: str, value: float) -> float:
    """``value`` as a finite float, else the config error naming ``name`` (strings, bools and None refused)."""
    try:
        out = float(value)
    except (TypeError, ValueError):
        out = math.nan
    if isinstance(value, (str, bytes, bytearray, bool)) or not math.isfinite(out):
        return finite_float(name, value)  # raises
    return out


def _felt_magnitude(felt_force: float | ArrayLike) -> float:
    """The magnitude [N] of the felt force: a finite number or a finite (3,) vector; the error otherwise."""
    nd = getattr(felt_force, "ndim", None)  # arrays and numpy scalars have one; Python numbers and lists do not
    if nd == 0 or (nd is None and not isinstance(felt_force, (list, tuple))):
        return abs(_number("felt_force", felt_force))  # type: ignore[arg-type]
    return float(np.linalg.norm(as_finite_vector("felt_force", felt_force, 3)))


def _surgeon_record(
    profile: SurgeonProfile, rng: np.random.Generator, times: tuple[float, ...], n_regions: int
) -> NDArray[np.uint8]:
    """The hand's :data:`SURGEON_DTYPE` record (bytes): the profile's constants, the tremor drawn from ``rng``."""
    raw = record_bytes(SURGEON_DTYPE, 1)
    h = records(raw, SURGEON_DTYPE)[0]
    lo, hi = TREMOR_BAND_HZ
    h["tremor_w"] = 2.0 * math.pi * rng.uniform(lo, hi, size=(3, 3))
    h["tremor_phase"] = rng.uniform(0.0, 2.0 * math.pi, size=(3, 3))
    for f in dataclasses.fields(profile):
        if f.name in (SURGEON_DTYPE.names or ()):
            h[f.name] = getattr(profile, f.name)
    # three unit-amplitude sinusoids per axis have RMS sqrt(3/2): scale to the profile's RMS
    h["tremor_gain"] = profile.tremor_amplitude / math.sqrt(1.5)
    h["lead_max"] = profile.force_bound / profile.stiffness
    h["region_time"], h["reach_tolerance"], h["waypoint_timeout"] = times
    h["waypoint"] = -1  # -1: going to the region's entry; >= 0: waypoint index
    h["n_regions"] = n_regions
    return raw


def _check_share(value: float) -> float:
    v = finite_float("deep_share", value)
    if not 0.0 <= v < 1.0:
        raise ConfigError("deep_share", value, "must be in [0, 1)")
    return v


def _plan_records(plan: DrillingPlan) -> tuple[NDArray[np.uint8], NDArray[np.float64]]:
    """The plan's :data:`REGION_DTYPE` records (bytes) and the waypoints (k, 3) [m].

    The waypoints are every region's, region after region, then the regions' deep
    paths (``PlanRegion.deep_path``); a region without one sweeps its final cycle.
    """
    regions = plan.regions
    raw = record_bytes(REGION_DTYPE, len(regions))
    recs = records(raw, REGION_DTYPE)
    first = 0
    extra = int(sum(r.waypoints.shape[0] for r in regions))
    deep_paths = []
    for i, reg in enumerate(regions):
        n = int(reg.waypoints.shape[0])
        deep = None if reg.deep_path is None else np.asarray(reg.deep_path, dtype=np.float64).reshape(-1, 3)
        if deep is None or deep.shape[0] == 0:
            deep_first, deep_count = n - int(reg.final), int(reg.final)
        else:
            deep_first, deep_count = extra - first, deep.shape[0]
            deep_paths.append(deep)
            extra += deep.shape[0]
        entry = np.asarray(reg.entry, dtype=np.float64)
        recs[i] = (entry, first, n, int(reg.final), int(bool(reg.critical)), deep_first, deep_count)
        first += n
    waypoints = np.ascontiguousarray(np.vstack([r.waypoints for r in regions] + deep_paths), dtype=np.float64)
    return raw, waypoints
