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
With ``deep_share`` > 0 the last ``deep_share`` of a critical region's time
belongs to the deepest level (skeletonising): a surgeon still on the upper levels
(or widening) then, at the next waypoint, goes straight down to the nearer end of
the region's skeletonising line at the deepest level (``PlanRegion.deep_path``) and
sweeps it to and fro until the region's time is over, leaving the rest of the
widening undone (0, the default, keeps the plan's order whatever the time).

Torques are zero: the surgeon holds the drill's orientation.

Speed: a step of the hand (plan progress, intended speed, reference point,
spring-damper, tremor, drift) is one compiled kernel, :func:`surgeon_step`, on
state arrays preallocated in ``__init__``. The random draws stay in Python, on the same generator and in
the same order: the drift noise in blocks of 1024 x 3 as before, and the
exponential draw of the next erratic move before the step that starts one.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._checks import as_finite_vector, check_positive, finite_float
from .._jit import njit
from ..errors import ConfigError
from .plan import DrillingPlan, PlanRegion

__all__ = ["PROFILES", "WITHDRAWAL_FORCE_N", "SimulatedSurgeon", "SurgeonProfile", "surgeon_profile", "surgeon_step"]

TREMOR_BAND_HZ = (8.0, 12.0)
#: The surgeon's pull on the tool while withdrawing it after a force fault [N] (along the plan's approach).
WITHDRAWAL_FORCE_N = 2.0
_NOISE_ROWS = 1024  # drift-noise draws per block (3 each)

# the surgeon's float vector S: state, then constants
(_XR, _TGT, _FELT, _REG_START, _WP_START, _DRIFT) = (0, 3, 6, 7, 8, 9)
(_FEED, _FREE, _CRIT_FACTOR, _BOUND, _K, _D, _COMFORT, _COMFORT_CRIT, _BACKOFF, _REACTION) = range(12, 22)
(_TREMOR_AMP, _DRIFT_AMP, _DRIFT_TC, _ERRATIC_SPEED, _CONTACT, _TREMOR_GAIN, _LEAD_MAX) = range(22, 29)
(_REGION_TIME, _REACH, _WP_TIMEOUT, _TREMOR_W, _TREMOR_PH, _DEEP_SHARE, _S_SIZE) = (29, 30, 31, 32, 41, 50, 51)
# the surgeon's int vector I: state (region, waypoint or -1 for the entry, retracting, deep sweep direction
# or 0), then per region [waypoint offset, waypoint count, final, critical, deepest line's first waypoint,
# its waypoints] from index _I_PLAN on, _I_STRIDE each
(_REGION, _WP, _RETRACT, _NREG, _DEEP, _I_PLAN, _I_STRIDE) = (0, 1, 2, 3, 4, 5, 6)


@njit
def _set_target(S: NDArray[np.float64], I: NDArray[np.int64], P: NDArray[np.float64]) -> None:
    """Target = the region's entry (waypoint -1) or its current waypoint; ``P`` rows: entries, then waypoints."""
    reg = I[_REGION]
    wp = I[_WP]
    row = reg if wp < 0 else I[_NREG] + I[_I_PLAN + _I_STRIDE * reg] + wp
    S[_TGT] = P[row, 0]
    S[_TGT + 1] = P[row, 1]
    S[_TGT + 2] = P[row, 2]


@njit
def _advance_plan(
    S: NDArray[np.float64], I: NDArray[np.int64], P: NDArray[np.float64], t: float, px: float, py: float, pz: float
) -> None:
    tx, ty, tz = S[_TGT], S[_TGT + 1], S[_TGT + 2]
    dist = math.sqrt((px - tx) ** 2 + (py - ty) ** 2 + (pz - tz) ** 2)
    tol0 = S[_REACH]
    if I[_RETRACT]:
        if dist < 4 * tol0 or t - S[_WP_START] > S[_WP_TIMEOUT]:
            I[_RETRACT] = 0
            I[_DEEP] = 0
            I[_REGION] = (I[_REGION] + 1) % I[_NREG]
            S[_REG_START] = t
            I[_WP] = -1
            S[_WP_START] = t
            _set_target(S, I, P)
        return
    if t - S[_REG_START] >= S[_REGION_TIME] and I[_NREG] > 1:
        I[_RETRACT] = 1
        I[_WP] = -1
        S[_WP_START] = t
        _set_target(S, I, P)
        return
    tol = 4 * tol0 if I[_WP] < 0 else tol0
    if dist < tol or t - S[_WP_START] > S[_WP_TIMEOUT]:
        base = _I_PLAN + _I_STRIDE * I[_REGION]
        n = I[base + 1]
        if I[_DEEP] == 0 and _deep_due(S, I, base, t):
            _enter_deep(S, I, P, base, tx, ty, tz)
        elif I[_DEEP] != 0:
            _step_deep(I, base)
        else:
            nxt = I[_WP] + 1
            if nxt >= n:
                nxt = n - I[base + 2]
            I[_WP] = nxt
        S[_WP_START] = t
        _set_target(S, I, P)


@njit
def _deep_due(S: NDArray[np.float64], I: NDArray[np.int64], base: int, t: float) -> bool:
    """A critical region's deepest-level share of its time has begun and the surgeon is not in the final cycle."""
    share = S[_DEEP_SHARE]
    if share <= 0.0 or I[base + 3] == 0 or I[_WP] >= I[base + 1] - I[base + 2]:
        return False
    return t - S[_REG_START] >= (1.0 - share) * S[_REGION_TIME]


@njit
def _enter_deep(
    S: NDArray[np.float64], I: NDArray[np.int64], P: NDArray[np.float64], base: int, tx: float, ty: float, tz: float
) -> None:
    """Go to the end of the deepest centre line nearer the waypoint just left, to sweep it from there."""
    first, count = I[base + 4], I[base + 5]
    last = first + count - 1
    row0 = I[_NREG] + I[base]
    a, b = P[row0 + first], P[row0 + last]
    da = (a[0] - tx) ** 2 + (a[1] - ty) ** 2 + (a[2] - tz) ** 2
    db = (b[0] - tx) ** 2 + (b[1] - ty) ** 2 + (b[2] - tz) ** 2
    if da <= db:
        I[_WP], I[_DEEP] = first, 1
    else:
        I[_WP], I[_DEEP] = last, -1


@njit
def _step_deep(I: NDArray[np.int64], base: int) -> None:
    """The next waypoint of the to-and-fro sweep along the deepest centre line."""
    first, count = I[base + 4], I[base + 5]
    nxt = I[_WP] + I[_DEEP]
    if nxt < first or nxt >= first + count:
        I[_DEEP] = -I[_DEEP]
        nxt = min(max(I[_WP] + I[_DEEP], first), first + count - 1)
    I[_WP] = nxt


@njit
def surgeon_step(
    S: NDArray[np.float64],
    I: NDArray[np.int64],
    P: NDArray[np.float64],
    noise: NDArray[np.float64],
    ni: int,
    t: float,
    dt: float,
    erratic: bool,
    p: NDArray[np.float64],
    v: NDArray[np.float64],
    felt: float,
    out: NDArray[np.float64],
) -> int:
    """One step of the hand model (module docstring): hand wrench into ``out`` (6,), patient axes.

    ``S`` (float state and profile constants), ``I`` (int state and plan
    layout) and ``P`` (region entries, then all waypoints) are the surgeon's
    arrays; ``dt`` the time since the previous step (0 on the first);
    ``erratic`` whether an erratic move is under way. ``noise[ni]`` is the next
    standard normal triple for the drift (used when the drift amplitude and
    ``dt`` are > 0). Returns the index of the next unused triple.
    """
    px, py, pz = p[0], p[1], p[2]
    vx, vy, vz = v[0], v[1], v[2]
    # perception of the tool-tissue force (first-order lag)
    if dt > 0.0:
        S[_FELT] += (felt - S[_FELT]) * min(1.0, dt / S[_REACTION])
    _advance_plan(S, I, P, t, px, py, pz)
    base = _I_PLAN + _I_STRIDE * I[_REGION]
    critical = I[base + 3] != 0
    tx, ty, tz = S[_TGT], S[_TGT + 1], S[_TGT + 2]
    # intended speed
    felt_now = S[_FELT]
    if erratic:
        speed = S[_ERRATIC_SPEED]
    elif felt_now < S[_CONTACT] or I[_WP] < 0 or I[_RETRACT] != 0:
        speed = S[_FREE]
    else:
        speed = S[_FEED] * (S[_CRIT_FACTOR] if critical else 1.0)
        excess = felt_now - (S[_COMFORT_CRIT] if critical else S[_COMFORT])
        if excess > 0.0:
            speed /= 1.0 + S[_BACKOFF] * excess
    # reference point: towards the target at the intended speed, within the lead bound
    ox, oy, oz = tx - S[_XR], ty - S[_XR + 1], tz - S[_XR + 2]
    dist = math.sqrt(ox * ox + oy * oy + oz * oz)
    step = speed * dt
    if dist <= step or dist < 1e-12:
        S[_XR], S[_XR + 1], S[_XR + 2] = tx, ty, tz
        ux = uy = uz = 0.0
    else:
        k = step / dist
        S[_XR] += k * ox
        S[_XR + 1] += k * oy
        S[_XR + 2] += k * oz
        k = speed / dist
        ux, uy, uz = k * ox, k * oy, k * oz
    lx, ly, lz = S[_XR] - px, S[_XR + 1] - py, S[_XR + 2] - pz
    ln = math.sqrt(lx * lx + ly * ly + lz * lz)
    lead_max = S[_LEAD_MAX] if not erratic else 2.0 * S[_LEAD_MAX]
    if ln > lead_max:
        k = lead_max / ln
        lx, ly, lz = lx * k, ly * k, lz * k
        S[_XR], S[_XR + 1], S[_XR + 2] = px + lx, py + ly, pz + lz
    K, D, bound = S[_K], S[_D], S[_BOUND]
    fx = K * lx + D * (ux - vx)
    fy = K * ly + D * (uy - vy)
    fz = K * lz + D * (uz - vz)
    fn = math.sqrt(fx * fx + fy * fy + fz * fz)
    if fn > bound:
        k = bound / fn
        fx, fy, fz = fx * k, fy * k, fz * k
    # tremor (three sinusoids per axis in 8-12 Hz) and drift (Ornstein-Uhlenbeck)
    if S[_TREMOR_AMP] > 0.0:
        g = S[_TREMOR_GAIN]
        w = _TREMOR_W
        ph = _TREMOR_PH
        fx += g * (math.sin(S[w] * t + S[ph]) + math.sin(S[w + 1] * t + S[ph + 1]) + math.sin(S[w + 2] * t + S[ph + 2]))
        fy += g * (
            math.sin(S[w + 3] * t + S[ph + 3]) + math.sin(S[w + 4] * t + S[ph + 4]) + math.sin(S[w + 5] * t + S[ph + 5])
        )
        fz += g * (
            math.sin(S[w + 6] * t + S[ph + 6]) + math.sin(S[w + 7] * t + S[ph + 7]) + math.sin(S[w + 8] * t + S[ph + 8])
        )
    if S[_DRIFT_AMP] > 0.0 and dt > 0.0:
        a = math.exp(-dt / S[_DRIFT_TC])
        b = S[_DRIFT_AMP] * math.sqrt(1.0 - a * a)
        S[_DRIFT] = a * S[_DRIFT] + b * noise[ni, 0]
        S[_DRIFT + 1] = a * S[_DRIFT + 1] + b * noise[ni, 1]
        S[_DRIFT + 2] = a * S[_DRIFT + 2] + b * noise[ni, 2]
        ni += 1
        fx += S[_DRIFT]
        fy += S[_DRIFT + 1]
        fz += S[_DRIFT + 2]
    fn = math.sqrt(fx * fx + fy * fy + fz * fz)
    if fn > bound:
        k = bound / fn
        fx, fy, fz = fx * k, fy * k, fz * k
    out[0] = fx
    out[1] = fy
    out[2] = fz
    out[3] = 0.0
    out[4] = 0.0
    out[5] = 0.0
    return ni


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


def _check_share(value: float) -> float:
    v = finite_float("deep_share", value)
    if not 0.0 <= v < 1.0:
        raise ConfigError("deep_share", value, "must be in [0, 1)")
    return v


def _deep_rows(regions: tuple[PlanRegion, ...]) -> tuple[list[tuple[int, int]], list[NDArray[np.float64]]]:
    """Per region the deep sweep's first waypoint index (relative to the region's) and count, and the extra rows.

    A region's ``deep_path`` goes after every region's waypoints in the kernel's
    ``P``; without one the sweep is the region's ``final`` cycle.
    """
    offsets = np.cumsum([0] + [int(r.waypoints.shape[0]) for r in regions])
    extra: list[NDArray[np.float64]] = []
    row = int(offsets[-1])
    out = []
    for i, r in enumerate(regions):
        n = int(r.waypoints.shape[0])
        if r.deep_path is None or np.asarray(r.deep_path).shape[0] == 0:
            out.append((n - int(r.final), int(r.final)))
            continue
        path = np.asarray(r.deep_path, dtype=np.float64).reshape(-1, 3)
        out.append((row - int(offsets[i]), path.shape[0]))
        extra.append(path)
        row += path.shape[0]
    return out, extra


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
        lo, hi = TREMOR_BAND_HZ
        # kept in S only (the kernel's state): tremor frequencies and phases, gain, largest lead
        tremor_w = 2.0 * math.pi * rng.uniform(lo, hi, size=(3, 3))
        tremor_phase = rng.uniform(0.0, 2.0 * math.pi, size=(3, 3))
        # three unit-amplitude sinusoids per axis have RMS sqrt(3/2): scale to the profile's RMS
        tremor_gain = profile.tremor_amplitude / math.sqrt(1.5)
        lead_max = profile.force_bound / profile.stiffness
        regions = plan.regions
        S = np.zeros(_S_SIZE)
        pr = profile
        S[_FEED : _LEAD_MAX + 1] = (
            pr.feed_speed,
            pr.free_speed,
            pr.critical_speed_factor,
            pr.force_bound,
            pr.stiffness,
            pr.damping,
            pr.comfort_force,
            pr.comfort_force_critical,
            pr.backoff,
            pr.reaction_time,
            pr.tremor_amplitude,
            pr.drift_amplitude,
            pr.drift_time_constant,
            pr.erratic_speed,
            pr.contact_force,
            tremor_gain,
            lead_max,
        )
        S[_REGION_TIME], S[_REACH], S[_WP_TIMEOUT] = times
        S[_DEEP_SHARE] = _check_share(deep_share)
        S[_TREMOR_W : _TREMOR_W + 9] = tremor_w.ravel()
        S[_TREMOR_PH : _TREMOR_PH + 9] = tremor_phase.ravel()
        I = np.zeros(_I_PLAN + _I_STRIDE * len(regions), dtype=np.int64)
        I[_WP] = -1  # -1: going to the region's entry; >= 0: waypoint index
        I[_NREG] = len(regions)
        off = 0
        deep, extra = _deep_rows(regions)
        for i, reg in enumerate(regions):
            n = int(reg.waypoints.shape[0])
            k = _I_PLAN + _I_STRIDE * i
            I[k : k + _I_STRIDE] = (off, n, int(reg.final), int(bool(reg.critical)), *deep[i])
            off += n
        self._S, self._I = S, I
        self._P = np.ascontiguousarray(
            np.vstack(
                [np.asarray(r.entry, dtype=np.float64).reshape(1, 3) for r in regions]
                + [r.waypoints for r in regions]
                + extra
            ),
            dtype=np.float64,
        )
        self._noise = np.empty((0, 3))
        self._noise_i = 0
        self._t: float | None = None
        self._erratic_until = -1.0
        self._next_erratic = self._draw_erratic(0.0)

    @property
    def region_time(self) -> float:
        """Time spent on each region of the plan [s] (assignable)."""
        return float(self._S[_REGION_TIME])

    @region_time.setter
    def region_time(self, value: float) -> None:
        self._S[_REGION_TIME] = check_positive("region_time", value)

    @property
    def deep_share(self) -> float:
        """Share of a critical region's time kept for its deepest level (assignable; module docstring)."""
        return float(self._S[_DEEP_SHARE])

    @deep_share.setter
    def deep_share(self, value: float) -> None:
        self._S[_DEEP_SHARE] = _check_share(value)

    @property
    def reach_tolerance(self) -> float:
        """Distance at which a waypoint counts as reached [m] (assignable)."""
        return float(self._S[_REACH])

    @reach_tolerance.setter
    def reach_tolerance(self, value: float) -> None:
        self._S[_REACH] = check_positive("reach_tolerance", value)

    @property
    def waypoint_timeout(self) -> float:
        """Time after which an unreached waypoint is given up [s] (assignable)."""
        return float(self._S[_WP_TIMEOUT])

    @waypoint_timeout.setter
    def waypoint_timeout(self, value: float) -> None:
        self._S[_WP_TIMEOUT] = check_positive("waypoint_timeout", value)

    # -- plan progress -------------------------------------------------------
    def _draw_erratic(self, t: float) -> float:
        rate = self.profile.erratic_rate
        return t + float(self._rng.exponential(1.0 / rate)) if rate > 0 else math.inf

    def _target(self) -> NDArray[np.float64]:
        reg = int(self._I[_REGION])
        wp = int(self._I[_WP])
        row = reg if wp < 0 else int(self._I[_NREG] + self._I[_I_PLAN + _I_STRIDE * reg]) + wp
        return np.asarray(self._P[row])

    @property
    def region(self) -> str:
        """Structure of the region being worked on."""
        return self.plan.regions[int(self._I[_REGION])].structure

    @property
    def target(self) -> NDArray[np.float64]:
        """Current waypoint (3,) [m], patient frame (a copy)."""
        return self._target().copy()

    @property
    def drill_on(self) -> bool:
        """True while the drill spins (always, in these sessions: the burr runs during the whole session)."""
        return True

    # -- the hand ---------------------------------------------------------------
    def withdrawal_wrench(self) -> NDArray[np.float64]:
        """The hand wrench (6,) [N, N*m] of a surgeon pulling the tool back out (patient axes).

        After a latched force fault the robot admits only withdrawal
        (:mod:`forcectl.safety.recovery`): the surgeon pulls with
        :data:`WITHDRAWAL_FORCE_N` along the plan's approach direction (from the
        bone towards the surgeon), no torque. The caller keeps calling
        :meth:`hand_wrench_unchecked` meanwhile so the hand's state (reference
        point, tremor, drift) moves on with time.
        """
        out = np.zeros(6)
        out[:3] = WITHDRAWAL_FORCE_N * self.plan.approach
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
        """:meth:`hand_wrench` without input validation (the runner's hot path; kernel :func:`surgeon_step`).

        ``p`` and ``v`` are float64 (3,) arrays; returns a new (6,) array.
        """
        last = self._t
        if last is None:
            dt = 0.0
            S = self._S
            S[_XR : _XR + 3] = p
            S[_REG_START] = t
            S[_WP_START] = t
            S[_TGT : _TGT + 3] = self._target()
        else:
            dt = t - last
        self._t = t
        # an erratic move starts: its exponential draw comes before this step's drift draw (the stream order)
        erratic = t < self._erratic_until
        if not erratic and t >= self._next_erratic:
            self._erratic_until = t + self.profile.erratic_duration
            self._next_erratic = self._draw_erratic(t)
            erratic = True
        if self._noise_i >= self._noise.shape[0] and dt > 0.0 and self.profile.drift_amplitude > 0.0:
            self._noise = self._rng.standard_normal((_NOISE_ROWS, 3))
            self._noise_i = 0
        out = np.empty(6)
        self._noise_i = surgeon_step(
            self._S, self._I, self._P, self._noise, self._noise_i, t, dt, erratic, p, v, felt, out
        )
        return out
