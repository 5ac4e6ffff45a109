"""Registration: pivot calibration of the drill tip and paired-point rigid registration.

Conventions: a rigid transform is a 4 x 4 homogeneous matrix ``T_a_from_b`` that
maps points expressed in frame ``b`` to frame ``a`` (``p_a = R p_b + t``),
translations in metres.

* :func:`pivot_calibration` solves, for tracked tool poses ``(R_i, t_i)``
  (tool-to-tracker) while the tip rests in a fixed divot, the least-squares
  problem ``R_i p_tip + t_i = p_pivot`` for the tip offset ``p_tip`` (tool frame)
  and the pivot point ``p_pivot`` (tracker frame).
* :func:`register_points` finds the rotation and translation minimising
  ``sum |R m_i + t - f_i|^2`` (Arun / Kabsch / Umeyama by SVD) with the reflection
  guard ``diag(1, 1, det(V U^T))``, and reports the fiducial registration error.
* :func:`load_slicer_markups` reads 3D Slicer ``.mrk.json`` fiducials (mm -> m).
* :func:`perturbed_registration` makes a registration whose RMS error over a
  target region is a given value (the simulation uses about 0.5 mm).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._checks import as_finite_array, as_finite_vector, check_positive
from ..errors import AnatomyError, ConfigError, InputError, RegistrationError

__all__ = [
    "Markups",
    "PivotResult",
    "RigidRegistration",
    "invert_transform",
    "load_slicer_markups",
    "perturbed_registration",
    "pivot_calibration",
    "register_points",
    "rms_displacement",
]

_ORTHO_TOL = 1e-6
#: Relative singular-value threshold below which a point set or pose set is degenerate.
_DEGENERATE_RTOL = 1e-6


@dataclass(frozen=True)
class PivotResult:
    """Result of a pivot calibration.

    Attributes:
        tip_offset: Tip position in the tool (marker) frame [m], shape (3,).
        pivot_point: Pivot position in the tracker frame [m], shape (3,).
        rmse: Root-mean-square residual ``|R_i p_tip + t_i - p_pivot|`` over the poses [m].
        residuals: Per-pose residual norms [m], shape (n,).
        n_poses: Number of poses used.
    """

    tip_offset: NDArray[np.float64]
    pivot_point: NDArray[np.float64]
    rmse: float
    residuals: NDArray[np.float64]
    n_poses: int


@dataclass(frozen=True)
class RigidRegistration:
    """A paired-point rigid registration ``fixed ~= R moving + t``.

    Attributes:
        transform: 4 x 4 ``T_fixed_from_moving`` [m].
        fre_rmse: Fiducial registration error, RMS of ``|R m_i + t - f_i|`` [m].
        residuals: Per-fiducial residual norms [m], shape (n,).
        n_points: Number of fiducial pairs.
    """

    transform: NDArray[np.float64]
    fre_rmse: float
    residuals: NDArray[np.float64]
    n_points: int

    @property
    def rotation(self) -> NDArray[np.float64]:
        """Rotation R (3, 3)."""
        return self.transform[:3, :3].copy()

    @property
    def translation(self) -> NDArray[np.float64]:
        """Translation t (3,) [m]."""
        return self.transform[:3, 3].copy()

    def apply(self, points: ArrayLike) -> NDArray[np.float64]:
        """Map moving-frame point(s) (3,) or (m, 3) [m] into the fixed frame."""
        p = np.asarray(points, dtype=np.float64)
        return p @ self.transform[:3, :3].T + self.transform[:3, 3]

    def inverse(self) -> NDArray[np.float64]:
        """``T_moving_from_fixed`` (4 x 4)."""
        return invert_transform(self.transform)


@dataclass(frozen=True)
class Markups:
    """Fiducial points read from a 3D Slicer markups file.

    Attributes:
        labels: Point labels, in file order.
        points: Positions (n, 3) [m] in ``convention``.
        convention: "LPS" or "RAS".
        source: The file.
        skipped: Labels of control points without a defined position (not in ``points``).
    """

    labels: tuple[str, ...]
    points: NDArray[np.float64]
    convention: str
    source: str
    skipped: tuple[str, ...] = ()

    def __len__(self) -> int:
        return len(self.labels)

    def point(self, label: str) -> NDArray[np.float64]:
        """Position [m] of the point named ``label``."""
        try:
            return self.points[self.labels.index(label)].copy()
        except ValueError:
            raise ConfigError(
                "markups.label", label, f"unknown; the file has {list(self.labels)}", self.source
            ) from None


def invert_transform(T: ArrayLike) -> NDArray[np.float64]:
    """Inverse of a rigid 4 x 4 transform: ``[R^T, -R^T t; 0, 1]``."""
    M = as_finite_array("transform", T, (4, 4))
    out = np.eye(4)
    out[:3, :3] = M[:3, :3].T
    out[:3, 3] = -M[:3, :3].T @ M[:3, 3]
    return out


def _check_rotations(R: NDArray[np.float64]) -> None:
    err = np.abs(np.einsum("nji,njk->nik", R, R) - np.eye(3)).max(axis=(1, 2))
    bad = np.flatnonzero((err > _ORTHO_TOL) | (np.linalg.det(R) < 0))
    if bad.size:
        i = int(bad[0])
        raise InputError("rotations", "not a proper rotation (R^T R != I or det R < 0)", element=i, value=R[i].tolist())


def pivot_calibration(rotations: ArrayLike, translations: ArrayLike) -> PivotResult:
    """Least-squares pivot calibration of a tool tip.

    Stacks ``[R_i, -I] [p_tip; p_pivot] = -t_i`` for all poses and solves it in
    the least-squares sense (the system has full rank 6 iff the rotations span
    at least two distinct axes of rotation relative to each other).

    Args:
        rotations: Tool-to-tracker rotations (n, 3, 3), n >= 3.
        translations: Tool-to-tracker translations (n, 3) [m].

    Returns:
        :class:`PivotResult` with the tip offset (tool frame), pivot point
        (tracker frame) and RMSE [m].

    Raises:
        InputError: Wrong shapes, non-finite values, or a matrix that is not a rotation.
        RegistrationError: Fewer than 3 poses, or poses without enough rotation
            (e.g. all identical, or all about one axis) to determine the tip.
    """
    R = as_finite_array("rotations", rotations, (None, 3, 3))
    t = as_finite_array("translations", translations, (R.shape[0], 3))
    n = R.shape[0]
    if n < 3:
        raise RegistrationError("pivot calibration needs at least 3 poses", n)
    _check_rotations(R)
    A = np.zeros((3 * n, 6))
    A[:, :3] = R.reshape(3 * n, 3)
    A[:, 3:] = -np.tile(np.eye(3), (n, 1))
    b = -t.reshape(3 * n)
    s = np.linalg.svd(A, compute_uv=False)
    if s[-1] < _DEGENERATE_RTOL * s[0] * 10:
        raise RegistrationError(
            f"the poses do not rotate about the pivot enough to determine the tip (smallest singular value ratio {s[-1] / s[0]:.2e}); "
            "pivot the tool about at least two different axes",
            n,
        )
    x, *_ = np.linalg.lstsq(A, b, rcond=None)
    tip, pivot = x[:3], x[3:]
    res = np.linalg.norm(R @ tip + t - pivot, axis=1)
    return PivotResult(
        tip_offset=tip, pivot_point=pivot, rmse=float(np.sqrt(np.mean(res**2))), residuals=res, n_poses=n
    )


def register_points(moving: ArrayLike, fixed: ArrayLike, *, weights: ArrayLike | None = None) -> RigidRegistration:
    """Paired-point rigid registration by SVD with a reflection guard.

    With centroids ``m_bar``, ``f_bar`` and ``H = sum w_i (m_i - m_bar)(f_i - f_bar)^T = U S V^T``,
    ``R = V diag(1, 1, det(V U^T)) U^T`` and ``t = f_bar - R m_bar`` minimise
    ``sum w_i |R m_i + t - f_i|^2`` over proper rotations (never a reflection).

    Args:
        moving: Points (n, 3) [m] in the moving frame (e.g. image/patient fiducials).
        fixed: The same points (n, 3) [m] in the fixed frame (e.g. tracker).
        weights: Optional non-negative per-point weights (n,).

    Returns:
        :class:`RigidRegistration` with ``T_fixed_from_moving`` and the FRE RMSE.

    Raises:
        InputError: Wrong shapes or non-finite values.
        RegistrationError: Fewer than 3 pairs, or collinear / coincident points.
    """
    m = as_finite_array("moving", moving, (None, 3))
    f = as_finite_array("fixed", fixed, (m.shape[0], 3))
    n = m.shape[0]
    if n < 3:
        raise RegistrationError("paired-point registration needs at least 3 point pairs", n)
    if weights is None:
        w = np.ones(n)
    else:
        w = as_finite_vector("weights", weights, n)
        if np.any(w < 0) or np.count_nonzero(w) < 3:
            raise RegistrationError("weights must be >= 0 with at least 3 positive", n)
    w = w / w.sum()
    for name, pts in (("moving", m), ("fixed", f)):
        c = pts - w @ pts
        s = np.linalg.svd(c * np.sqrt(w)[:, None], compute_uv=False)
        if s[0] == 0 or s[1] < _DEGENERATE_RTOL * s[0]:
            raise RegistrationError(f"the {name} points are collinear or coincident (need 3 non-collinear points)", n)
    m_bar, f_bar = w @ m, w @ f
    H = ((m - m_bar) * w[:, None]).T @ (f - f_bar)
    U, _, Vt = np.linalg.svd(H)
    D = np.diag([1.0, 1.0, float(np.sign(np.linalg.det(Vt.T @ U.T)) or 1.0)])
    Rm = Vt.T @ D @ U.T
    T = np.eye(4)
    T[:3, :3] = Rm
    T[:3, 3] = f_bar - Rm @ m_bar
    res = np.linalg.norm(m @ Rm.T + T[:3, 3] - f, axis=1)
    return RigidRegistration(transform=T, fre_rmse=float(np.sqrt(np.mean(res**2))), residuals=res, n_points=n)


def _flip_lps_ras(p: NDArray[np.float64]) -> NDArray[np.float64]:
    """LPS <-> RAS: negate the first two axes."""
    return p * np.array([-1.0, -1.0, 1.0])


def load_slicer_markups(path: str | Path, *, convention: str | None = None) -> Markups:
    """Read fiducials from a 3D Slicer markups file (``.mrk.json``).

    Reads every markup of the file (normally one point list) and every control
    point with a defined position; positions are converted from the file's
    ``coordinateUnits`` ("mm" by default, or "um"/"m") to metres. The file's
    ``coordinateSystem`` ("LPS", Slicer's default on disk, or "RAS") is kept, or
    converted to ``convention`` when given (LPS <-> RAS negates x and y).

    Raises:
        AnatomyError: The file is missing, not JSON, or lacks/garbles a field
            (the message names the file and the field).
    """
    p = Path(path)
    src = str(p)
    try:
        data: Any = json.loads(p.read_text(encoding="utf-8"))
    except OSError as exc:
        raise AnatomyError(src, "file", f"cannot read ({exc.strerror})") from None
    except json.JSONDecodeError as exc:
        raise AnatomyError(src, "file", f"not valid JSON ({exc})") from None
    if convention is not None and convention not in ("LPS", "RAS"):
        raise ConfigError("convention", convention, "must be 'LPS', 'RAS' or None", src)
    markups = data.get("markups") if isinstance(data, dict) else None
    if not isinstance(markups, list) or not markups:
        raise AnatomyError(src, "markups", "missing or empty list of markups")
    labels: list[str] = []
    points: list[NDArray[np.float64]] = []
    skipped: list[str] = []
    out_conv = convention
    scales = {"mm": 1e-3, "um": 1e-6, "m": 1.0}
    for mi, mk in enumerate(markups):
        if not isinstance(mk, dict):
            raise AnatomyError(src, f"markups[{mi}]", "expected an object")
        system = str(mk.get("coordinateSystem", "LPS")).upper()
        if system not in ("LPS", "RAS"):
            raise AnatomyError(src, f"markups[{mi}].coordinateSystem", f"expected LPS or RAS, got {system!r}")
        units = str(mk.get("coordinateUnits", "mm"))
        if units not in scales:
            raise AnatomyError(src, f"markups[{mi}].coordinateUnits", f"expected one of {list(scales)}, got {units!r}")
        if out_conv is None:
            out_conv = system
        cps = mk.get("controlPoints", [])
        if not isinstance(cps, list):
            raise AnatomyError(src, f"markups[{mi}].controlPoints", "expected a list")
        for ci, cp in enumerate(cps):
            field_name = f"markups[{mi}].controlPoints[{ci}]"
            if not isinstance(cp, dict):
                raise AnatomyError(src, field_name, "expected an object")
            label = str(cp.get("label", cp.get("id", f"{mi}-{ci}")))
            status = cp.get("positionStatus", "defined")
            if status != "defined":
                skipped.append(label)
                continue
            pos = cp.get("position")
            try:
                xyz = np.asarray(pos, dtype=np.float64)
            except (TypeError, ValueError):
                raise AnatomyError(src, f"{field_name}.position", f"not numbers: {pos!r}") from None
            if xyz.shape != (3,) or not np.all(np.isfinite(xyz)):
                raise AnatomyError(src, f"{field_name}.position", f"expected 3 finite numbers, got {pos!r}")
            xyz = xyz * scales[units]
            if system != out_conv:
                xyz = _flip_lps_ras(xyz)
            labels.append(label)
            points.append(xyz)
    if not points:
        raise AnatomyError(src, "controlPoints", f"no control point with a defined position (skipped {skipped})")
    return Markups(tuple(labels), np.array(points), str(out_conv), src, tuple(skipped))


def _rotation_about(axis: NDArray[np.float64], angle: float) -> NDArray[np.float64]:
    """Rodrigues: R = I + sin(a) K + (1 - cos(a)) K^2 for the unit ``axis``."""
    k = axis / np.linalg.norm(axis)
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + np.sin(angle) * K + (1.0 - np.cos(angle)) * (K @ K)


def rms_displacement(T_a: ArrayLike, T_b: ArrayLike, *, centre: ArrayLike, radius: float) -> float:
    """RMS distance [m] between ``T_a p`` and ``T_b p`` over a uniform ball of points p.

    With ``E = T_b^{-1} T_a = (R, t)`` and the ball of radius rho about ``c``:
    ``RMS^2 = 4 (1 - cos theta) rho^2 / 5 + |(R - I) c + t|^2``, theta the angle of R
    (the mean of ``|(R - I) u|^2`` over the ball is ``tr(2I - R - R^T) rho^2 / 5``).
    The ball is in the *source* frame of the transforms (the frame p lives in).
    """
    A = as_finite_array("T_a", T_a, (4, 4))
    B = as_finite_array("T_b", T_b, (4, 4))
    c = as_finite_vector("centre", centre, 3)
    rho = check_positive("radius", radius, allow_zero=True)
    E = invert_transform(B) @ A
    R, t = E[:3, :3], E[:3, 3]
    mean_disp = (R - np.eye(3)) @ c + t
    rot_term = float(np.trace(2 * np.eye(3) - R - R.T)) * rho**2 / 5.0
    return float(np.sqrt(max(rot_term, 0.0) + mean_disp @ mean_disp))


def perturbed_registration(
    rng: np.random.Generator,
    rms_error: float,
    *,
    base: ArrayLike | None = None,
    centre: ArrayLike = (0.0, 0.0, 0.0),
    radius: float = 10e-3,
    rotation_share: float = 0.5,
) -> NDArray[np.float64]:
    """A registration ``T_err @ base`` whose RMS error over a target region is ``rms_error``.

    ``T_err`` rotates by theta about a random axis through ``centre`` and then
    translates by tau in a random direction, with
    ``4 (1 - cos theta) rho^2 / 5 = share * e^2`` and ``|tau|^2 = (1 - share) e^2``,
    so that :func:`rms_displacement` of the result against ``base`` over the
    ball (``centre``, ``radius`` = rho) is exactly ``rms_error`` = e.

    Args:
        rng: Seeded generator (``numpy.random.default_rng(seed)``).
        rms_error: Target RMS error e [m] (e.g. 0.5e-3).
        base: The true transform (4 x 4, e.g. ``T_patient_from_base``); identity by default.
        centre: Centre of the target region [m], in the frame the transform maps *to*.
        radius: Radius of the target region [m] (default 10 mm).
        rotation_share: Share of e^2 due to rotation, in [0, 1] (default 0.5).

    Raises:
        ConfigError: A parameter is out of range (e.g. a rotation share that
            needs more than 180 degrees for the given radius).
    """
    e = check_positive("rms_error", rms_error, allow_zero=True)
    rho = check_positive("radius", radius, allow_zero=True)
    share = check_positive("rotation_share", rotation_share, allow_zero=True)
    if share > 1:
        raise ConfigError("rotation_share", rotation_share, "must be in [0, 1]")
    B = np.eye(4) if base is None else as_finite_array("base", base, (4, 4))
    c = as_finite_vector("centre", centre, 3)
    if rho == 0 and share > 0:
        share = 0.0
    theta = 0.0
    if share > 0:
        cos_theta = 1.0 - 5.0 * share * e**2 / (4.0 * rho**2)
        if cos_theta < -1.0:
            raise ConfigError("rotation_share", rotation_share, f"needs more than 180 deg over radius {rho} m")
        theta = float(np.arccos(cos_theta))
    axis = rng.normal(size=3)
    direction = rng.normal(size=3)
    R = _rotation_about(axis, theta)
    tau = direction / np.linalg.norm(direction) * e * np.sqrt(1.0 - share)
    T_err = np.eye(4)
    T_err[:3, :3] = R
    T_err[:3, 3] = c - R @ c + tau  # rotate about the centre, then translate
    return T_err @ B
