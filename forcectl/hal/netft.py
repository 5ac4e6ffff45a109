"""ATI Net F/T over UDP (RDT): a :class:`~forcectl.hal.ForceSensor` backend for a real box.

:meth:`NetFTSensor.start` sends the RDT start request (see
:mod:`forcectl.hal.netft_protocol`) to the box's UDP port 49152 and waits for
the first record; a box that does not answer within ``start_timeout_s`` fails
the start with one :class:`~forcectl.errors.SensorFault` line. A receive
thread then turns each 36-byte record into a :class:`~forcectl.hal.WrenchSample`
(counts times the calibration's scale, SI units), stamped on arrival with the
injected clock, and publishes it as :meth:`~NetFTSensor.latest`.

What the receive thread does with each datagram (the counters of
:class:`NetFTCounters`):

* not from the box's address, or not 36 bytes: counted (``foreign``,
  ``malformed``) and ignored; nothing a datagram holds can stop the thread
  (an unexpected error is counted as ``errors``);
* RDT sequence older than the newest (``out_of_order``) or equal to it
  (``duplicated``): dropped, the newest sample stays;
* a jump of the RDT sequence by k > 1: ``lost`` += k - 1, the sample is delivered;
* a non-zero status word: the sample is delivered with forcectl status bits
  set (never :data:`~forcectl.hal.base.STATUS_OK`, see ``status_map``), so it is
  invalid to every consumer; ``status_errors`` counts them;
* a channel at or beyond ``saturation_fraction`` x the calibrated range:
  :data:`~forcectl.hal.base.STATUS_SATURATED`, latched until :meth:`~NetFTSensor.tare`.

A stall (no valid record for ``stall_timeout_s``, watched by the receive
thread: a thread that could not run, because another held the interpreter lock,
first finds what waits in its socket and then watches that long again) puts the
sensor in the ``"stalled"`` state: :meth:`~NetFTSensor.latest` keeps returning the last
sample, whose sequence number no longer advances, so the safety layer's
freshness watchdog holds the robot after ``stale_after_s`` and latches a
fault after ``fault_after_s``. Records arriving after a stall are counted
(``ignored_while_stalled``) and not delivered: reconnecting is the explicit
:meth:`~NetFTSensor.reset`, which restarts streaming and continues the
sequence numbers after the last delivered one, never silently.

Sequence numbers of the samples are the RDT sequence unwrapped (64-bit),
continued across resets, so they increase strictly for every consumer.
"""

from __future__ import annotations

import ipaddress
import math
import select
import socket
import threading
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._checks import check_positive
from ..errors import ConfigError, SensorFault
from .base import STATUS_ERROR_MASK, STATUS_GAUGE_ERROR, STATUS_SATURATED, Clock, ForceSensor, WrenchSample
from .netft_protocol import (
    CMD_SET_SOFTWARE_BIAS,
    CMD_START_STREAMING,
    CMD_STOP_STREAMING,
    RDT_PORT,
    RECORD,
    RECORD_SIZE,
    NetFTCalibration,
    pack_request,
)

__all__ = ["DEFAULT_STATUS_MAP", "NetFTCounters", "NetFTSensor", "NetFTState", "sensor_from_config"]

NetFTState = Literal["stopped", "starting", "streaming", "stalled", "resetting"]

#: Box status bits -> forcectl status bits. Empty by default: ATI documents the
#: meaning of the box's bits per firmware, so every non-zero bit not mapped
#: becomes :data:`~forcectl.hal.base.STATUS_GAUGE_ERROR` ("the box reports an error");
#: the raw word is kept in :attr:`NetFTCounters.last_box_status`.
DEFAULT_STATUS_MAP: tuple[tuple[int, int], ...] = ()

_ARRIVALS = 4096  # arrival times kept for rate and jitter [samples]
_POLL_S = 0.02  # receive timeout: how often the thread looks at the stop flag and the stall clock [s]
_RETRY_S = 0.1  # the start request is resent this often while waiting for the first record [s]
# Right after a (re)start, a record this far behind the newest is the box's RDT sequence starting again (the
# start request took effect after records of the old stream were accepted), not a reordered datagram.
_RESTART_WINDOW = 256  # records after a start during which that can happen
_REORDER_DEPTH = 16  # a reordered datagram is never this far behind


@dataclass(frozen=True)
class NetFTCounters:
    """What the receive thread saw since :meth:`NetFTSensor.start` (a snapshot).

    Attributes:
        datagrams: Datagrams received from the box's address (every size).
        delivered: Samples published to :meth:`NetFTSensor.latest`.
        lost: RDT sequence numbers skipped (gaps).
        out_of_order: Records older than the newest delivered (dropped).
        duplicated: Records with the newest delivered sequence number (dropped).
        malformed: Datagrams that are not a 36-byte record (ignored).
        foreign: Datagrams from another address (ignored).
        status_errors: Delivered samples whose box status word was non-zero.
        saturated: Delivered samples flagged saturated.
        stalls: Times the stream stopped for longer than ``stall_timeout_s``.
        ignored_while_stalled: Records that arrived after a stall, before the :meth:`NetFTSensor.reset`.
        resets: Successful :meth:`NetFTSensor.reset` calls (reconnections).
        sequence_restarts: The box's RDT sequence started again just after a start
            request (the stream continues after the newest sample; no loss counted).
        errors: Unexpected errors handling a datagram (counted, never raised in the thread).
        last_box_status: Raw status word of the newest record (0: OK).
    """

    datagrams: int = 0
    delivered: int = 0
    lost: int = 0
    out_of_order: int = 0
    duplicated: int = 0
    malformed: int = 0
    foreign: int = 0
    status_errors: int = 0
    saturated: int = 0
    stalls: int = 0
    ignored_while_stalled: int = 0
    resets: int = 0
    sequence_restarts: int = 0
    errors: int = 0
    last_box_status: int = 0


_COUNTER_NAMES = tuple(NetFTCounters.__dataclass_fields__)
(
    _C_DGRAMS,
    _C_DELIVERED,
    _C_LOST,
    _C_OOO,
    _C_DUP,
    _C_MALFORMED,
    _C_FOREIGN,
    _C_STATUS,
    _C_SAT,
    _C_STALLS,
    _C_IGNORED,
    _C_RESETS,
    _C_RESTARTS,
    _C_ERRORS,
    _C_LAST_STATUS,
) = range(len(_COUNTER_NAMES))


def _status_map(value: Iterable[tuple[int, int]] | Mapping[int, int]) -> tuple[tuple[int, int], ...]:
    items = value.items() if isinstance(value, Mapping) else value
    out = []
    for mask, flags in items:
        if isinstance(mask, bool) or not isinstance(mask, int) or not 0 < mask <= 0xFFFFFFFF:
            raise ConfigError("status_map", mask, "expected a box status mask in 1..0xFFFFFFFF")
        if isinstance(flags, bool) or not isinstance(flags, int) or not flags or flags & ~STATUS_ERROR_MASK:
            raise ConfigError("status_map", flags, "expected forcectl status bits (hal.base.STATUS_*), not 0")
        out.append((mask, flags))
    return tuple(out)


class NetFTSensor(ForceSensor):
    """A six-axis force/torque sensor read through an ATI Net F/T box (see the module docstring).

    Args:
        host: The box's IP address or host name.
        calibration: Counts per force/torque unit and units (from
            :func:`~forcectl.hal.netft_protocol.fetch_calibration` or the config).
        clock: Stamps each sample on arrival (:class:`~forcectl.hal.WallClock` on hardware).
        name: Sensor name written into every sample.
        frame: Frame the box's wrenches are expressed in (its tool transform applied).
        rate_hz: The box's RDT output rate [Hz]; default the calibration's ``rdt_rate_hz``.
        calibrated_range: Full scale per channel [N, N*m] (scalar or (6,));
            default the calibration's; None on both: unknown (inf, no saturation check).
        port: The box's RDT port.
        start_timeout_s: How long :meth:`start` / :meth:`reset` wait for the first record [s].
        stall_timeout_s: No valid record for this long is a stall [s].
        saturation_fraction: Saturation level as a fraction of the calibrated range.
        status_map: Box status masks -> forcectl status bits (see :data:`DEFAULT_STATUS_MAP`).
        resources: Objects with ``close()`` closed by :meth:`close` after the
            sensor (e.g. the emulator a configuration started for it).
    """

    def __init__(
        self,
        host: str,
        calibration: NetFTCalibration,
        *,
        clock: Clock,
        name: str = "netft",
        frame: str = "netft",
        rate_hz: float | None = None,
        calibrated_range: ArrayLike | None = None,
        port: int = RDT_PORT,
        start_timeout_s: float = 1.0,
        stall_timeout_s: float = 0.25,
        saturation_fraction: float = 1.05,
        status_map: Iterable[tuple[int, int]] | Mapping[int, int] = DEFAULT_STATUS_MAP,
        resources: Iterable[Any] = (),
    ):
        if not isinstance(calibration, NetFTCalibration):
            raise ConfigError("calibration", calibration, "expected a NetFTCalibration")
        if not isinstance(clock, Clock):
            raise ConfigError("clock", clock, "expected a Clock (an object with now() -> seconds)")
        if not isinstance(host, str) or not host:
            raise ConfigError("host", host, "expected the box's address or host name")
        if isinstance(port, bool) or not isinstance(port, int) or not 0 < port < 65536:
            raise ConfigError("port", port, "expected a UDP port in 1..65535")
        self.host, self.port = host, port
        self.calibration = calibration
        self._clock = clock
        self._name, self._frame = str(name), str(frame)
        rate = rate_hz if rate_hz is not None else calibration.rdt_rate_hz
        if rate is None:
            raise ConfigError("rate_hz", None, "not given and the calibration has no RDT rate (comrdtrate)")
        self._rate_hz = check_positive("rate_hz", rate)
        rng = calibrated_range if calibrated_range is not None else calibration.calibrated_range
        arr = np.full(6, math.inf) if rng is None else np.asarray(rng, dtype=np.float64)
        if arr.ndim == 0:
            arr = np.full(6, float(arr))
        if arr.shape != (6,) or np.any(np.isnan(arr)) or np.any(arr <= 0):
            raise ConfigError("calibrated_range", rng, "expected a scalar or 6 values > 0 [N, N*m]")
        arr.setflags(write=False)
        self._range = arr
        self.start_timeout_s = check_positive("start_timeout_s", start_timeout_s)
        self.stall_timeout_s = check_positive("stall_timeout_s", stall_timeout_s)
        frac = check_positive("saturation_fraction", saturation_fraction)
        scale = calibration.scale
        self._scale_f, self._scale_t = float(scale[0]), float(scale[3])
        # |counts| at or beyond this saturate (inf: range unknown)
        self._sat_counts = tuple(float(x) * frac / float(k) for x, k in zip(arr, scale, strict=True))
        self._status_map = _status_map(status_map)
        self._resources = list(resources)
        self._lock = threading.Lock()
        self._first = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._sock: socket.socket | None = None
        self._addr: tuple[str, int] | None = None
        self._state: NetFTState = "stopped"
        self._c = [0] * len(_COUNTER_NAMES)
        self._latest: WrenchSample | None = None
        self._last_rdt: int | None = None  # RDT sequence of the newest delivered record (since the last start)
        self._seq = 0  # sequence number of the newest delivered sample
        self._last_rx = 0.0  # time.monotonic() of the newest valid record (stall clock)
        self._last_dgram = 0.0  # time.monotonic() of the newest datagram from the box (reset's drain)
        self._idle_polls = 0  # receive timeouts (or junk datagrams) since the newest valid record
        self._poll_s = min(_POLL_S, self.stall_timeout_s / 2)  # the socket's receive timeout [s]
        self._stall_polls = max(2, math.ceil(self.stall_timeout_s / self._poll_s))
        self._since_start = 0  # records delivered since the last (re)start
        self._saturated = False
        self._tared = False
        self._arrivals = [math.nan] * _ARRIVALS

    # ------------------------------------------------------------------ lifecycle
    def start(self, *, wait: bool = True) -> None:
        """Open the socket, start the receive thread and request streaming.

        Args:
            wait: Wait (up to ``start_timeout_s``, resending the request) for
                the first record; False returns after the first request.

        Raises:
            SensorFault: Already started, the host does not resolve, or the box
                did not answer within ``start_timeout_s``.
        """
        if self._thread is not None:
            raise SensorFault(self._name, "already started (stop() first, or reset() to reconnect)")
        try:
            ip = socket.gethostbyname(self.host)
        except OSError as exc:
            raise SensorFault(self._name, f"Net F/T host {self.host!r} does not resolve ({exc})") from None
        self._addr = (ip, self.port)
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind(("127.0.0.1" if ipaddress.ip_address(ip).is_loopback else "0.0.0.0", 0))
        sock.settimeout(self._poll_s)
        self._sock = sock
        self._stop.clear()
        self._first.clear()
        with self._lock:
            self._state = "starting"
            self._last_rdt = None
        self._thread = threading.Thread(target=self._receive, name=f"netft-{self._name}", daemon=True)
        self._thread.start()
        self._send(CMD_START_STREAMING)
        if wait and not self._wait_first():
            self.stop()
            raise SensorFault(self._name, self._no_answer())

    def _no_answer(self) -> str:
        return (
            f"no answer from the Net F/T at {self.host}:{self.port} within {self.start_timeout_s:g} s "
            "(powered, on this network, RDT enabled?)"
        )

    def _wait_first(self) -> bool:
        deadline = time.monotonic() + self.start_timeout_s
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                return self._first.is_set()
            if self._first.wait(min(_RETRY_S, left)):
                return True
            self._send(CMD_START_STREAMING)  # UDP: the request may have been lost

    def stop(self) -> None:
        """Request the box to stop streaming, stop the receive thread, close the socket (idempotent)."""
        thread, sock = self._thread, self._sock
        if thread is None or sock is None:
            return
        try:
            self._send(CMD_STOP_STREAMING)
        except OSError:
            pass
        self._stop.set()
        thread.join(timeout=2.0)
        sock.close()
        self._thread = self._sock = None
        with self._lock:
            self._state = "stopped"

    def close(self) -> None:
        """:meth:`stop`, then close the attached resources (the emulator of an emulated box)."""
        self.stop()
        while self._resources:
            self._resources.pop().close()

    def __enter__(self) -> NetFTSensor:
        if self._thread is None:
            self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def reset(self) -> None:
        """Reconnect explicitly: stop streaming, let the old stream go quiet, start again, wait for the first record.

        Clears the stall; records of the old stream are ignored, and the next
        sample's sequence number follows the last delivered one (the box starts
        its RDT sequence again on a start request, a rebooted box too). The
        sensor is no longer tared (a rebooted box lost its bias): :meth:`tare` again.

        Raises:
            SensorFault: Not started, or the box did not answer within ``start_timeout_s``.
        """
        if self._thread is None:
            raise SensorFault(self._name, "reset() needs a started sensor (start() first)")
        with self._lock:
            self._state = "resetting"  # records of the old stream are ignored from here on
        self._send(CMD_STOP_STREAMING)
        self._wait_quiet()
        self._first.clear()
        with self._lock:
            self._state = "starting"
            self._last_rdt = None
        self._send(CMD_START_STREAMING)
        if not self._wait_first():
            with self._lock:
                self._state = "stalled"
            raise SensorFault(self._name, "reset: " + self._no_answer())
        with self._lock:
            self._c[_C_RESETS] += 1
        self._tared = False  # a box that rebooted lost its bias: tare again before engaging

    def _wait_quiet(self) -> None:
        """Wait until no datagram came for 3 periods (at least 10 ms), at most ``start_timeout_s``."""
        quiet = max(3.0 / self._rate_hz, 0.01)
        deadline = time.monotonic() + self.start_timeout_s
        while (now := time.monotonic()) < deadline and now - self._last_dgram < quiet:
            time.sleep(quiet / 3)

    # ------------------------------------------------------------------ ForceSensor
    def latest(self) -> WrenchSample | None:
        """The newest delivered sample (None before the first)."""
        return self._latest

    def tare(self) -> None:
        """Send the software-bias command (the box zeroes its output at the current load); clear the saturation latch.

        The box does not acknowledge the command: the samples that follow show
        whether it took effect (``forcectl sensor check`` prints them).

        Raises:
            SensorFault: Not streaming, or no sample yet.
        """
        if self._thread is None or self._state not in ("streaming",):
            raise SensorFault(self._name, f"cannot tare while {self._state} (start() or reset() first)")
        if self._latest is None:
            raise SensorFault(self._name, "cannot tare before the first sample")
        self._send(CMD_SET_SOFTWARE_BIAS)
        with self._lock:
            self._saturated = False
        self._tared = True

    @property
    def is_tared(self) -> bool:
        """True once :meth:`tare` sent the bias command."""
        return self._tared

    # ------------------------------------------------------------------ inspection
    @property
    def state(self) -> NetFTState:
        """The connection: stopped, starting, streaming, stalled or resetting.

        ``"starting"`` waits for the first record; ``"resetting"`` is :meth:`reset`
        waiting for the old stream to go quiet.
        """
        return self._state

    @property
    def is_saturated(self) -> bool:
        """True while the saturation latch is set (cleared by :meth:`tare`)."""
        return self._saturated

    @property
    def status_map(self) -> tuple[tuple[int, int], ...]:
        """The box status masks and the forcectl status bits they map to."""
        return self._status_map

    @property
    def local_port(self) -> int | None:
        """The UDP port the records arrive on (None when stopped)."""
        sock = self._sock
        return None if sock is None else int(sock.getsockname()[1])

    def counters(self) -> NetFTCounters:
        """A consistent snapshot of the receive thread's counters."""
        with self._lock:
            return NetFTCounters(*self._c)

    def recent_arrivals(self) -> NDArray[np.float64]:
        """Arrival times [s, the injected clock] of the last delivered samples, oldest first (up to 4096)."""
        with self._lock:
            n = self._c[_C_DELIVERED]
            k = n % _ARRIVALS
            a = self._arrivals[:n] if n <= _ARRIVALS else self._arrivals[k:] + self._arrivals[:k]
        return np.array(a)

    # ------------------------------------------------------------------ internals
    def _send(self, command: int) -> None:
        sock, addr = self._sock, self._addr
        if sock is not None and addr is not None:
            sock.sendto(pack_request(command), addr)

    def _receive(self) -> None:
        """The receive thread: one datagram at a time until :meth:`stop`."""
        sock = self._sock
        assert sock is not None
        buf = bytearray(RECORD_SIZE + 1)  # one byte more: a longer datagram is seen as malformed
        stop = self._stop
        while not stop.is_set():
            try:
                n, addr = sock.recvfrom_into(buf)
            except TimeoutError:
                self._check_stall(sock)
                continue
            except OSError:
                if stop.is_set():
                    return
                with self._lock:
                    self._c[_C_ERRORS] += 1
                time.sleep(_POLL_S)
                continue
            try:
                delivered = self._handle(buf, n, addr)
            except Exception:  # nothing a datagram holds may stop the thread
                delivered = False
                with self._lock:
                    self._c[_C_ERRORS] += 1
            if not delivered:  # a stream of junk or foreign datagrams is still a stall
                self._check_stall(sock)

    def _check_stall(self, sock: socket.socket) -> None:
        """Declare a stall when no valid record came for ``stall_timeout_s`` and none is waiting in the socket.

        The socket is looked at first: a receive thread that could not run for
        a while (another thread held the interpreter lock) finds the records
        that arrived meanwhile there, and that is no stall of the box. Nor is
        a silence the thread did not watch (an emulated box in the same process
        starved with it): the thread must also have looked ``stall_timeout_s /
        receive timeout`` times without a record, so after a starvation the
        stall is declared only once it has watched that long.
        """
        if select.select([sock], [], [], 0)[0]:
            return
        with self._lock:
            self._idle_polls += 1
            if (
                self._state == "streaming"
                and self._idle_polls >= self._stall_polls
                and time.monotonic() - self._last_rx > self.stall_timeout_s
            ):
                self._state = "stalled"
                self._c[_C_STALLS] += 1

    def _handle(self, buf: bytearray, n: int, addr: tuple[str, int]) -> bool:
        """One datagram (``n`` bytes in ``buf``) from ``addr``: count, check, convert, publish; True when delivered."""
        c = self._c
        if addr != self._addr:
            with self._lock:
                c[_C_FOREIGN] += 1
            return False
        t = self._clock.now()
        with self._lock:
            c[_C_DGRAMS] += 1
            self._last_dgram = time.monotonic()
            if n != RECORD_SIZE:
                c[_C_MALFORMED] += 1
                return False
            if self._state == "stalled" or self._state == "resetting":
                c[_C_IGNORED] += 1
                return False
            rdt, _ft, status, fx, fy, fz, tx, ty, tz = RECORD.unpack_from(buf)
            c[_C_LAST_STATUS] = status
            last = self._last_rdt
            if last is None:  # the first record since start/reset: continue after the last delivered seq
                seq = self._seq + 1 if self._latest is not None else rdt
                self._since_start = 0
            else:
                d = (rdt - last) & 0xFFFFFFFF
                if d == 0:
                    c[_C_DUP] += 1
                    return False
                if d >= 0x80000000:  # behind the newest (modulo 2**32)
                    if self._since_start >= _RESTART_WINDOW or 0x100000000 - d <= _REORDER_DEPTH:
                        c[_C_OOO] += 1
                        return False
                    d = 1  # the box's sequence started again after our start request: continue after the newest
                    c[_C_RESTARTS] += 1
                else:
                    c[_C_LOST] += d - 1
                seq = self._seq + d
            self._since_start += 1
            if status:
                flags = self._box_status(status)
                c[_C_STATUS] += 1
            else:
                flags = 0
            lv = self._sat_counts  # the saturation check on the integer counts: no float work per channel
            if (
                abs(fx) >= lv[0]
                or abs(fy) >= lv[1]
                or abs(fz) >= lv[2]
                or abs(tx) >= lv[3]
                or abs(ty) >= lv[4]
                or abs(tz) >= lv[5]
            ):
                self._saturated = True
            if self._saturated:
                flags |= STATUS_SATURATED
                c[_C_SAT] += 1
            sf, st = self._scale_f, self._scale_t
            w = np.array((fx * sf, fy * sf, fz * sf, tx * st, ty * st, tz * st))
            self._last_rdt = rdt
            self._seq = seq
            self._last_rx = time.monotonic()
            self._idle_polls = 0
            self._arrivals[c[_C_DELIVERED] % _ARRIVALS] = t  # a list: cheaper to write than an array
            c[_C_DELIVERED] += 1
            self._latest = WrenchSample(self._name, t, seq, w, self._frame, flags)
            if self._state == "starting":
                self._state = "streaming"
                self._first.set()
        return True

    def _box_status(self, status: int) -> int:
        """The forcectl status bits of a non-zero box status word (never 0)."""
        flags = 0
        covered = 0
        for mask, bits in self._status_map:
            covered |= mask
            if status & mask:
                flags |= bits
        if status & ~covered:
            flags |= STATUS_GAUGE_ERROR
        return flags


def sensor_from_config(
    config: Mapping[str, Any],
    *,
    name: str,
    where: str,
    clock: Clock,
    truth: Callable[[float], NDArray[np.float64]] | None,
) -> ForceSensor:
    """A started :class:`NetFTSensor` from a ``forcectl run`` sensor section (``kind: netft``).

    See :func:`forcectl.hal.netft_config.sensor_from_config` for the fields.
    """
    from .netft_config import sensor_from_config as build

    return build(config, name=name, where=where, clock=clock, truth=truth)
