"""What defines a study's sessions: the conditions, the default profiles, one session's spec, the sensitivity variants.

Conditions: ``"without"`` (plain admittance, sigma = 1), ``"with"`` (situational-aware
assistance) and ``"with+fixtures"`` (assistance plus the virtual fixtures of
:mod:`forcectl.admittance.fixtures`). The first two run with the fixtures off, as
in the paper; a study runs ``CONDITIONS`` unless asked for others.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal

from ..errors import ConfigError

__all__ = [
    "ALL_CONDITIONS",
    "CONDITIONS",
    "DEFAULT_PROFILES",
    "NOMINAL_VARIANT",
    "SENSITIVITY_PARAMETERS",
    "Condition",
    "SessionSpec",
    "check_conditions",
    "specs_for",
]

Condition = Literal["without", "with", "with+fixtures"]
"""A study condition: without assistance, with it, with it and the virtual fixtures."""
CONDITIONS: tuple[Condition, ...] = ("without", "with")
"""The paper's two conditions, the default of a study."""
ALL_CONDITIONS: tuple[Condition, ...] = ("without", "with", "with+fixtures")
"""Every condition a study can run, in the canonical order of its tables."""
_SETTINGS: dict[str, tuple[bool, bool]] = {  # condition -> (assist, fixtures)
    "without": (False, False),
    "with": (True, False),
    "with+fixtures": (True, True),
}


def check_conditions(conditions: Sequence[str]) -> tuple[Condition, ...]:
    """Known, distinct conditions including "without" and "with", in the canonical order.

    Raises:
        ConfigError: naming ``conditions`` and the offending value.
    """
    given = [str(c) for c in conditions]
    for c in given:
        if c not in _SETTINGS:
            raise ConfigError("conditions", c, f"unknown condition; expected some of {list(ALL_CONDITIONS)}")
    if len(set(given)) != len(given):
        raise ConfigError("conditions", given, "a condition is listed twice")
    if "without" not in given or "with" not in given:
        raise ConfigError("conditions", given, "the paper's table needs both 'without' and 'with'")
    return tuple(c for c in ALL_CONDITIONS if c in given)


DEFAULT_PROFILES: tuple[str, ...] = ("novice", "attending", "erratic")
"""The simulated surgeon profiles of a default study."""
NOMINAL_VARIANT = "nominal"
"""The parameter variant of the published parameters (the sensitivity variants scale them).

Both conditions, without and with assistance, run in every variant; "nominal" is not the unassisted one.
"""

SENSITIVITY_PARAMETERS: dict[str, str] = {
    "force_bound": "force_bound_scale",
    "hardness": "hardness_scale",
}
"""Sensitivity variant name -> keyword of the session function that scales it."""


@dataclass(frozen=True)
class SessionSpec:
    """Everything that defines one simulated session.

    Attributes:
        profile: Surgeon profile name ("novice", "attending", "erratic", ...).
        assist: True for situational-aware assistance, False for plain admittance.
        seed: Seed of the session (surgeon noise, physics); shared by a pair.
        duration: Simulated duration [s].
        options: Extra keyword arguments for the session function, as sorted
            (name, value) pairs (e.g. a sensitivity scale).
        variant: Label of the parameter variant: :data:`NOMINAL_VARIANT` ("nominal",
            the published parameters) or e.g. "force_bound x0.7".
        fixtures: True runs the virtual fixtures (only with assistance: "with+fixtures").
    """

    profile: str
    assist: bool
    seed: int
    duration: float
    options: tuple[tuple[str, Any], ...] = ()
    variant: str = NOMINAL_VARIANT
    fixtures: bool = False

    def __post_init__(self) -> None:
        if self.fixtures and not self.assist:
            raise ConfigError("fixtures", True, "the fixture condition is 'with+fixtures' (assistance on)")

    @property
    def condition(self) -> Condition:
        """The condition name: "without", "with" or "with+fixtures"."""
        if self.fixtures:
            return "with+fixtures"
        return "with" if self.assist else "without"

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form (stored in each recording's metadata as ``study_spec``)."""
        return json.loads(
            json.dumps(
                {
                    "profile": self.profile,
                    "assist": self.assist,
                    "seed": self.seed,
                    "duration": self.duration,
                    "options": [[k, v] for k, v in self.options],
                    "variant": self.variant,
                    # only when on, so that recordings of the paper's two conditions stay reusable
                    **({"fixtures": True} if self.fixtures else {}),
                }
            )
        )

    @property
    def key(self) -> str:
        """A file-name-safe identifier, e.g. ``novice-with-s003``."""
        v = "" if self.variant == NOMINAL_VARIANT else "-" + "".join(c if c.isalnum() else "_" for c in self.variant)
        return f"{self.profile}-{self.condition}-s{self.seed:03d}{v}"


def specs_for(
    profiles: tuple[str, ...] | list[str],
    seeds: tuple[int, ...] | list[int],
    duration: float,
    options: tuple[tuple[str, Any], ...],
    variant: str,
    conditions: Sequence[Condition] = CONDITIONS,
) -> list[SessionSpec]:
    """Every session of one variant, in spec order: profile, then seed, then condition (canonical order).

    Args:
        profiles: Surgeon profile names.
        seeds: The seeds (shared by both conditions of a pair).
        duration: Simulated duration per session [s].
        options: Session-function keyword arguments as sorted (name, value) pairs.
        variant: Label of the parameter variant.
        conditions: The conditions (checked by :func:`check_conditions`).
    """
    conds = check_conditions(conditions)
    return [
        SessionSpec(p, _SETTINGS[c][0], int(s), duration, options, variant, _SETTINGS[c][1])
        for p in profiles
        for s in seeds
        for c in conds
    ]
