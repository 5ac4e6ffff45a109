"""The force estimator's book-keeping of one sensor's samples (:class:`SampleTrack`).

:class:`~forcectl.hal.estimation.ForceEstimator` keeps one per sensor: which
sample it saw last, the newest valid one (sequence number and timestamp), how
many samples were rejected (status flag or non-finite) or lost (gaps in the
sequence numbers), and how many sample periods a new sample comes after the
previous one (the filters' prediction steps). :meth:`SampleTrack.check` says
what a sample would be without taking it, :meth:`SampleTrack.commit` takes it,
so a caller can take a sample only once the rest of its update succeeded.
"""

from __future__ import annotations

import math

from ..errors import InputError
from .base import STATUS_OK, WrenchSample
from .estimator_kernels import all_finite

__all__ = ["SampleTrack"]


class SampleTrack:
    """The estimator's book-keeping for one sensor: the newest valid sample, gaps, status.

    Args:
        name: The sensor's role ("wrist", "drill"), named in errors.
        frame: The frame its samples must be in.

    Attributes:
        seq: Sequence number of the newest valid sample (None before the first).
        t: Its timestamp [s] (-inf before the first).
        status: Status word of the newest sample received (valid or not).
        received: The newest sample received (valid or not), or None.
        n_rejected: Samples rejected so far (status flag or non-finite).
        n_lost: Samples lost so far (gaps in the sequence numbers).
    """

    __slots__ = ("name", "frame", "seq", "t", "status", "received", "n_rejected", "n_lost")

    def __init__(self, name: str, frame: str):
        self.name = name
        self.frame = frame
        self.seq: int | None = None
        self.t = -math.inf
        self.status = STATUS_OK
        self.received: WrenchSample | None = None
        self.n_rejected = 0
        self.n_lost = 0

    def accept(self, s: WrenchSample, period: float) -> int:
        """0: nothing new; k >= 1: a new valid sample, k sample periods after the previous.

        ``s`` is a sample other than :attr:`received` (the caller skips None and the
        sample it already passed, the common case at 500 Hz over 200 Hz samples).
        :meth:`check`, then :meth:`commit`.
        """
        k = self.check(s, period)
        self.commit(s, k)
        return k if k > 0 else 0

    def check(self, s: WrenchSample, period: float) -> int:
        """What :meth:`accept` would make of ``s``, changing nothing: k >= 1 new and valid, 0 not fresh, -1 rejected.

        Raises:
            InputError: ``s`` is in another frame than this sensor's (``"<name>.frame"``).
        """
        if s.frame != self.frame:
            raise InputError(
                f"{self.name}.frame", f"expected {self.name} samples in frame {self.frame!r}", value=s.frame
            )
        if self.seq is not None and s.seq <= self.seq:
            return 0  # repeated (stuck) or out-of-order: not fresh data
        if s.status != STATUS_OK or not all_finite(s.wrench):
            return -1
        if self.seq is None:
            return 1
        return max(1, int(round((s.t - self.t) / period)))

    def commit(self, s: WrenchSample, k: int) -> None:
        """Take ``s`` as the newest sample received, ``k`` its :meth:`check`."""
        self.received = s
        self.status = int(s.status)
        if k < 0:
            self.n_rejected += 1
        elif k:
            if self.seq is not None:
                self.n_lost += max(0, s.seq - self.seq - 1)
            self.seq = int(s.seq)
            self.t = float(s.t)
