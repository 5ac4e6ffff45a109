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
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from .._jit import njit
from .._records import record_bytes, records
from ..config import StructureTable
from ..errors import ConfigError

if TYPE_CHECKING:
    from ..twin import DigitalTwin, TwinState

__all__ = ["FIXTURE_DTYPE", "VirtualFixtures", "feed_row", "fixture_rows", "fixtures_for", "fixtures_may_apply"]

#: One fixture's reach (one record per structure with a fixture, table order):
#: ``index``: the structure's table index; ``activation`` [m]: its distance row
#: exists below this distance; ``feed_distance`` [m], ``feed_gain`` [m/(s*N)]:
#: its feed row may exist below this distance when the gain is > 0.
FIXTURE_DTYPE = np.dtype(
    [("index", np.int64), ("activation", np.float64), ("feed_distance", np.float64), ("feed_gain", np.float64)]
)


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
        idx = np.flatnonzero(table.fixture_mask)
        self._idx = [int(i) for i in idx]
        self.names: tuple[str, ...] = tuple(table.names[i] for i in self._idx)
        s = [table[i] for i in self._idx]
        self._act = np.array([x.fixture_activation_distance for x in s])
        self._safe = np.array([x.fixture_safety_distance for x in s])
        self._gain = np.array([x.fixture_gain for x in s])
        self.feed: str | None = None
        # per fixture, what a tick reads (plain floats: no numpy scalars per tick): table index, name,
        # d_act, d_safe, k, then the feed row's reach, gain g and the safety limit L
        limits = table.safety_limits
        self._rows_of = [
            (
                i,
                self.names[k],
                float(self._act[k]),
                float(self._safe[k]),
                float(self._gain[k]),
                x.fixture_feed_distance,
                x.fixture_feed_gain,
                float(limits[i]),
            )
            for k, (i, x) in enumerate(zip(self._idx, s, strict=True))
        ]
        bands = twin.fields.bands
        for k, i in enumerate(self._idx):
            for field, dist in (
                ("fixture_activation_distance", float(self._act[k])),
                ("fixture_feed_distance", s[k].fixture_feed_distance),
            ):
                reach = dist + twin.burr_radius
                if not reach < bands[i]:
                    raise ConfigError(
                        f"structures[{table.names[i]}].{field}",
                        dist,
                        f"it + burr radius ({reach * 1e3:.3g} mm) must lie inside the twin's field band "
                        f"({bands[i] * 1e3:.3g} mm) so the field is exact there; lower it or widen the band",
                    )
        self.active: tuple[str, ...] = ()
        self._reach = record_bytes(FIXTURE_DTYPE, len(self._idx))
        fixture_reach = records(self._reach, FIXTURE_DTYPE)
        for k, row in enumerate(self._rows_of):
            fixture_reach[k] = (row[0], row[2], row[5], row[6])

    @property
    def kernel_state(self) -> NDArray[np.uint8]:
        """The fixtures' :data:`FIXTURE_DTYPE` records as bytes (shared): for :func:`fixtures_may_apply`."""
        return self._reach

    def none_active(self) -> None:
        """Record that no fixture acts this tick (what :meth:`rows` records when it returns None).

        For a compiled caller that found :func:`fixtures_may_apply` False and so does not call :meth:`rows`.
        """
        self.active = ()
        self.feed = None

    def __repr__(self) -> str:
        return f"VirtualFixtures({list(self.names)})"

    def rows(
        self, state: TwinState, J: NDArray[np.float64], F_T: NDArray[np.float64] | None = None
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
        """The rows ``A dq >= b`` of this tick, or None when no fixture is active.

        Args:
            state: The twin's state of this tick (distances, tip in the patient
                frame, the classification's contact).
            J: Tool-tip Jacobian (6, nv) at the measured q.
            F_T: The tool-tissue force on the tool (3,) [N], base axes, finite;
                None: no feed row (the distance rows only).
        """
        d = state.distances.tolist()  # plain floats: indexed per fixture
        normals: list[NDArray[np.float64]] = []
        rhs: list[float] = []
        active: list[str] = []
        feed = None  # (d, name, g, L) of the closest structure within its feed distance
        for i, name, act, safe, gain, feed_d, feed_g, limit in self._rows_of:
            di = d[i]
            if di < feed_d and feed_g > 0.0 and (feed is None or di < feed[0]):
                feed = (di, name, feed_g, limit)
            if not di < act:  # also False for NaN: no row
                continue
            sn = self.twin.surface_normal(i, state.tip_patient)
            if sn is None:  # no gradient: inactive, never a NaN row
                continue
            normals.append(sn[1])
            rhs.append(-gain * (di - safe))  # the formula of fixture_rows, one row
            active.append(name)
        self.active = tuple(active)
        self.feed = None
        k = len(normals)
        fn = 0.0  # |F_T|, needed only for a feed row
        if feed is not None and F_T is not None and state.classification.in_contact:
            fn = math.sqrt(float(F_T @ F_T))
        if fn > 0.0 and feed is not None:
            self.feed = feed[1]
            rhs.append(-feed[2] * max(feed[3] - fn, 0.0))  # the formula of feed_row
        if not rhs:
            return None
        A = np.empty((len(rhs), J.shape[1]))
        Jp = J[:3]
        if k:
            A[:k] = np.array(normals) @ Jp
        if self.feed is not None and F_T is not None:
            A[k] = (F_T / fn) @ Jp
        return A, np.array(rhs)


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
