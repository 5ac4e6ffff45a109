r"""The gain schedule sigma(t) of situational-aware force control.

With F = |F_T| the tool-tissue force magnitude [N], C the contact threshold and
U the force threshold of the operating structure:

.. math::

    \sigma(t) = \begin{cases}
      \sigma_{high} & F < C \quad\text{("free")}\\
      \sigma_{contact} & C \le F < U \quad\text{("contact")}\\
      (\sigma_{contact} - \sigma_{low})\, e^{-\eta (F - U)(t - t_0)} + \sigma_{low}
        & F \ge U \quad\text{("decay")}
    \end{cases}

where t0 is the time at which F first reached U in the current excursion; the
excursion (and t0) ends when F drops below U. sigma(t0) = sigma_contact, so
the schedule is continuous when the decay starts.

Two optional refinements, both off by default (then the output is exactly the
formula): a hysteresis band (a regime entered at a threshold is left only when
F falls below threshold - hysteresis) and a slew-rate limit on sigma.

The schedule's state and parameters are one :data:`GAIN_DTYPE` record, stored
as its bytes (:mod:`forcectl._records`); :func:`gain_step` is the compiled
entry point that advances it (the controller's fused tick,
:mod:`forcectl.tick_kernel`, calls it; :meth:`GainSchedule.update` is it with
the inputs validated).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from ._checks import real_number
from ._jit import njit
from ._records import record_bytes, records
from .config import GainParams
from .errors import ConfigError, InputError

__all__ = ["GAIN_DTYPE", "GainCode", "GainSchedule", "GainState", "Regime", "gain_regime", "gain_step"]

Regime = Literal["free", "contact", "decay"]
_INF = math.inf


class GainCode(IntEnum):
    """The regime as stored in the record (``GAIN_DTYPE.regime``)."""

    FREE = 0
    CONTACT = 1
    DECAY = 2


#: The regime names by :class:`GainCode`.
REGIMES: tuple[Regime, Regime, Regime] = ("free", "contact", "decay")

#: The gain schedule's record: its parameters (copied from :class:`~forcectl.config.GainParams`)
#: and its state.
#:
#: ``sigma_high``, ``sigma_contact``, ``sigma_low``: the gains; ``eta`` [1/(N*s)];
#: ``contact_threshold`` C [N]; ``hysteresis`` [N]; ``max_sigma_rate`` [1/s]
#: (NaN: no slew-rate limit); ``regime``: a :class:`GainCode`; ``t0`` [s]: the
#: start of the decay excursion (NaN outside "decay"); ``t`` [s]: the time of
#: the last update (NaN before the first); ``sigma``: the last output.
GAIN_DTYPE = np.dtype(
    [
        ("sigma_high", np.float64),
        ("sigma_contact", np.float64),
        ("sigma_low", np.float64),
        ("eta", np.float64),
        ("contact_threshold", np.float64),
        ("hysteresis", np.float64),
        ("max_sigma_rate", np.float64),
        ("regime", np.int64),
        ("t0", np.float64),
        ("t", np.float64),
        ("sigma", np.float64),
    ]
)


@njit
def gain_regime(gain: NDArray[np.uint8]) -> int:
    """The :class:`GainCode` of the last update of the record ``gain`` (bytes of one :data:`GAIN_DTYPE`)."""
    return int(gain.view(GAIN_DTYPE)[0]["regime"])


@njit
def gain_step(gain: NDArray[np.uint8], F: float, U: float, t: float) -> float:
    """Advance the schedule of the record ``gain`` (bytes of one :data:`GAIN_DTYPE`) to ``t``; return sigma.

    ``F``: |F_T| [N], finite and >= 0; ``U``: the operating structure's
    threshold [N]; ``t`` [s]: finite (the caller checks F and t;
    :meth:`GainSchedule.update` checks all three). Returns NaN, changing
    nothing, when ``t`` is before the record's ``t`` (time went backwards) or
    U is not finite and > C.
    """
    g = gain.view(GAIN_DTYPE)[0]
    t_last = g["t"]
    C = g["contact_threshold"]
    if t < t_last or not C < U < math.inf:  # t < NaN is False: no update yet
        return math.nan
    h = g["hysteresis"]
    prev = g["regime"]
    # thresholds for leaving the current regime (hysteresis lowers them)
    if F >= U or (prev == GainCode.DECAY and h > 0 and F >= U - h):
        regime = GainCode.DECAY
    elif F >= C or (prev != GainCode.FREE and h > 0 and F >= C - h):
        regime = GainCode.CONTACT
    else:
        regime = GainCode.FREE
    if regime == GainCode.DECAY:
        if prev != GainCode.DECAY or math.isnan(g["t0"]):
            g["t0"] = t
        excess = max(F - U, 0.0)
        target = (g["sigma_contact"] - g["sigma_low"]) * math.exp(-g["eta"] * excess * (t - g["t0"])) + g["sigma_low"]
    else:
        g["t0"] = math.nan
        target = g["sigma_contact"] if regime == GainCode.CONTACT else g["sigma_high"]
    rate = g["max_sigma_rate"]
    if not math.isnan(rate) and not math.isnan(t_last):
        step = rate * (t - t_last)
        sigma = g["sigma"]
        target = min(max(target, sigma - step), sigma + step)
    g["regime"] = regime
    g["t"] = t
    g["sigma"] = target
    return float(target)  # a Python float also when run uncompiled


@dataclass(frozen=True)
class GainState:
    """Inspectable state of the schedule.

    Attributes:
        regime: "free", "contact" or "decay".
        sigma: Last output.
        t0: Start of the current decay excursion [s], or None outside "decay".
        t: Time of the last update [s], or None before the first.
    """

    regime: Regime
    sigma: float
    t0: float | None
    t: float | None


class GainSchedule:
    """A small state machine computing sigma(t) from |F_T|, U and t.

    State: one :data:`GAIN_DTYPE` record (:attr:`kernel_state`), advanced by :func:`gain_step`.

    Args:
        params: Gain parameters (the paper's defaults when omitted).

    Example:
        >>> sched = GainSchedule(GainParams())
        >>> sched.update(0.1, 0.8, 0.0), sched.regime
        (1.7, 'free')
    """

    def __init__(self, params: GainParams | None = None):
        if params is not None and not isinstance(params, GainParams):
            raise ConfigError("params", type(params).__name__, "expected a GainParams or None")
        self._state = record_bytes(GAIN_DTYPE, 1)
        self.params = params if params is not None else GainParams()

    @property
    def params(self) -> GainParams:
        """The gain parameters (assigning new ones writes them into the record; the state is kept)."""
        return self._params

    @params.setter
    def params(self, params: GainParams) -> None:
        if not isinstance(params, GainParams):
            raise ConfigError("params", type(params).__name__, "expected a GainParams")
        first = not hasattr(self, "_params")
        self._params = params
        g = records(self._state, GAIN_DTYPE)[0]
        for name in ("sigma_high", "sigma_contact", "sigma_low", "eta", "contact_threshold", "hysteresis"):
            g[name] = getattr(params, name)
        g["max_sigma_rate"] = math.nan if params.max_sigma_rate is None else params.max_sigma_rate
        if first:
            self.reset()

    @property
    def kernel_state(self) -> NDArray[np.uint8]:
        """The schedule's record as bytes (shared, not copied): the entry point for compiled callers.

        ``gain_step(schedule.kernel_state, F, U, t)`` is :meth:`update` without its checks.
        """
        return self._state

    def _record(self) -> Any:
        return records(self._state, GAIN_DTYPE)[0]

    def reset(self) -> None:
        """Return to the free regime with no excursion and no time history."""
        g = self._record()
        g["regime"] = GainCode.FREE
        g["t0"] = math.nan
        g["t"] = math.nan
        g["sigma"] = self._params.sigma_high

    # -- state -------------------------------------------------------------
    @property
    def regime(self) -> Regime:
        """Regime of the last update."""
        return REGIMES[gain_regime(self._state)]

    @property
    def t0(self) -> float | None:
        """Start of the current decay excursion [s], None outside "decay"."""
        t0 = float(self._record()["t0"])
        return None if math.isnan(t0) else t0

    @property
    def sigma(self) -> float:
        """Last output."""
        return float(self._record()["sigma"])

    @property
    def state(self) -> GainState:
        """A frozen snapshot of the state."""
        t = float(self._record()["t"])
        return GainState(self.regime, self.sigma, self.t0, None if math.isnan(t) else t)

    # -- update ------------------------------------------------------------
    def update(self, force_norm: float, U: float, t: float) -> float:
        """Advance to time ``t`` with force magnitude ``force_norm`` [N] and threshold ``U`` [N].

        Args:
            force_norm: |F_T| [N], finite and >= 0.
            U: Force threshold of the operating structure [N]; must exceed C.
            t: Time [s]; must not decrease between calls.

        Returns:
            sigma (dimensionless).

        Raises:
            InputError: a force or time that is not a number (a string, None),
                non-finite or negative force, non-finite time, time going back.
            ConfigError: U not a number, or U <= C.
        """
        F = force_norm if type(force_norm) is float else real_number("force_norm", force_norm, "N")
        if not 0.0 <= F < _INF:  # also refuses NaN
            raise InputError("force_norm", "must be finite and >= 0", value=force_norm)
        t = t if type(t) is float else real_number("t", t, "s")
        if not -_INF < t < _INF:
            raise InputError("t", "must be finite", value=t)
        if type(U) is not float:
            try:
                U = real_number("U", U, "N")
            except InputError:
                raise ConfigError("U", U, "expected a number [N]") from None
        C = self._params.contact_threshold
        if not C < U < _INF:  # also refuses NaN
            raise ConfigError("U", U, f"must be finite and > contact_threshold C ({C} N)")
        sigma = gain_step(self._state, F, U, t)
        if sigma != sigma:  # NaN: refused (U was checked above: time went backwards), nothing changed
            raise InputError("t", f"time went backwards from {float(self._record()['t'])}", value=t)
        return sigma
