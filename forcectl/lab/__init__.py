"""Run the controller on a lab set-up (real or simulated) on the wall clock: ``forcectl run --config lab.yaml``.

From Python::

    from forcectl.lab import load_lab_config, run_lab
    result = run_lab(load_lab_config("examples/lab-sim.yaml"))

The concepts: :func:`run_lab` (start, tare, run, stop; a :class:`LabResult`),
the :class:`Lab` it drives, its :class:`LabConfig` (from YAML:
:func:`load_lab_config`, from a mapping: :func:`parse_lab_config`) and the
:class:`RobotBackend` a robot factory of your own returns.

Helpers stay importable from their modules: the configuration's sections
(``BackendConfig``, ``RunOptions``) in :mod:`forcectl.lab.config`, the built-in
backends (``ROBOT_BACKENDS``, ``SENSOR_BACKENDS``) and ``resolve_factory`` in
:mod:`forcectl.lab.registry`; the sequence is :mod:`forcectl.lab.runner`, the
simulated REMS, hand and sensors :mod:`forcectl.lab.simulated`.
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

from .config import LabConfig, load_lab_config, parse_lab_config
from .registry import RobotBackend
from .runner import Lab, LabResult
from .runner import Stopped as _Stopped  # raised by a stop during start-up; run_lab handles it

__all__ = [
    "Lab",
    "LabConfig",
    "LabResult",
    "RobotBackend",
    "load_lab_config",
    "parse_lab_config",
    "run_lab",
]


def run_lab(
    config: LabConfig | str | Path,
    *,
    engage: bool = False,
    handle_signals: bool = True,
    on_ready: Callable[[Lab], None] | None = None,
    on_tick: Callable[[Any], None] | None = None,
) -> LabResult:
    """Start, tare, run and stop a lab set-up; SIGINT / SIGTERM stop it safely.

    Args:
        config: A LabConfig or the path of its YAML.
        engage: Engage as soon as the tare is done (the API's operator action).
        handle_signals: Install SIGINT / SIGTERM handlers that stop the run
            (main thread only; the previous handlers are restored).
        on_ready: Called with the Lab after the tare, before the first tick
            (e.g. to keep it and call ``engage()`` / ``request_stop()`` from another thread).
        on_tick: Called with every LoopTick on the control thread (keep it short).

    Raises:
        ForceCtlError: the start-up failed (the robot was never engaged).
    """
    cfg = config if isinstance(config, LabConfig) else load_lab_config(config)
    lab = Lab(cfg)
    previous: dict[signal.Signals, Any] = {}
    if handle_signals and threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            previous[sig] = signal.signal(sig, lambda *_: lab.request_stop("signal"))
    try:
        try:
            lab.start()
        except _Stopped:
            lab.shutdown()
            return LabResult(0, 0.0, 0, 0, "", cfg.recording, "signal")
        if on_ready is not None:
            on_ready(lab)
        if engage:
            lab.engage()
        return lab.run(on_tick=on_tick)
    finally:
        lab.shutdown()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
