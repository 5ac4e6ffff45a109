"""Typed parameter sets, the paper's parameter tables as defaults, YAML load/save.

All values are SI inside the library (metres, newtons, seconds). YAML files
written for people use millimetres for margins (``margin_mm``) and newtons for
forces (``threshold_N``); they are converted once, here.

The defaults are the published parameter tables of the situational-aware
force control method: gain schedule sigma_high = 1.7, sigma_contact = 0.7,
sigma_low = 0.3, eta = 1.0, C = 0.3 N; structures facial nerve, tegmen,
sigmoid sinus (critical, gamma = 1.5 mm, lambda = 0.8 N), cortical and
trabecular bone (gamma = 0 mm, lambda = 1.3 N); safety margin 0.2 N.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import yaml
from numpy.typing import NDArray

from ._checks import check_positive, finite_float
from ._yaml import read_yaml
from .errors import ConfigError

__all__ = [
    "AdmittanceParams",
    "GainParams",
    "Structure",
    "StructureKind",
    "StructureTable",
    "load_yaml",
    "save_yaml",
]

StructureKind = Literal["critical", "bone"]
_KINDS = ("critical", "bone")


def load_yaml(path: str | Path) -> dict[str, Any]:
    """Read a YAML mapping from ``path`` safely; raise ConfigError naming the file on failure.

    The file is read within bounded time and memory (size limit, no alias
    bombs, UTF-8 text only: see :mod:`forcectl._yaml`); its top level must be
    a mapping (an empty file is an empty mapping).
    """
    data = read_yaml(path)
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError("file", str(path), f"top level must be a mapping, not {type(data).__name__}", str(path))
    return data


def save_yaml(data: Mapping[str, Any], path: str | Path) -> None:
    """Write ``data`` to ``path`` as YAML (keys in insertion order), atomically (see :mod:`forcectl.io.atomic`)."""
    from .io.atomic import write_text_atomic

    if not isinstance(data, Mapping):
        raise ConfigError("data", type(data).__name__, "expected a mapping to write as YAML")
    write_text_atomic(path, yaml.safe_dump(dict(data), sort_keys=False))


def _reject_unknown(section: str, data: Mapping[str, Any], allowed: Iterable[str], source: str | None) -> None:
    if not isinstance(data, Mapping):
        raise ConfigError(section, data, "expected a mapping of parameters", source)
    allowed = set(allowed)
    for key in data:
        if key not in allowed:
            raise ConfigError(
                f"{section}.{key}", data[key], f"unknown parameter; expected one of {sorted(allowed)}", source
            )


@dataclass(frozen=True)
class GainParams:
    """Parameters of the gain schedule sigma(t) (dimensionless gains, force in N, time in s).

    Attributes:
        sigma_high: Gain in free motion, |F_T| < C. Default 1.7.
        sigma_contact: Gain in contact, C <= |F_T| < U. Default 0.7.
        sigma_low: Asymptote of the decay once |F_T| >= U. Default 0.3.
        eta: Decay rate [1/(N*s)] in exp(-eta * (|F_T| - U) * (t - t0)). Default 1.0.
        contact_threshold: C [N], the contact force threshold. Default 0.3.
        hysteresis: Width [N] of a hysteresis band below C and U: a regime entered
            at a threshold is left only when the force falls below threshold -
            hysteresis. Default 0.0 (off: the output is exactly the formula).
        max_sigma_rate: Slew-rate limit on sigma [1/s], or None (off, default).
    """

    sigma_high: float = 1.7
    sigma_contact: float = 0.7
    sigma_low: float = 0.3
    eta: float = 1.0
    contact_threshold: float = 0.3
    hysteresis: float = 0.0
    max_sigma_rate: float | None = None

    def __post_init__(self) -> None:
        self.validate()

    def validate(self, source: str | None = None) -> None:
        """Check sigma_low < sigma_contact < 1 < sigma_high, eta > 0, C > 0; raise ConfigError."""
        for name in ("sigma_high", "sigma_contact", "sigma_low", "eta", "contact_threshold", "hysteresis"):
            finite_float(f"gains.{name}", getattr(self, name), source)
        if not self.sigma_low > 0:
            raise ConfigError("gains.sigma_low", self.sigma_low, "must be > 0", source)
        if not self.sigma_low < self.sigma_contact:
            raise ConfigError(
                "gains.sigma_low", self.sigma_low, f"must be < sigma_contact ({self.sigma_contact})", source
            )
        if not self.sigma_contact < 1.0:
            raise ConfigError("gains.sigma_contact", self.sigma_contact, "must be < 1", source)
        if not self.sigma_high > 1.0:
            raise ConfigError("gains.sigma_high", self.sigma_high, "must be > 1", source)
        check_positive("gains.eta", self.eta, source)
        check_positive("gains.contact_threshold", self.contact_threshold, source)
        check_positive("gains.hysteresis", self.hysteresis, source, allow_zero=True)
        if self.hysteresis >= self.contact_threshold:
            raise ConfigError(
                "gains.hysteresis", self.hysteresis, f"must be < contact_threshold ({self.contact_threshold})", source
            )
        if self.max_sigma_rate is not None:
            check_positive("gains.max_sigma_rate", self.max_sigma_rate, source)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], source: str | None = None) -> GainParams:
        """Build from a mapping (YAML section ``gains``); unknown keys are refused."""
        _reject_unknown("gains", data, (f.name for f in dataclasses.fields(cls)), source)
        try:
            params = cls(**dict(data))
        except ConfigError as exc:
            raise ConfigError(exc.parameter, exc.value, exc.reason, source) from None
        return params

    def to_dict(self) -> dict[str, Any]:
        """Return the parameters as a plain mapping (YAML section ``gains``)."""
        return dataclasses.asdict(self)


#: Default virtual-fixture parameters of a critical structure (see docs/guide/fixtures.md for why).
FIXTURE_ACTIVATION_DEFAULT = 1.5e-3  # [m] from the burr surface: the critical margin gamma
FIXTURE_SAFETY_DEFAULT = 0.3e-3  # [m]: half the bone a plan leaves over a critical structure (0.6 mm)
FIXTURE_GAIN_DEFAULT = 10.0  # [1/s]: 12 mm/s approach allowed at activation, 3 mm/s at 0.6 mm
FIXTURE_FEED_GAIN_DEFAULT = 5e-3  # [m/(s*N)]: feed into the tissue allowed per newton below the safety limit
FIXTURE_FEED_DISTANCE_DEFAULT = 1.9e-3  # [m]: the margin + 0.4 mm, so the force is bounded before it becomes operating

# YAML key (people's units) -> (Structure field, factor to SI)
_FIXTURE_KEYS = {
    "fixture_activation_mm": ("fixture_activation_distance", 1e-3),
    "fixture_safety_mm": ("fixture_safety_distance", 1e-3),
    "fixture_gain_per_s": ("fixture_gain", 1.0),
    "fixture_feed_gain_mm_s_per_N": ("fixture_feed_gain", 1e-3),
    "fixture_feed_mm": ("fixture_feed_distance", 1e-3),
}


@dataclass(frozen=True)
class Structure:
    """One anatomical structure of the control table.

    Attributes:
        name: Identifier, e.g. "facial_nerve".
        kind: "critical" (never drilled; nerve, sinus, dura) or "bone" (drilled).
        margin: gamma_n [m]; the structure can be the operating structure when the
            drill tip is within this distance of it.
        force_threshold: lambda_n [N]; the force U above which the gain decays.
        fixture: Whether the structure has a virtual fixture (a forbidden region,
            :mod:`forcectl.admittance.fixtures`); None (default) means on for
            critical structures, off for bone (a fixture on bone is refused: bone is drilled).
        fixture_activation_distance: d_act,n [m]: the fixture's row is in the QP while
            the burr surface is closer than this. Default 1.5 mm.
        fixture_safety_distance: d_safe,n [m]: the approach velocity towards the
            structure is bounded by k_n (d_n - d_safe,n), zero at this distance;
            0 <= d_safe < d_act. Default 0.3 mm.
        fixture_gain: k_n [1/s], > 0. Default 10 /s.
        fixture_feed_gain: g_n [m/(s*N)], >= 0: in contact within
            ``fixture_feed_distance`` of the structure, the feed along the
            tool-tissue force is bounded by g_n (L_n - |F_T|), L_n its safety
            limit (the fixture's feed row; 0 turns that row off, the distance row
            stays). Default 5 mm/s per N.
        fixture_feed_distance: The feed row is in the QP while the burr surface is
            closer than this to the structure and in contact [m], > 0. Default
            1.9 mm: the margin plus 0.4 mm, so that a burr entering the margin from
            the bone work does so below the structure's limit.
    """

    name: str
    kind: StructureKind
    margin: float
    force_threshold: float
    fixture: bool | None = None
    fixture_activation_distance: float = FIXTURE_ACTIVATION_DEFAULT
    fixture_safety_distance: float = FIXTURE_SAFETY_DEFAULT
    fixture_gain: float = FIXTURE_GAIN_DEFAULT
    fixture_feed_gain: float = FIXTURE_FEED_GAIN_DEFAULT
    fixture_feed_distance: float = FIXTURE_FEED_DISTANCE_DEFAULT

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ConfigError("structure.name", self.name, "must be a non-empty string")
        where = f"structures[{self.name}]"
        if self.kind not in _KINDS:
            raise ConfigError(f"{where}.kind", self.kind, f"must be one of {_KINDS}")
        object.__setattr__(self, "margin", check_positive(f"{where}.margin", self.margin, allow_zero=True))
        object.__setattr__(self, "force_threshold", check_positive(f"{where}.force_threshold", self.force_threshold))
        self._check_fixture(where)

    def _check_fixture(self, where: str) -> None:
        """Fixture parameters: finite, d_safe >= 0, d_act > d_safe, k > 0, g >= 0; no fixture on bone."""
        on = self.fixture
        if on is None:
            on = self.kind == "critical"
        elif not isinstance(on, (bool, np.bool_)):
            raise ConfigError(f"{where}.fixture", on, "expected true or false")
        if on and self.kind != "critical":
            raise ConfigError(f"{where}.fixture", on, "a virtual fixture is for critical structures (bone is drilled)")
        object.__setattr__(self, "fixture", bool(on))
        d_act = check_positive(f"{where}.fixture_activation_distance", self.fixture_activation_distance)
        d_safe = check_positive(f"{where}.fixture_safety_distance", self.fixture_safety_distance, allow_zero=True)
        gain = check_positive(f"{where}.fixture_gain", self.fixture_gain)
        feed = check_positive(f"{where}.fixture_feed_gain", self.fixture_feed_gain, allow_zero=True)
        feed_d = check_positive(f"{where}.fixture_feed_distance", self.fixture_feed_distance)
        if not d_safe < d_act:
            raise ConfigError(
                f"{where}.fixture_safety_distance",
                d_safe,
                f"must be < fixture_activation_distance ({d_act}): the safety distance lies inside the activation band",
            )
        object.__setattr__(self, "fixture_activation_distance", d_act)
        object.__setattr__(self, "fixture_safety_distance", d_safe)
        object.__setattr__(self, "fixture_gain", gain)
        object.__setattr__(self, "fixture_feed_gain", feed)
        object.__setattr__(self, "fixture_feed_distance", feed_d)

    @property
    def is_critical(self) -> bool:
        """True for structures that must not be drilled."""
        return self.kind == "critical"


def _fixture_kwargs(entry: Mapping[str, Any], i: int, source: str | None) -> dict[str, Any]:
    """The fixture fields of one YAML structure entry, converted to SI (absent keys: the defaults)."""
    out: dict[str, Any] = {}
    if "fixture" in entry:
        out["fixture"] = entry["fixture"]
    for key, (attr, factor) in _FIXTURE_KEYS.items():
        if key in entry:
            out[attr] = finite_float(f"structures[{i}].{key}", entry[key], source) * factor
    return out


def _yaml_error(exc: ConfigError, source: str | None) -> ConfigError:
    """A Structure's error renamed to the YAML key and unit (fixture_safety_distance -> fixture_safety_mm)."""
    parameter, value = exc.parameter, exc.value
    for key, (attr, factor) in {**_FIXTURE_KEYS, "threshold_N": ("force_threshold", 1.0)}.items():
        if parameter.endswith("." + attr):
            parameter = parameter[: -len(attr)] + key
            if isinstance(value, float):
                value = round(value / factor, 12)
    return ConfigError(parameter, value, exc.reason, source)


_DEFAULT_STRUCTURES = (
    Structure("facial_nerve", "critical", 1.5e-3, 0.8),
    Structure("tegmen", "critical", 1.5e-3, 0.8),
    Structure("sigmoid_sinus", "critical", 1.5e-3, 0.8),
    Structure("cortical_bone", "bone", 0.0, 1.3),
    Structure("trabecular_bone", "bone", 0.0, 1.3),
)


@dataclass(frozen=True)
class StructureTable:
    """The ordered table of structures the controller knows, with the metric safety margin.

    The order of the table is the order of every per-structure array in the
    library (distances, thresholds, metrics).

    Attributes:
        structures: The structures, in table order; names are unique.
        safety_margin: Added to lambda_n to give the safety limit used by the
            metrics [N]. Default 0.2.
    """

    structures: tuple[Structure, ...]
    safety_margin: float = 0.2
    _index: dict[str, int] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        structures = tuple(self.structures)
        object.__setattr__(self, "structures", structures)
        if not structures:
            raise ConfigError("structures", [], "the table needs at least one structure")
        index: dict[str, int] = {}
        for i, s in enumerate(structures):
            if not isinstance(s, Structure):
                raise ConfigError(f"structures[{i}]", s, "expected a Structure")
            if s.name in index:
                raise ConfigError(f"structures[{i}].name", s.name, "duplicate structure name")
            index[s.name] = i
        object.__setattr__(self, "_index", index)
        object.__setattr__(self, "safety_margin", check_positive("safety_margin", self.safety_margin, allow_zero=True))

    # -- construction -------------------------------------------------
    @classmethod
    def default(cls) -> StructureTable:
        """The paper's five structures (SI units) with a 0.2 N safety margin."""
        return cls(_DEFAULT_STRUCTURES)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], source: str | None = None) -> StructureTable:
        """Build from a mapping with ``structures`` and ``safety_margin_N``.

        Each structure: ``name``, ``kind``, ``margin_mm``, ``threshold_N`` and optionally
        ``fixture`` (true/false), ``fixture_activation_mm``, ``fixture_safety_mm``,
        ``fixture_gain_per_s``, ``fixture_feed_gain_mm_s_per_N``, ``fixture_feed_mm``
        (defaults: :class:`Structure`).
        """
        _reject_unknown("structure_table", data, ("structures", "safety_margin_N"), source)
        raw = data.get("structures")
        if not isinstance(raw, list) or not raw:
            raise ConfigError("structures", raw, "expected a non-empty list of structures", source)
        items = []
        for i, entry in enumerate(raw):
            if not isinstance(entry, Mapping):
                raise ConfigError(f"structures[{i}]", entry, "expected a mapping", source)
            _reject_unknown(
                f"structures[{i}]",
                entry,
                ("name", "kind", "margin_mm", "threshold_N", "fixture", *_FIXTURE_KEYS),
                source,
            )
            for key in ("name", "kind", "margin_mm", "threshold_N"):
                if key not in entry:
                    raise ConfigError(f"structures[{i}].{key}", None, "missing", source)
            margin_mm = finite_float(f"structures[{i}].margin_mm", entry["margin_mm"], source)
            fixture = _fixture_kwargs(entry, i, source)
            try:
                items.append(
                    Structure(str(entry["name"]), entry["kind"], margin_mm * 1e-3, entry["threshold_N"], **fixture)
                )
            except ConfigError as exc:
                raise _yaml_error(exc, source) from None
        try:
            return cls(tuple(items), data.get("safety_margin_N", 0.2))
        except ConfigError as exc:
            raise ConfigError(exc.parameter, exc.value, exc.reason, source) from None

    @classmethod
    def from_yaml(cls, path: str | Path) -> StructureTable:
        """Load a structure table written by :meth:`to_yaml` (margins in mm, forces in N)."""
        data = load_yaml(path)
        if "structure_table" in data:
            data = data["structure_table"]
            if not isinstance(data, Mapping):
                raise ConfigError(
                    "structure_table", data, "expected a mapping (structures, safety_margin_N)", str(path)
                )
        return cls.from_dict(data, str(path))

    def to_dict(self) -> dict[str, Any]:
        """Return the table as a mapping in people's units (mm, N)."""
        return {
            "safety_margin_N": self.safety_margin,
            "structures": [
                {
                    "name": s.name,
                    "kind": s.kind,
                    "margin_mm": round(s.margin * 1e3, 9),
                    "threshold_N": s.force_threshold,
                    "fixture": s.fixture,
                    "fixture_activation_mm": round(s.fixture_activation_distance * 1e3, 9),
                    "fixture_safety_mm": round(s.fixture_safety_distance * 1e3, 9),
                    "fixture_gain_per_s": s.fixture_gain,
                    "fixture_feed_gain_mm_s_per_N": round(s.fixture_feed_gain * 1e3, 9),
                    "fixture_feed_mm": round(s.fixture_feed_distance * 1e3, 9),
                }
                for s in self.structures
            ],
        }

    def to_yaml(self, path: str | Path) -> None:
        """Write the table as YAML (margins in mm, forces in N)."""
        save_yaml(self.to_dict(), path)

    def with_thresholds(self, thresholds: Mapping[str, float]) -> StructureTable:
        """Return a copy with lambda_n replaced for the named structures [N]."""
        for name in thresholds:
            self.index(name)
        return StructureTable(
            tuple(
                dataclasses.replace(s, force_threshold=float(thresholds.get(s.name, s.force_threshold)))
                for s in self.structures
            ),
            self.safety_margin,
        )

    # -- access --------------------------------------------------------
    def __len__(self) -> int:
        return len(self.structures)

    def __iter__(self) -> Iterator[Structure]:
        return iter(self.structures)

    def __getitem__(self, key: int | str) -> Structure:
        if isinstance(key, str):
            return self.structures[self.index(key)]
        return self.structures[key]

    def __contains__(self, name: object) -> bool:
        return name in self._index

    def index(self, name: str) -> int:
        """Table position of ``name``; ConfigError listing the valid names when unknown."""
        try:
            return self._index[name]
        except KeyError:
            raise ConfigError("structure", name, f"unknown structure; the table has {list(self._index)}") from None

    @property
    def names(self) -> tuple[str, ...]:
        """Structure names in table order."""
        return tuple(s.name for s in self.structures)

    @property
    def margins(self) -> NDArray[np.float64]:
        """gamma_n [m] in table order (a new array)."""
        return np.array([s.margin for s in self.structures])

    @property
    def thresholds(self) -> NDArray[np.float64]:
        """lambda_n [N] in table order (a new array)."""
        return np.array([s.force_threshold for s in self.structures])

    @property
    def safety_limits(self) -> NDArray[np.float64]:
        """lambda_n + safety_margin [N] in table order (a new array)."""
        return self.thresholds + self.safety_margin

    @property
    def fixture_mask(self) -> NDArray[np.bool_]:
        """True for structures with a virtual fixture, in table order."""
        return np.array([bool(s.fixture) for s in self.structures])

    @property
    def critical_mask(self) -> NDArray[np.bool_]:
        """True for critical structures, in table order."""
        return np.array([s.is_critical for s in self.structures])

    def safety_limit(self, name: str) -> float:
        """lambda_n + safety_margin [N] of one structure."""
        return self[name].force_threshold + self.safety_margin


@dataclass(frozen=True)
class AdmittanceParams:
    """Admittance law parameters: dq = argmin |W (J dq - sigma G F_H)|^2 + damping |dq|^2.

    Attributes:
        translational_gain: Diagonal of G for forces [m/(s*N)]. Default 0.005
            (a 2 N hand force moves the tip at 10 mm/s with sigma = 1).
        rotational_gain: Diagonal of G for torques [rad/(s*N*m)]. Default 0.1.
        weights: Diagonal of W (6 values, dimensionless; translation first), or
            None for identity.
        damping: Tikhonov damping on dq [dimensionless]; small, keeps the QP
            strictly convex near singularities. Default 1e-6.
    """

    translational_gain: float = 0.005
    rotational_gain: float = 0.1
    weights: tuple[float, ...] | None = None
    damping: float = 1e-6

    def __post_init__(self) -> None:
        check_positive("admittance.translational_gain", self.translational_gain, allow_zero=True)
        check_positive("admittance.rotational_gain", self.rotational_gain, allow_zero=True)
        check_positive("admittance.damping", self.damping, allow_zero=True)
        if self.weights is not None:
            w = tuple(float(x) for x in self.weights)
            if len(w) != 6 or any(not math.isfinite(x) or x < 0 for x in w):
                raise ConfigError("admittance.weights", self.weights, "expected 6 finite values >= 0")
            object.__setattr__(self, "weights", w)

    @property
    def gain_matrix_diagonal(self) -> NDArray[np.float64]:
        """Diagonal of G (6,), translation [m/(s*N)] then rotation [rad/(s*N*m)]."""
        return np.array([self.translational_gain] * 3 + [self.rotational_gain] * 3)

    @property
    def weight_diagonal(self) -> NDArray[np.float64]:
        """Diagonal of W (6,)."""
        return np.ones(6) if self.weights is None else np.array(self.weights)
