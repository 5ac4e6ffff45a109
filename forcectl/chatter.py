"""Chatter metrics of a session: regime switches and the high-frequency content of the commanded tip velocity.

The paper reports that "no chattering or jittering was observed"; these
numbers make that checkable, per session and per study condition, from the
recording alone (columns ``t``, ``q_i``, ``dq_i``, ``regime``):

* **Regime switches per second**: changes of the gain-schedule regime (free,
  contact, decay) between consecutive ticks, divided by the session's duration.
* **High-frequency content** of the commanded tool-tip velocity ``v = J_p(q) dq``
  [m/s] (Jacobian of the robot model at the recorded q): the share of its
  power (mean removed, per axis, summed over axes) above ``cutoff_hz``
  (default 20 Hz: above the 8-12 Hz physiological tremor a surgeon's hand
  puts into the command, below the 250 Hz Nyquist rate of a 500 Hz loop),
  from Welch's periodogram, and the RMS of that part [m/s].

A switching controller that chatters (a fixture toggling between active and
inactive, a regime flickering at a threshold) shows up as switches per second
and as power above the cutoff that the hand did not put there.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from ._checks import check_positive
from .errors import RecordingError

if TYPE_CHECKING:
    from .admittance import RobotModel

__all__ = ["ChatterMetrics", "chatter_metrics", "high_frequency_share"]

DEFAULT_CUTOFF_HZ = 20.0


@dataclass(frozen=True)
class ChatterMetrics:
    """Chatter of one session.

    Attributes:
        duration_s: Time covered by the ticks [s].
        regime_switches: Number of regime changes between consecutive ticks.
        switches_per_s: regime_switches / duration_s [1/s].
        hf_share: Share of the commanded tip velocity's power above the cutoff (0..1; NaN when it never moved).
        hf_rms_m_s: RMS of the tip velocity's part above the cutoff [m/s].
        cutoff_hz: The cutoff [Hz].
    """

    duration_s: float
    regime_switches: int
    switches_per_s: float
    hf_share: float
    hf_rms_m_s: float
    cutoff_hz: float

    def to_dict(self) -> dict[str, float]:
        """The numbers as a plain mapping."""
        return {
            "duration_s": self.duration_s,
            "regime_switches": float(self.regime_switches),
            "switches_per_s": self.switches_per_s,
            "hf_share": self.hf_share,
            "hf_rms_m_s": self.hf_rms_m_s,
            "cutoff_hz": self.cutoff_hz,
        }


def high_frequency_share(
    v: NDArray[np.float64], rate_hz: float, cutoff_hz: float = DEFAULT_CUTOFF_HZ
) -> tuple[float, float]:
    """``(share, rms)`` of the power of ``v`` (m, k) [m/s] above ``cutoff_hz``, summed over its k columns.

    Welch periodogram (segments of up to 1024 samples, Hann window, each
    column's mean removed). share is NaN when the signal carries no power.
    """
    from scipy.signal import welch

    x = np.asarray(v, dtype=np.float64)
    if x.ndim == 1:
        x = x[:, None]
    if x.shape[0] < 16:
        return math.nan, math.nan
    f, p = welch(x - x.mean(axis=0), fs=rate_hz, nperseg=min(1024, x.shape[0]), axis=0)
    total = float(p.sum())
    df = float(f[1] - f[0])
    high = float(p[f > cutoff_hz].sum())
    if not total > 0.0:
        return math.nan, 0.0
    return high / total, math.sqrt(high * df)


def _column_block(ticks: Any, prefix: str, n: int, source: str) -> NDArray[np.float64]:
    cols = [f"{prefix}_{i}" for i in range(n)]
    missing = [c for c in cols if c not in ticks.columns]
    if missing:
        raise RecordingError(source, f"missing columns {missing} for the chatter metrics")
    return ticks[cols].to_numpy(dtype=np.float64)


def chatter_metrics(
    recording: Any,
    model: RobotModel | None = None,
    *,
    cutoff_hz: float = DEFAULT_CUTOFF_HZ,
    source: str = "<recording>",
) -> ChatterMetrics:
    """Chatter metrics from a recording (``read_recording``'s result) or its ticks DataFrame.

    Args:
        recording: A ``Recording`` (``.ticks``) or a pandas DataFrame of ticks.
        model: Robot model for the tip Jacobian (default: the REMS).
        cutoff_hz: Frequency above which velocity content counts as high [Hz].
        source: Name used in error messages.

    Raises:
        RecordingError: a required column is missing or the time is not increasing.
    """
    from .admittance import RobotModel

    cutoff = check_positive("cutoff_hz", cutoff_hz)
    ticks = getattr(recording, "ticks", recording)
    if "t" not in ticks.columns or "regime" not in ticks.columns:
        raise RecordingError(source, "missing column 't' or 'regime' for the chatter metrics")
    m = model if model is not None else RobotModel.rems()
    t = ticks["t"].to_numpy(dtype=np.float64)
    if t.size < 2 or not np.all(np.diff(t) > 0):
        raise RecordingError(source, "the tick times must increase (at least 2 ticks)")
    duration = float(t[-1] - t[0])
    regime = ticks["regime"].astype(str).to_numpy()
    switches = int(np.count_nonzero(regime[1:] != regime[:-1]))
    q = _column_block(ticks, "q", m.nq, source)
    dq = _column_block(ticks, "dq", m.nv, source)
    v = np.empty((t.size, 3))
    for k in range(t.size):
        v[k] = m.jacobian(np.ascontiguousarray(q[k]))[:3] @ dq[k]
    rate = (t.size - 1) / duration
    share, rms = high_frequency_share(v, rate, cutoff)
    return ChatterMetrics(duration, switches, switches / duration, share, rms, cutoff)
