"""The ``forcectl run`` configuration: one YAML file naming the robot, the two sensors, the anatomy and the run.

::

    robot: {kind: simulated, surgeon: novice}    # or kind: netft-less 'mylab.robot:robot_from_config'
    sensors:
      wrist: {kind: simulated}                   # or {kind: netft, host: 192.168.1.1, ...}
      drill: {kind: simulated}
    anatomy: phantom                             # or a .seg.nrrd / label map (+ anatomy_mapping) / PNG folder
    anatomy_mapping: null                        # YAML of label -> structure, for label maps
    registration: from_robot                     # or a 4 x 4 T_patient_from_base matrix [m]
    tables: {structures: null}                   # a structure table YAML (thresholds, margins)
    recording: run.mcap                          # or null
    control:                                     # (not "run:": that is the command's own section)
      rate_hz: 500
      engage: deadman                            # api | key | deadman
      duration_s: null                           # null: until Ctrl-C / SIGTERM
      tare_s: 0.1
      startup_timeout_s: 2.0
      priority: fifo                             # fifo | nice | none
      cpu: null                                  # pin the control thread to this CPU
      assist: true
      recovery: true
      pacing: sleep                              # sleep | spin | guard (see forcectl.lab.pacing)
      spin_s: 0.0003                             # pacing sleep / guard: spin this long before each deadline

Every error is a :class:`~forcectl.errors.ConfigError` naming the field and the file.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..config import load_yaml
from ..errors import ConfigError

__all__ = ["BackendConfig", "LabConfig", "RunOptions", "load_lab_config"]

_TOP = {
    "robot",
    "sensors",
    "anatomy",
    "anatomy_seed",
    "anatomy_mapping",
    "registration",
    "tables",
    "recording",
    "control",
}
_ENGAGE = ("api", "key", "deadman")
_PRIORITY = ("fifo", "nice", "none")
_PACING = ("sleep", "spin", "guard")


@dataclass(frozen=True)
class BackendConfig:
    """One backend's section: its ``kind`` and every option (``where`` is the YAML path)."""

    kind: str
    options: Mapping[str, Any]
    where: str


@dataclass(frozen=True)
class RunOptions:
    """The ``control:`` section (see the module docstring for the meaning and defaults)."""

    rate_hz: float = 500.0
    engage: str = "deadman"
    duration_s: float | None = None
    tare_s: float = 0.1
    startup_timeout_s: float = 2.0
    priority: str = "fifo"
    cpu: int | None = None
    assist: bool = True
    recovery: bool = True
    pacing: str = "sleep"
    spin_s: float = 0.3e-3


@dataclass(frozen=True)
class LabConfig:
    """A validated ``forcectl run`` configuration."""

    robot: BackendConfig
    wrist: BackendConfig
    drill: BackendConfig
    anatomy: str = "phantom"
    anatomy_seed: int = 0
    anatomy_mapping: str | None = None
    registration: NDArray[np.float64] | None = None  # None: from the robot backend
    structures: str | None = None
    recording: str | None = None
    run: RunOptions = field(default_factory=RunOptions)
    source: str = "<dict>"


def _backend(data: Any, where: str, src: str) -> BackendConfig:
    if isinstance(data, str):
        data = {"kind": data}
    if not isinstance(data, Mapping):
        raise ConfigError(where, data, "expected a mapping with a 'kind'", src)
    if "kind" not in data:
        raise ConfigError(f"{where}.kind", None, "missing: name the backend", src)
    return BackendConfig(str(data["kind"]), dict(data), where)


def _positive(section: Mapping[str, Any], key: str, default: float, src: str, *, allow_none: bool = False) -> Any:
    v = section.get(key, default)
    if v is None and allow_none:
        return None
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
        raise ConfigError(f"control.{key}", v, "expected a finite number > 0", src)
    return float(v)


def _choice(section: Mapping[str, Any], key: str, default: str, choices: tuple[str, ...], src: str) -> str:
    v = section.get(key, default)
    if v not in choices:
        raise ConfigError(f"control.{key}", v, f"expected one of {list(choices)}", src)
    return str(v)


def _flag(section: Mapping[str, Any], key: str, default: bool, src: str) -> bool:
    v = section.get(key, default)
    if not isinstance(v, bool):
        raise ConfigError(f"control.{key}", v, "expected true or false", src)
    return v


def _run_options(data: Any, src: str) -> RunOptions:
    if data is None:
        data = {}
    if not isinstance(data, Mapping):
        raise ConfigError("control", data, "expected a mapping", src)
    known = set(RunOptions.__dataclass_fields__)
    extra = sorted(set(data) - known)
    if extra:
        raise ConfigError(f"control.{extra[0]}", data[extra[0]], f"unknown option; expected {sorted(known)}", src)
    cpu = data.get("cpu")
    if cpu is not None and (isinstance(cpu, bool) or not isinstance(cpu, int) or cpu < 0):
        raise ConfigError("control.cpu", cpu, "expected a CPU index >= 0 or null", src)
    priority = _choice(data, "priority", "fifo", _PRIORITY, src)
    pacing = _choice(data, "pacing", "sleep", _PACING, src)
    if pacing == "spin" and priority == "fifo":
        raise ConfigError(
            "control.pacing",
            pacing,
            "a whole-period spin at SCHED_FIFO meets the kernel's real-time throttling (the thread is stopped "
            "for about 50 ms every second); use priority: nice or none with spin, or pacing: guard",
            src,
        )
    return RunOptions(
        rate_hz=_positive(data, "rate_hz", 500.0, src),
        engage=_choice(data, "engage", "deadman", _ENGAGE, src),
        duration_s=_positive(data, "duration_s", None, src, allow_none=True),  # type: ignore[arg-type]
        tare_s=_positive(data, "tare_s", 0.1, src),
        startup_timeout_s=_positive(data, "startup_timeout_s", 2.0, src),
        priority=priority,
        cpu=cpu,
        assist=_flag(data, "assist", True, src),
        recovery=_flag(data, "recovery", True, src),
        pacing=pacing,
        spin_s=_positive(data, "spin_s", 0.3e-3, src),
    )


def _registration(value: Any, src: str) -> NDArray[np.float64] | None:
    if value in (None, "from_robot"):
        return None
    try:
        T = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ConfigError("registration", value, "expected 'from_robot' or a 4 x 4 matrix", src) from None
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise ConfigError("registration", value, "expected 'from_robot' or a finite 4 x 4 matrix", src)
    R = T[:3, :3]
    if not np.allclose(R.T @ R, np.eye(3), atol=1e-6) or not np.allclose(T[3], [0, 0, 0, 1]):
        raise ConfigError("registration", value, "not a rigid transform (rotation not orthonormal)", src)
    return T


def parse_lab_config(data: Mapping[str, Any], source: str = "<dict>", base: Path | None = None) -> LabConfig:
    """Validate a configuration mapping (paths relative to ``base``, the YAML's folder).

    Raises:
        ConfigError: naming the field and value.
    """
    if not isinstance(data, Mapping):
        raise ConfigError("file", source, "expected a YAML mapping", source)
    extra = sorted(set(data) - _TOP)
    if extra:
        raise ConfigError(extra[0], data[extra[0]], f"unknown section; expected {sorted(_TOP)}", source)
    if "robot" not in data:
        raise ConfigError("robot", None, "missing: name the robot backend", source)
    sensors = data.get("sensors")
    if not isinstance(sensors, Mapping) or "wrist" not in sensors or "drill" not in sensors:
        raise ConfigError("sensors", sensors, "expected a mapping with 'wrist' and 'drill' backends", source)

    def path(key: str, value: Any) -> str | None:
        if value is None:
            return None
        p = Path(str(value))
        return str(p if p.is_absolute() or base is None else base / p)

    anatomy = data.get("anatomy", "phantom")
    if not isinstance(anatomy, str) or not anatomy:
        raise ConfigError("anatomy", anatomy, "expected 'phantom' or a path", source)
    if anatomy != "phantom":
        anatomy = path("anatomy", anatomy) or anatomy
        if not Path(anatomy).exists():
            raise ConfigError("anatomy", anatomy, "no such file or folder", source)
    tables = data.get("tables") or {}
    if not isinstance(tables, Mapping) or set(tables) - {"structures"}:
        raise ConfigError("tables", tables, "expected a mapping with 'structures' (a structure table YAML)", source)
    structures = path("tables.structures", tables.get("structures"))
    if structures is not None and not Path(structures).is_file():
        raise ConfigError("tables.structures", structures, "no such file", source)
    seed = data.get("anatomy_seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int):
        raise ConfigError("anatomy_seed", seed, "expected an integer", source)
    return LabConfig(
        robot=_backend(data["robot"], "robot", source),
        wrist=_backend(sensors["wrist"], "sensors.wrist", source),
        drill=_backend(sensors["drill"], "sensors.drill", source),
        anatomy=anatomy,
        anatomy_seed=seed,
        anatomy_mapping=path("anatomy_mapping", data.get("anatomy_mapping")),
        registration=_registration(data.get("registration"), source),
        structures=structures,
        recording=None if data.get("recording") is None else str(data["recording"]),  # an output: from the cwd
        run=_run_options(data.get("control"), source),
        source=source,
    )


def load_lab_config(path: str | Path) -> LabConfig:
    """Read and validate a ``forcectl run`` YAML file.

    Input paths (anatomy, mapping, tables) are relative to the file, the recording to the working folder.
    """
    p = Path(path)
    return parse_lab_config(load_yaml(p), str(p), p.parent)
