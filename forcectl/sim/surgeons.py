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
* Erratic moves: Poisson events (``erratic_rate`` per second) during which the
  surgeon ignores the back-off and moves at ``erratic_speed`` for
  ``erratic_duration`` towards the waypoint (into the anatomy).

Progress through the plan: each region gets ``region_time`` seconds; inside a
region the waypoints are followed in order (a waypoint is reached within
``reach_tolerance``, or given up after ``waypoint_timeout``), and the deepest
level's sweep repeats until the region's time is over; the surgeon then
retracts to the region's entry point and moves to the next region (cycling).

Torques are zero: the surgeon holds the drill's orientation.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._checks import as_finite_vector, check_positive, finite_float
from ..errors import ConfigError
from .plan import DrillingPlan

__all__ = ["PROFILES", "SimulatedSurgeon", "SurgeonProfile", "surgeon_profile"]

TREMOR_BAND_HZ = (8.0, 12.0)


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
        )
        for f in dataclasses.fields(self):
            if f.name == "name":
                continue
            v = finite_float(f"surgeon.{f.name}", getattr(self, f.name))
            check_positive(f"surgeon.{f.name}", v, allow_zero=f.name not in positive)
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


#: The calibrated profiles (see the README, "Calibration", for the calibration runs; not retuned afterwards).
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
    ),
}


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
        profile: The surgeon's parameters.
        plan: The drilling plan (patient frame).
        rng: Random generator (tremor phases and frequencies, drift, erratic moves).
        region_time: Time spent on each region of the plan [s]. Default 12.
        reach_tolerance: Distance at which a waypoint counts as reached [m]. Default 0.3 mm.
        waypoint_timeout: Time after which an unreached waypoint is given up [s]. Default 4.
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
    ):
        if not isinstance(profile, SurgeonProfile):
            raise ConfigError("profile", profile, "expected a SurgeonProfile")
        if not isinstance(plan, DrillingPlan):
            raise ConfigError("plan", plan, "expected a DrillingPlan")
        self.profile = profile
        self.plan = plan
        self.region_time = check_positive("region_time", region_time)
        self.reach_tolerance = check_positive("reach_tolerance", reach_tolerance)
        self.waypoint_timeout = check_positive("waypoint_timeout", waypoint_timeout)
        self._rng = rng
        lo, hi = TREMOR_BAND_HZ
        self._tremor_w = 2.0 * math.pi * rng.uniform(lo, hi, size=(3, 3))
        self._tremor_phase = rng.uniform(0.0, 2.0 * math.pi, size=(3, 3))
        # three unit-amplitude sinusoids per axis have RMS sqrt(3/2): scale to the profile's RMS
        self._tremor_gain = profile.tremor_amplitude / math.sqrt(1.5)
        self._tw = self._tremor_w.ravel().tolist()
        self._tp = self._tremor_phase.ravel().tolist()
        self._drift = [0.0, 0.0, 0.0]
        self._noise: list[tuple[float, ...]] = []
        self._noise_i = 0
        self._xr = [0.0, 0.0, 0.0]
        self._tgt: tuple[float, ...] = (0.0, 0.0, 0.0)
        self._felt = 0.0
        self._t: float | None = None
        self._region = 0
        self._region_start = 0.0
        self._wp = -1  # -1: going to the region's entry; >= 0: waypoint index
        self._wp_start = 0.0
        self._retracting = False
        self._erratic_until = -1.0
        self._next_erratic = self._draw_erratic(0.0)
        self._lead_max = profile.force_bound / profile.stiffness

    # -- plan progress -------------------------------------------------------
    def _draw_erratic(self, t: float) -> float:
        rate = self.profile.erratic_rate
        return t + float(self._rng.exponential(1.0 / rate)) if rate > 0 else math.inf

    def _target(self) -> NDArray[np.float64]:
        reg = self.plan.regions[self._region]
        if self._wp < 0:
            return reg.entry
        return reg.waypoints[self._wp]

    def _set_target(self) -> None:
        self._tgt = tuple(float(x) for x in self._target())

    def _advance_plan(self, t: float, px: float, py: float, pz: float) -> None:
        reg = self.plan.regions[self._region]
        tx, ty, tz = self._tgt
        dist = math.sqrt((px - tx) ** 2 + (py - ty) ** 2 + (pz - tz) ** 2)
        if self._retracting:
            if dist < 4 * self.reach_tolerance or t - self._wp_start > self.waypoint_timeout:
                self._retracting = False
                self._region = (self._region + 1) % len(self.plan.regions)
                self._region_start = t
                self._wp = -1
                self._wp_start = t
                self._set_target()
            return
        if t - self._region_start >= self.region_time and len(self.plan.regions) > 1:
            self._retracting = True
            self._wp = -1
            self._wp_start = t
            self._set_target()
            return
        tol = 4 * self.reach_tolerance if self._wp < 0 else self.reach_tolerance
        if dist < tol or t - self._wp_start > self.waypoint_timeout:
            n = reg.waypoints.shape[0]
            nxt = self._wp + 1
            if nxt >= n:
                nxt = n - reg.final
            self._wp = nxt
            self._wp_start = t
            self._set_target()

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
    def _normal(self) -> tuple[float, float, float]:
        if self._noise_i >= len(self._noise):
            self._noise = [tuple(row) for row in self._rng.standard_normal((1024, 3)).tolist()]
            self._noise_i = 0
        z = self._noise[self._noise_i]
        self._noise_i += 1
        return z[0], z[1], z[2]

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
        p = as_finite_vector("tip_position", tip_position, 3)
        v = as_finite_vector("tip_velocity", tip_velocity, 3)
        ff = np.asarray(felt_force, dtype=np.float64)
        if ff.ndim == 0:
            f = finite_float("felt_force", float(ff))
        else:
            f = float(np.linalg.norm(as_finite_vector("felt_force", ff, 3)))
        tt = finite_float("t", t)
        if self._t is not None and tt < self._t:
            raise ConfigError("t", tt, f"time went backwards (last call at {self._t})")
        return self.hand_wrench_unchecked(tt, p, v, abs(f))

    def hand_wrench_unchecked(
        self, t: float, p: NDArray[np.float64], v: NDArray[np.float64], felt: float
    ) -> NDArray[np.float64]:
        """:meth:`hand_wrench` without input validation (the runner's hot path).

        Scalar arithmetic on Python floats: a call costs a few microseconds.
        """
        prof = self.profile
        px, py, pz = p.tolist()
        vx, vy, vz = v.tolist()
        if self._t is None:
            dt = 0.0
            self._xr = [px, py, pz]
            self._region_start = t
            self._wp_start = t
            self._set_target()
        else:
            dt = t - self._t
        self._t = t
        # perception of the tool-tissue force (first-order lag)
        if dt > 0.0:
            self._felt += (felt - self._felt) * min(1.0, dt / prof.reaction_time)
        self._advance_plan(t, px, py, pz)
        critical = self.plan.regions[self._region].critical
        tx, ty, tz = self._tgt
        # intended speed
        erratic = t < self._erratic_until
        if not erratic and t >= self._next_erratic:
            self._erratic_until = t + prof.erratic_duration
            self._next_erratic = self._draw_erratic(t)
            erratic = True
        if erratic:
            speed = prof.erratic_speed
        elif self._felt < prof.contact_force or self._wp < 0 or self._retracting:
            speed = prof.free_speed
        else:
            speed = prof.feed_speed * (prof.critical_speed_factor if critical else 1.0)
            excess = self._felt - (prof.comfort_force_critical if critical else prof.comfort_force)
            if excess > 0.0:
                speed /= 1.0 + prof.backoff * excess
        # reference point: towards the target at the intended speed, within the lead bound
        xr = self._xr
        ox, oy, oz = tx - xr[0], ty - xr[1], tz - xr[2]
        dist = math.sqrt(ox * ox + oy * oy + oz * oz)
        step = speed * dt
        if dist <= step or dist < 1e-12:
            xr[0], xr[1], xr[2] = tx, ty, tz
            ux = uy = uz = 0.0
        else:
            k = step / dist
            xr[0] += k * ox
            xr[1] += k * oy
            xr[2] += k * oz
            k = speed / dist
            ux, uy, uz = k * ox, k * oy, k * oz
        lx, ly, lz = xr[0] - px, xr[1] - py, xr[2] - pz
        ln = math.sqrt(lx * lx + ly * ly + lz * lz)
        lead_max = self._lead_max if not erratic else 2.0 * self._lead_max
        if ln > lead_max:
            k = lead_max / ln
            lx, ly, lz = lx * k, ly * k, lz * k
            xr[0], xr[1], xr[2] = px + lx, py + ly, pz + lz
        K, D, bound = prof.stiffness, prof.damping, prof.force_bound
        fx = K * lx + D * (ux - vx)
        fy = K * ly + D * (uy - vy)
        fz = K * lz + D * (uz - vz)
        fn = math.sqrt(fx * fx + fy * fy + fz * fz)
        if fn > bound:
            k = bound / fn
            fx, fy, fz = fx * k, fy * k, fz * k
        # tremor (three sinusoids per axis in 8-12 Hz) and drift (Ornstein-Uhlenbeck)
        if prof.tremor_amplitude > 0.0:
            g = self._tremor_gain
            sin = math.sin
            w, ph = self._tw, self._tp
            fx += g * (sin(w[0] * t + ph[0]) + sin(w[1] * t + ph[1]) + sin(w[2] * t + ph[2]))
            fy += g * (sin(w[3] * t + ph[3]) + sin(w[4] * t + ph[4]) + sin(w[5] * t + ph[5]))
            fz += g * (sin(w[6] * t + ph[6]) + sin(w[7] * t + ph[7]) + sin(w[8] * t + ph[8]))
        if prof.drift_amplitude > 0.0 and dt > 0.0:
            a = math.exp(-dt / prof.drift_time_constant)
            b = prof.drift_amplitude * math.sqrt(1.0 - a * a)
            zx, zy, zz = self._normal()
            dr = self._drift
            dr[0] = a * dr[0] + b * zx
            dr[1] = a * dr[1] + b * zy
            dr[2] = a * dr[2] + b * zz
            fx += dr[0]
            fy += dr[1]
            fz += dr[2]
        fn = math.sqrt(fx * fx + fy * fy + fz * fz)
        if fn > bound:
            k = bound / fn
            fx, fy, fz = fx * k, fy * k, fz * k
        return np.array((fx, fy, fz, 0.0, 0.0, 0.0))
