"""The true operating structure of a simulated session: the recording's ``operating_true`` column.

:class:`TrueOperating` classifies the tool tip against the true anatomy (not
the twin's registered copy) with the controller's rule, from the world's
contact of the last physics step. The simulated backends
(:class:`~forcectl.sim.backends.SimulatedSetup`) call it once per control tick;
its kernel :func:`true_operating_at` queries the static fields and classifies
in one call.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from .._jit import njit
from ..classifier import StructureClassifier, classify_distances
from ..twin.anatomy import Anatomy
from ..twin.field_kernels import query_fields
from ..twin.sdf import SignedDistanceField

__all__ = ["TrueOperating", "true_operating_at"]


@njit
def _true_operating(
    d: NDArray[np.float64],
    r: float,
    sf: NDArray[np.float64],
    depth: float,
    is_bone: NDArray[np.bool_],
    half_voxel: float,
    F: float,
    C: float,
    rules: NDArray[np.uint8],
    critical_first: bool,
) -> int:
    """Operating index (or -1) from the static centre distances ``d`` (overwritten with burr-surface distances)."""
    for i in range(d.size):
        d[i] -= r
        if is_bone[i]:
            d[i] = -depth if sf[i] > 0.0 else max(d[i], half_voxel)
    op, _closest, _bad = classify_distances(d, F, C, rules, critical_first)
    return int(op)


@njit
def true_operating_at(
    values: NDArray[np.float32],
    layout: NDArray[np.uint8],
    vfp: NDArray[np.float64],
    x: float,
    y: float,
    z: float,
    d: NDArray[np.float64],
    g: NDArray[np.float64],
    r: float,
    sf: NDArray[np.float64],
    depth: float,
    is_bone: NDArray[np.bool_],
    half_voxel: float,
    F: float,
    C: float,
    rules: NDArray[np.uint8],
    critical_first: bool,
) -> int:
    """The static fields at patient point (x, y, z) (:func:`~forcectl.twin.field_kernels.query_fields`), then :func:`_true_operating`.

    One call per control tick: the fields' kernel state (``values, layout,
    vfp``), ``d`` (n,) and ``g`` (3,) scratch, the rest as in :func:`_true_operating`.
    """
    query_fields(values, layout, vfp, x, y, z, d, g)
    return _true_operating(d, r, sf, depth, is_bone, half_voxel, F, C, rules, critical_first)


class TrueOperating:
    """The operating structure from the true anatomy and registration (the recording's ``operating_true``).

    Distances from the burr surface, table order: for critical structures the
    static signed fields of the true anatomy at the true tip (exact: they are
    never drilled); for a bone structure ``-depth`` while the world reports the
    burr overlapping it, else its static distance clipped to at least half a
    voxel (the burr is in air or in a drilled cavity). The classifier is the
    controller's rule (closest structure within its margin, |F_T| > C).

    Args:
        anatomy: The true anatomy.
        fields: Its static signed distance fields, built to at least :meth:`band` [m]
            (shared by every session on the anatomy; read only).
        burr_radius: Burr radius [m].
        contact_threshold: The contact threshold C [N].
    """

    def __init__(self, anatomy: Anatomy, fields: SignedDistanceField, burr_radius: float, contact_threshold: float):
        table = anatomy.structures
        self.fields = fields
        self.classifier = StructureClassifier(table, contact_threshold)
        self.r = float(burr_radius)
        self.is_bone = np.array([not s.is_critical for s in table], dtype=np.bool_)
        self.half_voxel = 0.5 * float(anatomy.spacing.min())
        self.names = table.names
        self.C = float(contact_threshold)
        # the classifier's rules and mode, for its kernel (the same rule as StructureClassifier.classify)
        _, self._rules, self._critical_first = self.classifier.kernel_state
        self._d = np.empty(len(table))
        self._g = np.empty(3)
        self._fs = self.fields.kernel_state  # static fields: their arrays are never written nor resized

    def operating(
        self, p_patient: NDArray[np.float64], force_norm: float, structure_forces: NDArray[np.float64], depth: float
    ) -> str:
        """The true operating structure's name ("" for none) at the tip, from the world's step (shares [N], depth [m]).

        Without contact (``force_norm`` not above C, NaN included) the rule names
        no structure whatever the distances, so the fields are not queried.
        """
        if not force_norm > self.C:
            return ""
        fs = self._fs
        x, y, z = p_patient.tolist()
        op = true_operating_at(
            fs.values,
            fs.layout,
            fs.voxel_from_patient,
            x,
            y,
            z,
            self._d,
            self._g,
            self.r,
            structure_forces,
            depth,
            self.is_bone,
            self.half_voxel,
            float(force_norm),
            self.C,
            self._rules,
            self._critical_first,
        )
        return self.names[op] if op >= 0 else ""

    @staticmethod
    def band(anatomy: Anatomy, burr_radius: float) -> float:
        """The half-width [m] of the static fields a session needs: the largest margin, the burr and 0.5 mm."""
        return float(anatomy.structures.margins.max()) + burr_radius + 0.5e-3
