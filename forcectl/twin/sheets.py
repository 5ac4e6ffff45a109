"""Extended curved sheets of tissue under a flat bone surface: the sinus and the tegmen of the drawn anatomies.

A tube has one shallowest point; the sigmoid sinus and the middle-fossa dura
(tegmen) of a real temporal bone are *sheets*: the bone over them is thin over an
area of many square millimetres, which is what a surgeon skeletonises. A
:class:`Sheet` is a layer of constant ``thickness`` whose upper face lies at the
depth (below the bone surface, phantom frame of :mod:`forcectl.twin.phantom`)

    d(x, y) = cover + sum over the four half-axes of (slope * u + curvature * u^2),

with ``u = max(x - x0, 0)``, ``max(x0 - x, 0)``, ``max(y - y0, 0)``, ``max(y0 - y, 0)``,
over a lateral rectangle ``region``. Every slope and curvature is >= 0, so the
sheet is shallowest at its apex ``(x0, y0)``, where the bone over it is exactly
``cover``, and deepens away from it: a tilt is a slope on one half-axis, a sheet
curving away from the surface is a curvature.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from .._checks import check_positive
from ..errors import ConfigError

__all__ = ["Sheet", "sheet_mask"]


@dataclass(frozen=True)
class Sheet:
    """One sheet (module docstring); lengths in metres.

    Attributes:
        region: ((x_lo, x_hi), (y_lo, y_hi)) of the sheet's lateral extent [m].
        apex: (x0, y0), the shallowest point [m]; inside ``region``.
        cover: Bone over the apex [m] (surface to the sheet's upper face).
        thickness: Thickness of the sheet along z [m].
        slope: Depth gained per metre along -x, +x, -y, +y from the apex (>= 0).
        curvature: Depth gained per metre squared along -x, +x, -y, +y [1/m] (>= 0).
    """

    region: tuple[tuple[float, float], tuple[float, float]]
    apex: tuple[float, float]
    cover: float
    thickness: float
    slope: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    curvature: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        (x_lo, x_hi), (y_lo, y_hi) = ((float(a), float(b)) for a, b in self.region)
        if not (x_lo < x_hi and y_lo < y_hi):
            raise ConfigError("sheet.region", self.region, "expected ((x_lo, x_hi), (y_lo, y_hi)) with lo < hi")
        x0, y0 = (float(v) for v in self.apex)
        if not (x_lo <= x0 <= x_hi and y_lo <= y0 <= y_hi):
            raise ConfigError("sheet.apex", self.apex, f"must lie inside the region {self.region}")
        check_positive("sheet.cover", self.cover, allow_zero=True)
        check_positive("sheet.thickness", self.thickness)
        for name in ("slope", "curvature"):
            v = tuple(float(x) for x in getattr(self, name))
            if len(v) != 4 or any(not np.isfinite(x) or x < 0 for x in v):
                raise ConfigError(
                    f"sheet.{name}", getattr(self, name), "expected 4 finite values >= 0 (-x, +x, -y, +y)"
                )
            object.__setattr__(self, name, v)
        object.__setattr__(self, "region", ((x_lo, x_hi), (y_lo, y_hi)))
        object.__setattr__(self, "apex", (x0, y0))

    def depth(self, x: NDArray[np.float64], y: NDArray[np.float64]) -> NDArray[np.float64]:
        """Depth [m] of the upper face at lateral positions ``x`` (ni,) and ``y`` (nj,): shape (ni, nj)."""
        x0, y0 = self.apex
        s, c = self.slope, self.curvature
        xm, xp = np.maximum(x0 - x, 0.0), np.maximum(x - x0, 0.0)
        ym, yp = np.maximum(y0 - y, 0.0), np.maximum(y - y0, 0.0)
        dx = s[0] * xm + c[0] * xm**2 + s[1] * xp + c[1] * xp**2
        dy = s[2] * ym + c[2] * ym**2 + s[3] * yp + c[3] * yp**2
        return np.asarray(self.cover + dx[:, None] + dy[None, :], dtype=np.float64)


def sheet_mask(
    sheet: Sheet, x: NDArray[np.float64], y: NDArray[np.float64], z: NDArray[np.float64], surface_z: float
) -> NDArray[np.bool_]:
    """Voxels (centres on the axes ``x``, ``y``, ``z`` [m]) inside ``sheet`` under the surface ``z = surface_z``."""
    (x_lo, x_hi), (y_lo, y_hi) = sheet.region
    inx = (x >= x_lo) & (x <= x_hi)
    iny = (y >= y_lo) & (y <= y_hi)
    top = sheet.depth(x, y)[:, :, None]
    below = surface_z - z[None, None, :]  # depth of each voxel centre under the surface
    inside = (below >= top) & (below <= top + sheet.thickness)
    return np.asarray(inside & inx[:, None, None] & iny[None, :, None], dtype=bool)
