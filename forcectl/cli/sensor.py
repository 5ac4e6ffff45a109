"""``forcectl sensor check HOST``: connect to a Net F/T box, print its rate, jitter, status and a live wrench.

The first thing a lab does with a new box. It reads the calibration over HTTP
(or takes ``--counts-per-force`` / ``--counts-per-torque`` with ``--no-http``),
starts streaming, prints a line every ``--every`` seconds for ``--seconds``
seconds, then the counters. A box that does not answer is one error line and
exit status 1; so is a stream that stalls during the check.
"""

from __future__ import annotations

import argparse
import time
from typing import Any

import numpy as np

from ..errors import ConfigError, SensorFault
from .options import Opt, Options, boolean, positive_float, positive_int, string


def port(parameter: str, value: Any, source: str | None) -> int:
    """A UDP/TCP port number, 1..65535."""
    out = positive_int(parameter, value, source)
    if out > 65535:
        raise ConfigError(parameter, value, "expected a port number in 1..65535", source)
    return out


NAME = "sensor"
HELP = "check a Net F/T force sensor box: 'forcectl sensor check HOST' prints rate, jitter, status and a live wrench"
POSITIONAL = None
OPTIONS: tuple[Opt, ...] = (
    Opt("rdt_port", ("--rdt-port",), port, 49152, "UDP port of the box's RDT interface"),
    Opt("http_port", ("--http-port",), port, 80, "HTTP port of the box's calibration XML"),
    Opt("no_http", ("--no-http",), boolean, False, "do not read the calibration over HTTP (give the counts)", True),
    Opt("counts_per_force", ("--counts-per-force",), positive_float, None, "counts per force unit (with --no-http)"),
    Opt("counts_per_torque", ("--counts-per-torque",), positive_float, None, "counts per torque unit (with --no-http)"),
    Opt("force_unit", ("--force-unit",), string, "N", "force unit of the counts (with --no-http)"),
    Opt("torque_unit", ("--torque-unit",), string, "Nm", "torque unit of the counts (with --no-http)"),
    Opt("rate_hz", ("--rate-hz",), positive_float, None, "the box's RDT rate [Hz]; default its comrdtrate"),
    Opt("seconds", ("--seconds",), positive_float, 3.0, "how long to watch the stream [s]"),
    Opt("every", ("--every",), positive_float, 0.5, "print a line this often [s]"),
    Opt("timeout", ("--timeout",), positive_float, 1.0, "how long to wait for the box's first record [s]"),
    Opt("http_timeout", ("--http-timeout",), positive_float, 2.0, "how long to wait for the calibration XML [s]"),
    Opt("bias", ("--bias",), boolean, False, "send the software-bias command once the stream runs", True),
)


def configure(parser: argparse.ArgumentParser) -> None:
    """The ``check`` action and the box's address."""
    parser.add_argument("action", choices=("check",), help="what to do: check the box")
    parser.add_argument("host", metavar="HOST", help="the Net F/T box's IP address or host name")


def _calibration(o: Options, host: str) -> Any:
    from ..hal.netft_protocol import NetFTCalibration, fetch_calibration

    if not o["no_http"]:
        return fetch_calibration(host, port=o["http_port"], timeout_s=o["http_timeout"])
    for key in ("counts_per_force", "counts_per_torque"):
        if o[key] is None:
            raise o.error(key, "required with --no-http")
    return NetFTCalibration(o["counts_per_force"], o["counts_per_torque"], o["force_unit"], o["torque_unit"])


def _line(sensor: Any, t_start: float, t_prev: float, delivered_prev: int) -> str:
    """One status line: rate and period jitter since ``t_prev``, status, the newest wrench.

    The sensor's clock is the wall clock (``time.monotonic``), so arrival times
    and ``t_prev`` compare directly.
    """
    from ..hal.base import status_names

    now = time.monotonic()
    rate = (sensor.counters().delivered - delivered_prev) / max(now - t_prev, 1e-9)
    arr = sensor.recent_arrivals()
    d = np.diff(arr[arr >= t_prev]) * 1e3
    jitter = f"{np.std(d):6.3f} {np.max(np.abs(d - 1e3 / sensor.rate_hz)):6.3f}" if d.size else f"{'-':>6} {'-':>6}"
    s = sensor.latest()
    status = "-" if s is None else (",".join(status_names(s.status)) or "OK")
    w = "" if s is None else " ".join(f"{x:+9.4f}" for x in s.wrench)
    return f"{now - t_start:7.2f} {rate:9.1f}      {jitter}           {status:<12} {w}"


def run(o: Options, ns: argparse.Namespace) -> int:
    """Run ``sensor check`` with the resolved options."""
    from ..hal import WallClock
    from ..hal.netft import NetFTSensor

    host = str(ns.host)
    cal = _calibration(o, host)
    rate = o["rate_hz"] if o["rate_hz"] is not None else cal.rdt_rate_hz
    if rate is None:
        raise o.error("rate_hz", f"required: no comrdtrate in {cal.source}")
    sensor = NetFTSensor(
        host,
        cal,
        clock=WallClock(),
        name="check",
        rate_hz=rate,
        port=o["rdt_port"],
        start_timeout_s=o["timeout"],
        stall_timeout_s=max(0.25, 20.0 / rate),
    )
    print(
        f"Net F/T {host}:{o['rdt_port']}  calibration {cal.source}  serial {cal.serial or '-'}  "
        f"{cal.counts_per_force:g} counts/{cal.force_unit}  {cal.counts_per_torque:g} counts/{cal.torque_unit}  "
        f"set rate {rate:g} Hz"
    )
    with sensor:
        _watch(sensor, o)
        c = sensor.counters()
    print(
        f"delivered {c.delivered}  lost {c.lost}  out of order {c.out_of_order}  duplicated {c.duplicated}  "
        f"malformed {c.malformed}  status errors {c.status_errors} (last box status 0x{c.last_box_status:08x})  "
        f"saturated {c.saturated}  stalls {c.stalls}"
    )
    return 0


def _watch(sensor: Any, o: dict[str, Any]) -> None:
    """Print a line every ``every`` seconds for ``seconds``; a stall is a SensorFault."""
    print("  t [s] rate [Hz] period std, max dev [ms]  status       Fx Fy Fz [N], Tx Ty Tz [N*m]")
    if o["bias"]:
        sensor.tare()
        print("  software bias sent")
    t_start = t_prev = time.monotonic()
    delivered_prev = sensor.counters().delivered
    end = t_start + o["seconds"]
    while t_prev < end:
        time.sleep(max(0.0, min(o["every"], end - time.monotonic())))
        print(_line(sensor, t_start, t_prev, delivered_prev))
        if sensor.state == "stalled":
            raise SensorFault(
                "check",
                f"the stream from {sensor.host}:{sensor.port} stalled (no record for {sensor.stall_timeout_s:g} s)",
            )
        t_prev, delivered_prev = time.monotonic(), sensor.counters().delivered
