"""Hard force limit on the tool-tissue force: spikes pass, sustained force stops.

With F = |F_T| and L the hard limit: the monitor remembers the first tick time
t_a of the current run of ticks with F > L; when t - t_a > sustain (default
10 ms) it trips. A tick with F <= L ends the run. A single 200 Hz sample (held
for 5 ms) can never trip it; it only changes sigma, and the command changes by
at most the acceleration limit per tick.
"""

from __future__ import annotations

from .._checks import check_positive

__all__ = ["ForceLimitMonitor"]

_EPS = 1e-9


class ForceLimitMonitor:
    """Trips when |F_T| stays above ``limit_N`` for longer than ``sustain_s``.

    Args:
        limit_N: Hard limit [N].
        sustain_s: Allowed duration above the limit [s].
    """

    def __init__(self, limit_N: float = 5.0, sustain_s: float = 0.010):
        self.limit_N = check_positive("safety.force_limit", limit_N)
        self.sustain_s = check_positive("safety.force_sustain_s", sustain_s)
        self.reset()

    def reset(self) -> None:
        """End any run above the limit."""
        self._since: float | None = None

    def update(self, t: float, force_norm: float) -> bool:
        """Account |F_T| = ``force_norm`` [N] at tick time ``t`` [s]; True when it trips."""
        if force_norm > self.limit_N:
            if self._since is None:
                self._since = t
            return t - self._since > self.sustain_s + _EPS
        self._since = None
        return False

    @property
    def above(self) -> bool:
        """True while the force is in a run above the limit."""
        return self._since is not None

    @property
    def above_since(self) -> float | None:
        """Start of the current run above the limit [s], or None."""
        return self._since
