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
from numpy.typing import ArrayLike, NDArray

from ._checks import as_finite_vector, check_positive, real_number
from ._jit import njit
from ._records import record_bytes, records
from .config import StructureTable
from .errors import ConfigError, InputError

__all__ = [
    "RULE_DTYPE",
    "ClassifierKernelState",
    "ClassifierResult",
    "ClassifierRule",
    "StructureClassifier",
    "classify_distances",
    "threshold_of",
]

ClassifierRule = Literal["critical_first", "closest"]
_RULES = ("critical_first", "closest")
_F64 = np.dtype(np.float64)


#: One structure's classification rule (one record per structure, table order).
#:
#: ``margin`` [m]: gamma, within which the structure is a candidate; ``threshold``
#: [N]: lambda, its U; ``rank``: tie-break order (smaller threshold first, then
#: table order); ``critical``: a critical structure (not bone).
RULE_DTYPE = np.dtype([("margin", np.float64), ("threshold", np.float64), ("rank", np.int64), ("critical", np.bool_)])


@njit
def _best_k(d: NDArray[np.float64], rules: NDArray[np.void], critical: bool) -> int:
    """Index of the closest structure of the given kind within its margin, or -1 (tie-break rank)."""
    best = -1
    for i in range(d.size):
        v = d[i]
        if rules[i]["critical"] == critical and v <= rules[i]["margin"]:
            if best < 0 or v < d[best] or (v == d[best] and rules[i]["rank"] < rules[best]["rank"]):
                best = i
    return best


@njit
def classify_distances(
    d: NDArray[np.float64], F: float, C: float, rules_bytes: NDArray[np.uint8], critical_first: bool
) -> tuple[int, int, int]:
    """The classification rule (module docstring) on distances ``d`` [m] and force ``F`` [N]: the compiled entry point.

    ``C``: the contact threshold [N]; ``rules_bytes``: one :data:`RULE_DTYPE`
    record per structure, stored as bytes (:mod:`forcectl._records`); ``critical_first``: the rule in use (both from
    :attr:`StructureClassifier.kernel_state`). Returns (operating index or -1,
    closest index, index of the first non-finite distance or -1; then the
    other two are meaningless). :meth:`StructureClassifier.classify` is this
    with validation and the result built.
    """
    rules = rules_bytes.view(RULE_DTYPE)
    n = d.size
    for i in range(n):
        if not math.isfinite(d[i]):
            return -1, -1, i
    dmin = d[0]
    for i in range(1, n):
        if d[i] < dmin:
            dmin = d[i]
    closest = -1
    for i in range(n):
        if d[i] == dmin and (closest < 0 or rules[i]["rank"] < rules[closest]["rank"]):
            closest = i
    if F > C:
        op = closest if dmin <= rules[closest]["margin"] else -1
        if critical_first and not (op >= 0 and rules[op]["critical"]):
            op = _best_k(d, rules, True)
            if op < 0:
                op = _best_k(d, rules, False)
        return op, closest, -1
    return -1, closest, -1


@njit
def threshold_of(op: int, rules_bytes: NDArray[np.uint8]) -> float:
    """U [N] of a classification (:func:`classify_distances`' operating index ``op`` or -1): ``ClassifierResult.U``.

    The operating structure's lambda, else (no operating structure) the smallest lambda of the table.
    """
    rules = rules_bytes.view(RULE_DTYPE)
    if op >= 0:
        return float(rules[op]["threshold"])
    U = rules[0]["threshold"]
    for i in range(1, rules.size):
        if rules[i]["threshold"] < U:
            U = rules[i]["threshold"]
    return float(U)


class ClassifierKernelState(NamedTuple):
    """What :func:`classify_distances` needs besides the distances and the force.

    Attributes:
        contact_threshold: C [N].
        rules: One :data:`RULE_DTYPE` record per structure, table order, as bytes (:mod:`forcectl._records`).
        critical_first: Whether the rule is "critical_first" (and the table has a critical structure).
    """

    contact_threshold: float
    rules: NDArray[np.uint8]
    critical_first: bool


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
        if not isinstance(self.table, StructureTable):
            raise ConfigError("table", type(table).__name__, "expected a StructureTable or None")
        if isinstance(contact_threshold, (str, bytes, bool)):
            raise ConfigError("contact_threshold", contact_threshold, "expected a number [N]")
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
        self._limits = [u + self._safety_margin for u in self._thresholds]
        self._fallback_limit = self._fallback_U + self._safety_margin
        self._rules = record_bytes(RULE_DTYPE, len(self._names))
        rules = records(self._rules, RULE_DTYPE)
        rules["margin"] = self._margins
        rules["threshold"] = self._thresholds
        rules["rank"] = self._tie_rank
        rules["critical"] = self._critical

    def classify(self, distances: ArrayLike, force_norm: float) -> ClassifierResult:
        """Classify one tick.

        Args:
            distances: Signed distances d_n [m] in table order (negative inside).
            force_norm: |F_T| [N], finite and >= 0.

        Raises:
            InputError: distances not a finite vector of the table's length,
                force_norm not a number (None, a string), non-finite or negative.
        """
        if type(distances) is np.ndarray and distances.dtype is _F64 and distances.shape == self._shape:
            d = distances  # the kernel's kind: its values are checked there (bad below)
        else:
            if isinstance(distances, (str, bytes)):
                raise InputError("distances", f"expected {len(self._names)} distances [m], not a string")
            d = as_finite_vector("distances", distances, len(self._names))
        F = force_norm if type(force_norm) is float else real_number("force_norm", force_norm, "N")
        op, closest, bad = classify_distances(d, F, self.contact_threshold, self._rules, self._critical_first)
        if bad >= 0:
            raise InputError("distances", "non-finite element", element=bad, value=float(d[bad]))
        if not 0.0 <= F < math.inf:  # also refuses NaN
            raise InputError("force_norm", "must be finite and >= 0", value=force_norm)
        return self.result(op, closest, float(d[closest]), F > self.contact_threshold)

    @property
    def kernel_state(self) -> ClassifierKernelState:
        """``(contact_threshold, rules, critical_first)`` for :func:`classify_distances` (shared, not copied).

        ``classify_distances(d, F, *kernel_state)`` is exactly :meth:`classify`'s
        decision (the digital twin's tick and the simulator's ground truth call it so).
        """
        return ClassifierKernelState(self.contact_threshold, self._rules, self._critical_first)

    def operating(self, op: int) -> tuple[str | None, float]:
        """The name and U [N] of :meth:`result`'s decision ``op`` (operating index or -1), without building the result.

        ``(name, U)`` of the operating structure, or ``(None, the fallback U)`` for -1:
        :meth:`result`'s ``name`` and ``U``, for a caller that needs only those.
        """
        if op >= 0:
            return self._names[op], self._thresholds[op]
        return None, self._fallback_U

    def result(self, op: int, closest: int, closest_distance: float, in_contact: bool) -> ClassifierResult:
        """The :class:`ClassifierResult` of a decided tick (operating index or -1, closest index).

        For callers that ran :func:`classify_distances` themselves, such as the
        digital twin's tick; :meth:`classify` uses it too.
        """
        if op >= 0:
            return ClassifierResult(
                op,
                self._names[op],
                self._thresholds[op],
                self._limits[op],
                closest,
                self._names[closest],
                closest_distance,
                True,
                False,
            )
        return ClassifierResult(
            None,
            None,
            self._fallback_U,
            self._fallback_limit,
            closest,
            self._names[closest],
            closest_distance,
            in_contact,
            in_contact,
        )
