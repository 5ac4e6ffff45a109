"""Safety-driven virtual fixtures: forbidden-region rows for the admittance QP, from the digital twin.

For every structure n with a fixture (``Structure.fixture``; on by default for
the critical structures, never on bone) and the burr surface closer than its
activation distance, ``d_n < d_act,n``, one row joins the admittance QP::

    n_n^T J_p dq >= -k_n (d_n - d_safe,n)

with ``d_n`` [m] the twin's signed distance from the burr surface to the
structure (``TwinState.distances``: the refreshed fields, with the contact rule),
``n_n`` its outward unit normal at the burr centre rotated into the robot base
frame (:meth:`~forcectl.twin.DigitalTwin.surface_normal`), ``J_p`` (3, nv) the
linear rows of the tool-tip Jacobian and ``k_n`` [1/s] the gain. ``n_n^T J_p dq``
is the tip's velocity away from the structure [m/s]: the approach speed is
bounded by ``k_n (d_n - d_safe,n)``, which shrinks to zero at the safety distance
(a velocity damper: in discrete time the distance decays towards ``d_safe``
and does not cross it while ``k_n dt < 1``); moving away is always free. Inside
the safety distance the row demands a retreat at ``k_n (d_safe,n - d_n)``; when
the joint window cannot give it, the solver's defined relaxation applies
(:mod:`forcectl.admittance.solver`: never deeper, never a failure).

What the fixture does not do: it bounds the approach velocity of the commanded
motion along one normal per structure; it does not bound the force (the gain
schedule and the safety layer's force limit still do), and it acts on the
twin's view (registration error, the field's voxel accuracy and actuator lag
all sit between it and the true anatomy). Where the field gives no gradient
(beyond its narrow band, in a clamped cell) the fixture is inactive; the
activation distance is checked against the twin's band at construction so that
this cannot happen inside the activation distance away from such cells.

Bone is not fixtured: removing bone opens the way, the critical structure's
fixture stays (critical fields are never drilled).

The feed row. Near a critical structure the forces above its safety limit do
not come from approaching it: they come from cutting the bone over it, along
its surface (the burr's feed into that bone), which the distance row leaves
free. So while the burr is in contact (``|F_T| > C``) closer than its feed
distance (``Structure.fixture_feed_distance``, default the margin + 0.4 mm) to a
structure with a fixture, a second kind of row bounds the feed along the
measured tool-tissue force ``F_T`` (the force of the tissue on the tool points
out of the material), with the closest such structure's parameters::

    f^T J_p dq >= -g_n max(L_n - |F_T|, 0),      f = F_T / |F_T|

with ``L_n`` the structure's safety limit (lambda_n + the table's safety margin)
[N] and ``g_n`` [m/(s*N)] its feed gain (``Structure.fixture_feed_gain``). The feed
into the material shrinks as the force approaches the limit and stops at it;
moving back out, and along the cut, is free. Above the limit the row asks for
no retreat (the bone being removed lowers the force; a demanded retreat lost
the contact and came back at the hand's speed, measured worse), so ``dq = 0``
always satisfies it and it never needs the solver's relaxation. It reaches
0.4 mm beyond the margin so that a burr that enters the margin from the bone
work, where the bone's higher limit applied, does so below the structure's
limit (the force falls by removal with a time constant of about 30-60 ms). In steady
drilling, where the force is the feed times the bone's hardness over the removal
coefficient (``F = v H / k``), the bound holds the force at
``L_n a / (1 + a)`` with ``a = g_n H / k``: below the limit for every bone. What
it does not bound: a contact made at free-motion speed overshoots until the
sensor reports it (one sensor period or two), and the row is absent without
contact (``|F_T| <= C``: no direction to bound).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from .._jit import njit
from .._records import record_bytes, records
from ..config import StructureTable
from ..errors import ConfigError, InputError
from ..twin.field_kernels import field_distance_gradient
from ._products import dot3, rotate_back, row_times, rows_times

if TYPE_CHECKING:
    from ..twin import DigitalTwin, TwinState

__all__ = [
    "FIXTURE_DTYPE",
    "MASK_FIXTURES",
    "VirtualFixtures",
    "feed_row",
    "fixture_rows",
    "fixture_rows_kernel",
    "fixtures_for",
    "fixtures_may_apply",
    "fixtures_tick",
]

#: One fixture (one record per structure with a fixture, table order):
#: ``index``: the structure's table index; ``activation`` [m]: its distance row
#: exists below this distance; ``feed_distance`` [m], ``feed_gain`` [m/(s*N)]:
#: its feed row may exist below this distance when the gain is > 0;
#: ``safety_distance`` [m] and ``gain`` [1/s]: d_safe,n and k_n of its distance
#: row; ``limit`` [N]: L_n of its feed row; ``band`` [m]: the twin's field band
#: of the structure (no normal at or beyond it); and the same in every record,
#: so that one array is the fixtures' whole state: ``patient_from_base`` (3, 3),
#: the rotation of the twin's registration (a normal in the patient frame is
#: ``patient_from_base.T @ n`` in the base frame), ``contact_threshold`` [N]:
#: C of the twin's classifier (a feed row needs ``|F_T| > C``).
FIXTURE_DTYPE = np.dtype(
    [
        ("index", np.int64),
        ("activation", np.float64),
        ("feed_distance", np.float64),
        ("feed_gain", np.float64),
        ("safety_distance", np.float64),
        ("gain", np.float64),
        ("limit", np.float64),
        ("band", np.float64),
        ("patient_from_base", np.float64, (3, 3)),
        ("contact_threshold", np.float64),
    ]
)

#: Fixtures whose active set the fused tick reports as a bit mask (bit k: the k-th fixture);
#: with more, the tick hands the rows to Python (:meth:`VirtualFixtures.rows`).
MASK_FIXTURES = 62


@njit
def fixtures_may_apply(distances: NDArray[np.float64], fixtures_bytes: NDArray[np.uint8]) -> bool:
    """Whether :meth:`VirtualFixtures.rows` can give a row at these distances [m] (table order).

    ``fixtures_bytes``: the :data:`FIXTURE_DTYPE` records as stored
    (:attr:`VirtualFixtures.kernel_state`). False proves that ``rows`` returns
    None (every distance at or beyond its fixture's activation and feed
    distances, or NaN); True means it may return rows.
    """
    for f in fixtures_bytes.view(FIXTURE_DTYPE):
        d = distances[f["index"]]
        if d < f["activation"] or (d < f["feed_distance"] and f["feed_gain"] > 0.0):
            return True
    return False


@njit
def fixture_rows_kernel(
    distances: NDArray[np.float64],
    tip: NDArray[np.float64],
    F_T: NDArray[np.float64],
    feed_ok: bool,
    J: NDArray[np.float64],
    fixtures_bytes: NDArray[np.uint8],
    fields: Any,
    A: NDArray[np.float64],
    b: NDArray[np.float64],
    which: NDArray[np.int64],
) -> tuple[int, int, int]:
    """The rows ``A dq >= b`` of one tick: the one implementation of :meth:`VirtualFixtures.rows`.

    Args:
        distances: d_n [m] of every structure, table order (``TwinState.distances``).
        tip: The burr centre in the patient frame (3,) [m] (``TwinState.tip_patient``), finite.
        F_T: The tool-tissue force on the tool (3,) [N], base axes.
        feed_ok: Whether a feed row may exist: F_T is given and the burr is in contact (|F_T| > C).
        J: Tool-tip Jacobian (6, nv), linear rows first.
        fixtures_bytes: The :data:`FIXTURE_DTYPE` records as stored (:attr:`VirtualFixtures.kernel_state`).
        fields: ``(values, layout, voxel_from_patient)``, the twin's fields as
            :attr:`SignedDistanceField.kernel_state <forcectl.twin.sdf.SignedDistanceField.kernel_state>`
            hands them out (the drilling refreshes them in place).
        A: Receives the rows (at least k + 1, nv) for k fixtures.
        b: Receives their right-hand sides (at least k + 1,).
        which: Receives the fixture number (record order) of each distance row (at least k,).

    Returns:
        ``(m, k, feed)``: rows written (``A[:m]``, ``b[:m]``), of which the
        first ``k`` are distance rows (fixtures ``which[:k]``) and, when
        ``feed >= 0``, row ``k`` is fixture ``feed``'s feed row. The values are
        those of the NumPy expressions of :func:`fixture_rows` and
        :func:`feed_row` with the twin's :meth:`~forcectl.twin.DigitalTwin.surface_normal`
        (:mod:`forcectl.admittance._products`), bit for bit.
    """
    values, layout, vfp = fields
    fixtures = fixtures_bytes.view(FIXTURE_DTYPE)
    if fixtures.size == 0:
        return 0, 0, -1
    R = fixtures[0]["patient_from_base"]
    normals = np.empty((fixtures.size, 3))
    g = np.empty(3)
    k = 0
    feed = -1
    feed_d = 0.0
    for j in range(fixtures.size):
        f = fixtures[j]
        di = distances[f["index"]]
        if di < f["feed_distance"] and f["feed_gain"] > 0.0 and (feed < 0 or di < feed_d):
            feed = j
            feed_d = di
        if not di < f["activation"]:  # also for NaN: no row
            continue
        # the twin's surface normal: the raw gradient, its norm, then the direction in the base frame
        d_field = field_distance_gradient(values, layout, vfp, tip[0], tip[1], tip[2], f["index"], False, g)
        gn = math.sqrt(dot3(g[0], g[1], g[2], g[0], g[1], g[2]))
        if not (gn >= 0.2 and d_field < f["band"]):  # no gradient: inactive, never a NaN row
            continue
        rotate_back(R, g[0] / gn, g[1] / gn, g[2] / gn, normals[k])
        b[k] = -f["gain"] * (di - f["safety_distance"])
        which[k] = j
        k += 1
    fn = 0.0  # |F_T|, needed only for a feed row
    if feed >= 0 and feed_ok:
        fn = math.sqrt(dot3(F_T[0], F_T[1], F_T[2], F_T[0], F_T[1], F_T[2]))
    if k:
        rows_times(normals, k, J, A)
    if not (fn > 0.0 and feed >= 0):
        return k, k, -1
    f = fixtures[feed]
    slack = f["limit"] - fn
    if 0.0 > slack:  # max(slack, 0.0) as Python's max: NaN stays
        slack = 0.0
    b[k] = -f["feed_gain"] * slack
    row_times(F_T[0] / fn, F_T[1] / fn, F_T[2] / fn, J, A[k])
    return k + 1, k, feed


@njit
def fixtures_tick(
    distances: NDArray[np.float64],
    tip: NDArray[np.float64],
    F_T: NDArray[np.float64],
    force_norm: float,
    J: NDArray[np.float64],
    fixtures_bytes: NDArray[np.uint8],
    fields: Any,
) -> tuple[int, NDArray[np.float64], NDArray[np.float64], int, int]:
    """:func:`fixture_rows_kernel` as a compiled tick runs it: ``(m, A, b, active, feed)``.

    For the controller's fused tick (:func:`forcectl.tick_kernel.fused_tick`),
    after :func:`fixtures_may_apply` was True (so there is a record): a feed
    row may exist when ``force_norm`` [N] (the checked |F_T|) exceeds the twin
    classifier's C (as ``ClassifierResult.in_contact``). ``A[:m]``, ``b[:m]``
    are the rows (new arrays); ``active`` has bit k set for each fixture k
    (record order) with a distance row, ``feed`` is the feed row's fixture or
    -1, for :meth:`VirtualFixtures.found`. With more than
    :data:`MASK_FIXTURES` fixtures ``m`` is -1 and nothing is computed (the
    rows are Python's).
    """
    fixtures = fixtures_bytes.view(FIXTURE_DTYPE)
    nf = fixtures.size
    A = np.empty((nf + 1, J.shape[1]))
    b = np.empty(nf + 1)
    if nf > MASK_FIXTURES or nf == 0:  # beyond the mask: Python's rows; none: no rows
        return -1 if nf else 0, A, b, 0, -1
    which = np.empty(nf, dtype=np.int64)
    feed_ok = force_norm > fixtures[0]["contact_threshold"]
    m, k, feed = fixture_rows_kernel(distances, tip, F_T, feed_ok, J, fixtures_bytes, fields, A, b, which)
    active = 0
    for r in range(k):
        active |= 1 << which[r]
    return m, A, b, active, feed


def fixture_rows(
    distances: NDArray[np.float64],
    normals_base: NDArray[np.float64],
    J: NDArray[np.float64],
    gain: NDArray[np.float64],
    safety_distance: NDArray[np.float64],
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Rows ``A dq >= b`` of k fixtures: ``A = N J_p`` (k, nv), ``b = -gain (d - d_safe)`` (k,).

    Args:
        distances: d_n [m] (k,).
        normals_base: Outward unit normals n_n in the base frame (k, 3).
        J: Tool-tip Jacobian (6, nv), linear rows first.
        gain: k_n [1/s] (k,).
        safety_distance: d_safe,n [m] (k,).
    """
    A = normals_base @ J[:3]
    b = -gain * (distances - safety_distance)
    return A, b


def feed_row(
    F_T: NDArray[np.float64], J: NDArray[np.float64], gain: float, limit: float, force_norm: float
) -> tuple[NDArray[np.float64], float]:
    """The feed row ``a dq >= b``: ``a = f^T J_p`` (nv,), ``b = -gain max(limit - force_norm, 0)``.

    Args:
        F_T: The direction of the tool-tissue force on the tool (3,), base axes (normalised here).
        J: Tool-tip Jacobian (6, nv), linear rows first.
        gain: g_n [m/(s*N)].
        limit: L_n [N], the structure's safety limit.
        force_norm: |F_T| [N] of this tick.
    """
    f = F_T / math.sqrt(float(F_T @ F_T))
    return f @ J[:3], -gain * max(limit - force_norm, 0.0)


class VirtualFixtures:
    """The forbidden-region rows of the structures with a fixture, for one digital twin.

    Args:
        table: Structure table (fixture parameters per structure); must name the twin's structures.
        twin: The digital twin whose fields give distances and normals.

    Raises:
        ConfigError: the table differs from the twin's, or a fixture's activation
            distance reaches beyond the twin's field band for that structure (no
            gradient there), naming the structure and field.

    Attributes:
        names: Structures with a fixture, table order.
        active: Structures whose distance row was in the last :meth:`rows` result.
        feed: The structure whose feed row was in the last :meth:`rows` result, or None.
    """

    def __init__(self, table: StructureTable, twin: DigitalTwin):
        if table.names != twin.names:
            raise ConfigError("table", table.names, f"must name the twin's structures in order {twin.names}")
        self.twin = twin
        self._names = table.names
        idx = [int(i) for i in np.flatnonzero(table.fixture_mask)]
        self.names: tuple[str, ...] = tuple(table.names[i] for i in idx)
        self.feed: str | None = None
        self.active: tuple[str, ...] = ()
        bands = twin.fields.bands
        for i in idx:
            s = table[i]
            for field, dist in (
                ("fixture_activation_distance", s.fixture_activation_distance),
                ("fixture_feed_distance", s.fixture_feed_distance),
            ):
                reach = dist + twin.burr_radius
                if not reach < bands[i]:
                    raise ConfigError(
                        f"structures[{table.names[i]}].{field}",
                        dist,
                        f"it + burr radius ({reach * 1e3:.3g} mm) must lie inside the twin's field band "
                        f"({bands[i] * 1e3:.3g} mm) so the field is exact there; lower it or widen the band",
                    )
        records_raw = record_bytes(FIXTURE_DTYPE, len(idx))
        fixture_records = records(records_raw, FIXTURE_DTYPE)
        limits = table.safety_limits
        for k, i in enumerate(idx):
            s = table[i]
            fixture_records[k] = (
                i,
                s.fixture_activation_distance,
                s.fixture_feed_distance,
                s.fixture_feed_gain,
                s.fixture_safety_distance,
                s.fixture_gain,
                limits[i],
                bands[i],
                twin.registration[:3, :3],
                twin.classifier.kernel_state.contact_threshold,
            )
        self._records = records_raw
        self._masks: dict[int, tuple[str, ...]] = {0: ()}

    @property
    def kernel_state(self) -> NDArray[np.uint8]:
        """The fixtures' :data:`FIXTURE_DTYPE` records as bytes (shared): for :func:`fixtures_may_apply` and the rows.

        With the twin's fields (:attr:`SignedDistanceField.kernel_state
        <forcectl.twin.sdf.SignedDistanceField.kernel_state>`) this is all
        :func:`fixture_rows_kernel` and :func:`fixtures_tick` read.
        """
        return self._records

    def none_active(self) -> None:
        """Record that no fixture acts this tick (what :meth:`rows` records when it returns None).

        For a compiled caller that found :func:`fixtures_may_apply` False and so does not call :meth:`rows`.
        """
        self.active = ()
        self.feed = None

    def found(self, active: int, feed: int) -> None:
        """Record the fixtures of a tick whose rows :func:`fixtures_tick` built (what :meth:`rows` records).

        Args:
            active: Bit k set for each fixture k (:attr:`names` order) with a distance row.
            feed: The fixture whose feed row was built, or -1.
        """
        names = self._masks.get(active)
        if names is None:
            names = self._masks[active] = tuple(n for k, n in enumerate(self.names) if active >> k & 1)
        self.active = names
        self.feed = None if feed < 0 else self.names[feed]

    def __repr__(self) -> str:
        return f"VirtualFixtures({list(self.names)})"

    def rows(
        self, state: TwinState, J: NDArray[np.float64], F_T: NDArray[np.float64] | None = None
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
        """The rows ``A dq >= b`` of this tick, or None when no fixture is active.

        Computed by :func:`fixture_rows_kernel` (the compiled tick's rows too).

        Args:
            state: The twin's state of this tick (distances, tip in the patient
                frame, the classification's contact).
            J: Tool-tip Jacobian (6, nv) at the measured q.
            F_T: The tool-tissue force on the tool (3,) [N], base axes, finite;
                None: no feed row (the distance rows only).

        Raises:
            InputError: J is not a (6, nv) array, F_T not 3 numbers, or the
                state's distances or tip not of the twin's shapes.
        """
        Jm = _float_array("J", J)
        if Jm.ndim != 2 or Jm.shape[0] != 6:
            raise InputError("J", f"expected the (6, nv) tool Jacobian, got shape {Jm.shape}")
        d = _float_array("state.distances", state.distances)
        tip = _float_array("state.tip_patient", state.tip_patient)
        if d.shape != (len(self._names),) or tip.shape != (3,) or not np.all(np.isfinite(tip)):
            raise InputError("state", f"distances ({len(self._names)},) and a finite tip_patient (3,) expected")
        force = _NO_FORCE if F_T is None else _float_array("F_T", F_T)
        if force.shape != (3,):
            raise InputError("F_T", f"expected 3 numbers [N], got shape {force.shape}")
        nf = len(self.names)
        A = np.empty((nf + 1, Jm.shape[1]))
        b = np.empty(nf + 1)
        which = np.empty(nf, dtype=np.int64)
        feed_ok = F_T is not None and bool(state.classification.in_contact)
        fields = tuple(self.twin.fields.kernel_state)
        m, k, feed = fixture_rows_kernel(d, tip, force, feed_ok, Jm, self._records, fields, A, b, which)
        self.active = tuple(self.names[w] for w in which[:k].tolist())
        self.feed = None if feed < 0 else self.names[feed]
        if m == 0:
            return None
        return A[:m], b[:m]


_NO_FORCE = np.zeros(3)  # F_T when a caller gives none (no feed row)


def _float_array(signal: str, value: Any) -> NDArray[np.float64]:
    """``value`` as a C-contiguous float64 array (no copy when it is one), or InputError naming ``signal``."""
    try:
        return np.ascontiguousarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(signal, "expected numbers", value=value) from None


def fixtures_for(table: StructureTable, twin: DigitalTwin | None, enabled: bool | None) -> VirtualFixtures | None:
    """The fixtures a controller runs: None when disabled, without a twin, or when no structure has one.

    Args:
        table: The controller's structure table.
        twin: Its digital twin, or None.
        enabled: True requires fixtures (ConfigError without a twin), False turns
            them off, None (default) runs them whenever a twin and a fixtured structure exist.
    """
    if enabled is not None and not isinstance(enabled, (bool, np.bool_)):
        raise ConfigError("fixtures", enabled, "expected True, False or None")
    if enabled is False:
        return None
    if twin is None:
        if enabled:
            raise ConfigError("fixtures", enabled, "virtual fixtures need a digital twin (distances and normals)")
        return None
    if not table.fixture_mask.any():
        return None
    return VirtualFixtures(table, twin)
