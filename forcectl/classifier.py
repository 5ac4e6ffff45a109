"""Operating structure from the signed distances to each structure and the force.

A structure is a *candidate* when its signed distance d_n is within its
margin gamma_n (d_n <= gamma_n). With contact (|F_T| > C) the operating
structure is chosen among the candidates, and its force threshold lambda_n
becomes U for the gain schedule. Two rules are available:

``"critical_first"`` (the default)
    The closest critical candidate; only when no critical structure is within
    its margin, the closest bone candidate. While the burr cuts the bone that
    covers the facial nerve, the bone is always the closest structure (its
    distance is <= 0 whenever the burr touches it), so under the literal rule
    below the nerve could become the operating structure only once the burr
    touches it, too late for its 1.5 mm margin to protect anything, and the
    per-structure metrics of the critical structures would be empty. The
    published results (a large share of drilling time with the facial nerve,
    tegmen and sigmoid sinus as operating structure) need this reading.
``"closest"``
    The literal text of the method: the closest structure, if it is within its
    margin.

Tie-breaking (deterministic): among structures at the same smallest distance,
the one with the smaller force threshold wins (the more conservative choice),
then the one earlier in the table.

Fallback: when |F_T| > C but no structure is within its margin (for example a
registration error places the tip outside every margin), there is no operating
structure, and U is the smallest lambda of the table; the result says
``fallback=True``. Without contact U is the same conservative value, so the
gain schedule always receives a valid threshold.
"""

from __future__ import annotations

import math
from typing import Literal, NamedTuple

import numpy as np
from numpy.typing import ArrayLike

from ._checks import as_finite_vector, check_positive
from .config import StructureTable
from .errors import ConfigError, InputError

__all__ = ["ClassifierResult", "ClassifierRule", "StructureClassifier"]

ClassifierRule = Literal["critical_first", "closest"]
_RULES = ("critical_first", "closest")


class ClassifierResult(NamedTuple):
    """Outcome of one classification.

    Attributes:
        operating_index: Table index of the operating structure, or None.
        name: Name of the operating structure, or None.
        U: Force threshold to use [N] (lambda of the operating structure, else
            the table's smallest lambda).
        safety_limit: U + the table's safety margin [N].
        closest_index: Table index of the closest structure (always defined).
        closest_name: Name of the closest structure.
        closest_distance: Its signed distance [m].
        in_contact: |F_T| > C.
        fallback: True when in contact but no structure is within its margin.
    """

    operating_index: int | None
    name: str | None
    U: float
    safety_limit: float
    closest_index: int
    closest_name: str
    closest_distance: float
    in_contact: bool
    fallback: bool


class StructureClassifier:
    """Decide the operating structure from distances and |F_T|.

    Args:
        table: The structure table (the paper's when omitted).
        contact_threshold: C [N]. Must be below every lambda_n of the table.
        rule: "critical_first" (default) or "closest"; see the module docstring.
    """

    def __init__(
        self,
        table: StructureTable | None = None,
        contact_threshold: float = 0.3,
        rule: ClassifierRule = "critical_first",
    ):
        self.table = table if table is not None else StructureTable.default()
        self.contact_threshold = check_positive("contact_threshold", contact_threshold)
        if rule not in _RULES:
            raise ConfigError("classifier.rule", rule, f"expected one of {_RULES}")
        self.rule: ClassifierRule = rule
        thresholds = self.table.thresholds
        lowest = int(np.argmin(thresholds))
        if self.contact_threshold >= thresholds[lowest]:
            raise ConfigError(
                "contact_threshold",
                self.contact_threshold,
                f"must be below every structure threshold; {self.table.names[lowest]} has {thresholds[lowest]} N",
            )
        self._margins: list[float] = self.table.margins.tolist()
        self._thresholds: list[float] = thresholds.tolist()
        self._names = self.table.names
        self._shape = (len(self._names),)
        self._fallback_U = float(thresholds[lowest])
        self._safety_margin = float(self.table.safety_margin)
        # order used to break ties: smaller threshold first, then table order
        self._tie_rank: list[int] = np.lexsort((np.arange(len(thresholds)), thresholds)).argsort().tolist()
        self._critical: list[bool] = self.table.critical_mask.tolist()
        self._critical_first = rule == "critical_first" and any(self._critical)

    def _best_candidate(self, dl: list[float], critical: bool) -> int:
        """Index of the closest structure of the given kind within its margin, or -1 (tie-break rank)."""
        best = -1
        margins, rank, crit = self._margins, self._tie_rank, self._critical
        for i, v in enumerate(dl):
            if crit[i] == critical and v <= margins[i]:
                if best < 0 or v < dl[best] or (v == dl[best] and rank[i] < rank[best]):
                    best = i
        return best

    def classify(self, distances: ArrayLike, force_norm: float) -> ClassifierResult:
        """Classify one tick.

        Args:
            distances: Signed distances d_n [m] in table order (negative inside).
            force_norm: |F_T| [N], finite and >= 0.
        """
        if isinstance(distances, np.ndarray) and distances.dtype == np.float64 and distances.shape == self._shape:
            dl = distances.tolist()  # the hot path: a plain list is faster than numpy for a handful of values
        else:
            dl = as_finite_vector("distances", distances, len(self._names)).tolist()
        for i, v in enumerate(dl):
            if not math.isfinite(v):
                raise InputError("distances", "non-finite element", element=i, value=v)
        F = float(force_norm)
        if not math.isfinite(F) or F < 0:
            raise InputError("force_norm", "must be finite and >= 0", value=force_norm)
        dmin = min(dl)
        closest = -1
        for i, v in enumerate(dl):
            if v == dmin and (closest < 0 or self._tie_rank[i] < self._tie_rank[closest]):
                closest = i
        name = self._names[closest]
        in_contact = F > self.contact_threshold
        if in_contact:
            op = closest if dmin <= self._margins[closest] else -1
            if self._critical_first and not (op >= 0 and self._critical[op]):
                op = self._best_candidate(dl, True)
                if op < 0:
                    op = self._best_candidate(dl, False)
            if op >= 0:
                U = self._thresholds[op]
                opname = self._names[op]
                return ClassifierResult(op, opname, U, U + self._safety_margin, closest, name, dmin, True, False)
        U = self._fallback_U
        return ClassifierResult(None, None, U, U + self._safety_margin, closest, name, dmin, in_contact, in_contact)
