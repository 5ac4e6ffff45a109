"""The digital twin's compiled tick: transform, field query, burr footprint, contact rule, classification.

One call of :func:`twin_tick` does steps 1-4 and 6 of
:class:`~forcectl.twin.twin.DigitalTwin`'s update from the parts' own kernels
(:func:`~forcectl.twin.field_kernels.query_fields`,
:func:`~forcectl.twin.burr_kernel.burr_footprint`,
:func:`~forcectl.classifier.classify_distances`), so each algorithm has one
implementation. The twin's own constants are one :data:`TWIN_DTYPE` record;
the parts' state is theirs (their ``kernel_state``), passed through unchanged.
Records travel as their bytes and each kernel views them (:mod:`forcectl._records`).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from .._jit import njit
from ..classifier import classify_distances
from .burr_kernel import BURR_DTYPE, BURR_STRUCTURE_DTYPE, any_dirty, burr_footprint
from .field_kernels import query_fields

__all__ = ["TWIN_DTYPE", "TwinTickResult", "finish_distances", "to_patient", "twin_tick"]

#: What :func:`twin_tick` returns: (closest field, touched structures, removed voxels,
#: touched mask, operating index or -1, the classifier's closest index, its distance [m],
#: the drilling model's removal and injury change counters, whether bone is dirty now).
TwinTickResult = tuple[int, int, int, int, int, int, float, int, int, bool]

#: The digital twin's constants (one record).
#:
#: ``patient_from_base`` (3, 4): the registration ``T_patient_from_base``'s
#: first three rows [m]; ``burr_radius`` [m]; ``contact_bound`` [m]: the burr
#: footprint is evaluated only when the closest field's distance from the burr
#: centre is at most this (burr radius + voxel diagonal; beyond it the
#: footprint is provably empty).
TWIN_DTYPE = np.dtype(
    [("patient_from_base", np.float64, (3, 4)), ("burr_radius", np.float64), ("contact_bound", np.float64)]
)


@njit
def to_patient(twin: NDArray[np.uint8], x: float, y: float, z: float) -> tuple[float, float, float]:
    """``T_patient_from_base`` of the twin's record (as stored, bytes) applied to the base-frame point (x, y, z) [m]."""
    T = twin.view(TWIN_DTYPE)[0]["patient_from_base"]
    return (
        T[0, 0] * x + T[0, 1] * y + T[0, 2] * z + T[0, 3],
        T[1, 0] * x + T[1, 1] * y + T[1, 2] * z + T[1, 3],
        T[2, 0] * x + T[2, 1] * y + T[2, 2] * z + T[2, 3],
    )


@njit
def finish_distances(d: NDArray[np.float64], r: float, structures_bytes: NDArray[np.uint8], touched: int) -> None:
    """In place: distances from the burr surface (``phi - r``) [m], 0 at most for the structures the footprint covers.

    ``structures_bytes``: the drilling model's per-structure records as stored (their ``covered`` counts).
    """
    structures = structures_bytes.view(BURR_STRUCTURE_DTYPE)
    for i in range(d.size):
        v = d[i] - r
        if touched > 0 and structures[i]["covered"] > 0 and v > 0.0:
            v = 0.0
        d[i] = v


@njit
def twin_tick(
    x: float,
    y: float,
    z: float,
    mode: int,
    F: float,
    refresh_due: bool,
    out: NDArray[np.float64],
    twin: NDArray[np.uint8],
    values: NDArray[np.float32],
    layout: NDArray[np.uint8],
    vfp: NDArray[np.float64],
    burr: NDArray[np.uint8],
    structures: NDArray[np.uint8],
    stencil: NDArray[np.uint8],
    sid: NDArray[np.uint8],
    removed: NDArray[np.bool_],
    injured: NDArray[np.bool_],
    C: float,
    rules: NDArray[np.uint8],
    critical_first: bool,
) -> TwinTickResult:
    """One twin update without the refresh: transform, field query, footprint, (finish, classification).

    ``x, y, z``: the tip in the robot base frame [m]; ``mode``: 0 no footprint,
    1 contact only, 2 drill; ``F``: |F_T| [N]; ``twin``: the twin's record;
    ``values, layout, vfp``: the fields' kernel state; ``burr .. injured``: the
    drilling model's; ``C, rules, critical_first``: the classifier's. ``out``
    (n + 6): distances [m], tip in the patient frame [m], unit normal of the
    closest field. ``refresh_due``: the refresh period has passed; when bone
    is also dirty already, the caller refreshes the fields and classifies
    itself, so the kernel leaves the distances unfinished and unclassified.
    Otherwise the distances are finished (burr surface, contact) and
    classified.

    Returns (closest field, touched structures, removed voxels, touched mask,
    operating index or -1, classifier's closest index, its distance [m],
    the drilling model's removal and injury change counters, whether bone is
    dirty now). Unclassified, the operating and closest indices are -1 and the
    distance NaN.
    """
    n = out.size - 6
    classify = not (refresh_due and any_dirty(structures))
    px, py, pz = to_patient(twin, x, y, z)
    out[n] = px
    out[n + 1] = py
    out[n + 2] = pz
    d = out[0:n]
    closest = query_fields(values, layout, vfp, px, py, pz, d, out[n + 3 : n + 6])
    touched = 0
    n_removed = 0
    mask = 0
    rec = twin.view(TWIN_DTYPE)[0]
    if mode > 0 and d[closest] <= rec["contact_bound"]:
        touched, n_removed, _, mask = burr_footprint(
            px, py, pz, burr, structures, stencil, sid, removed, injured, mode == 2
        )
    op = -1
    cc = -1
    d_cc = np.nan
    if classify:
        finish_distances(d, rec["burr_radius"], structures, touched)
        op, cc, _ = classify_distances(d, F, C, rules, critical_first)
        d_cc = float(d[cc])  # a Python float under NUMBA_DISABLE_JIT too
    g = burr.view(BURR_DTYPE)[0]
    dirty = any_dirty(structures)
    return closest, touched, n_removed, mask, op, cc, d_cc, g["removal_changes"], g["injury_changes"], dirty
