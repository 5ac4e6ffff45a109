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
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

from ._checks import real_number
from .config import GainParams
from .errors import ConfigError, InputError

__all__ = ["GainSchedule", "GainState", "Regime"]

Regime = Literal["free", "contact", "decay"]
_INF = math.inf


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
        self.params = params if params is not None else GainParams()
        self.reset()

    def reset(self) -> None:
        """Return to the free regime with no excursion and no time history."""
        self._regime: Regime = "free"
        self._t0: float | None = None
        self._t: float | None = None
        self._sigma = self.params.sigma_high

    # -- state -------------------------------------------------------------
    @property
    def regime(self) -> Regime:
        """Regime of the last update."""
        return self._regime

    @property
    def t0(self) -> float | None:
        """Start of the current decay excursion [s], None outside "decay"."""
        return self._t0

    @property
    def sigma(self) -> float:
        """Last output."""
        return self._sigma

    @property
    def state(self) -> GainState:
        """A frozen snapshot of the state."""
        return GainState(self._regime, self._sigma, self._t0, self._t)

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
        p = self.params
        F = force_norm if type(force_norm) is float else real_number("force_norm", force_norm, "N")
        if not 0.0 <= F < _INF:  # also refuses NaN
            raise InputError("force_norm", "must be finite and >= 0", value=force_norm)
        t = t if type(t) is float else real_number("t", t, "s")
        if not -_INF < t < _INF:
            raise InputError("t", "must be finite", value=t)
        t_last = self._t
        if t_last is not None and t < t_last:
            raise InputError("t", f"time went backwards from {t_last}", value=t)
        if type(U) is not float:
            try:
                U = real_number("U", U, "N")
            except InputError:
                raise ConfigError("U", U, "expected a number [N]") from None
        C = p.contact_threshold
        if not C < U < _INF:  # also refuses NaN
            raise ConfigError("U", U, f"must be finite and > contact_threshold C ({C} N)")

        h = p.hysteresis
        prev = self._regime
        # thresholds for leaving the current regime (hysteresis lowers them)
        in_decay = F >= U or (prev == "decay" and h > 0 and F >= U - h)
        if in_decay:
            regime: Regime = "decay"
        elif F >= C or (prev != "free" and h > 0 and F >= C - h):
            regime = "contact"
        else:
            regime = "free"

        if regime == "decay":
            if prev != "decay" or self._t0 is None:
                self._t0 = t
            excess = max(F - U, 0.0)
            target = (p.sigma_contact - p.sigma_low) * math.exp(-p.eta * excess * (t - self._t0)) + p.sigma_low
        else:
            self._t0 = None
            target = p.sigma_contact if regime == "contact" else p.sigma_high

        if p.max_sigma_rate is not None and t_last is not None:
            step = p.max_sigma_rate * (t - t_last)
            target = min(max(target, self._sigma - step), self._sigma + step)

        self._regime = regime
        self._t = t
        self._sigma = target
        return target
