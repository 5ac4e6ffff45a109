"""Per-axis filters of the force estimator: a steady-state Kalman filter, a low-pass, none.

Every filter runs ``n`` independent axes on the sensor's sample grid (period
``dt``) and follows one small :class:`Filter` protocol: ``update(z, steps)``
folds in a sample that came ``steps`` periods after the previous one,
``extrapolate(tau)`` gives the value ``tau`` seconds after the newest sample,
``reset(z)`` restarts.

* :class:`SteadyStateKalman` (``"kalman"``): a constant-velocity Kalman
  filter, state ``[x, x']``, ``F = [[1, T], [0, 1]]``, ``H = [1, 0]``, white
  acceleration noise ``Q`` (:func:`white_noise_q`: filterpy's
  ``Q_discrete_white_noise(2, T, var=process_std^2)``, the same numbers) and ``R = noise_std^2``. Its gain is computed once
  from the discrete algebraic Riccati equation (:func:`kalman_design`: the limit
  of filterpy's ``predict()+update()``), so a sample costs
  ``x <- F^k x; x <- x + K (z - H x)`` (:func:`kalman_step`, a compiled kernel
  that other kernels call). It tracks ramps without lag.
* :class:`LowPass` (``"lowpass"``): ``y <- y + a (z - y)``,
  ``a = 1 - exp(-2 pi cutoff_hz T)``; ramp lag ``T (1 - a) / a``.
* :class:`Passthrough` (``"none"``): the latest sample as is.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any, Literal, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._checks import check_positive
from .._jit import njit
from ..errors import ConfigError

__all__ = [
    "Filter",
    "FilterKind",
    "LowPass",
    "Passthrough",
    "SteadyStateKalman",
    "kalman_design",
    "kalman_step",
    "make_filter",
    "white_noise_q",
]

FilterKind = Literal["kalman", "lowpass", "none"]


class Filter(Protocol):
    """What the estimator needs of a filter of ``n`` axes."""

    n: int
    initialised: bool

    @property
    def value(self) -> NDArray[np.float64]:
        """The filtered value per axis at the newest sample (a view)."""
        ...

    def reset(self, z: NDArray[np.float64] | None = None) -> None:
        """Restart at ``z`` (rate 0), or uninitialised when None."""
        ...

    def update(self, z: NDArray[np.float64], steps: int = 1) -> None:
        """Fold in the sample ``z`` (n,), ``steps`` >= 1 sample periods after the previous one."""
        ...

    def extrapolate(self, tau: float) -> NDArray[np.float64]:
        """The value ``tau`` [s] after the newest sample (a new array)."""
        ...


@njit
def kalman_step(X: NDArray[np.float64], K: NDArray[np.float64], dt: float, z: NDArray[np.float64], steps: int) -> None:
    """One steady-state constant-velocity Kalman step for n axes, in place on ``X = [x_1..x_n, x'_1..x'_n]``.

    ``K`` is the gain, flat ``[k0_1..k0_n, k1_1..k1_n]``. ``steps >= 1``: predict
    ``steps`` periods ``dt``, correct with ``z`` (n,):
    ``x <- (1 - k0) (x + h x') + k0 z``, ``x' <- -k1 x + (1 - k1 h) x' + k1 z``
    with ``h = steps dt`` (the rows of ``X <- A_k X + B z``).
    ``steps < 0``: restart at ``z`` with zero rate.
    """
    n = z.shape[0]
    if steps < 0:
        for i in range(n):
            X[i] = z[i]
            X[n + i] = 0.0
        return
    h = steps * dt
    for i in range(n):
        k0 = K[i]
        k1 = K[n + i]
        x = X[i]
        v = X[n + i]
        X[i] = ((1.0 - k0) * x + ((1.0 - k0) * h) * v) + k0 * z[i]
        X[n + i] = (-k1 * x + (1.0 - k1 * h) * v) + k1 * z[i]


def white_noise_q(dt: float, var: float) -> NDArray[np.float64]:
    """The process covariance of one constant-velocity axis under white acceleration noise.

    ``var * [[T^4/4, T^3/2], [T^3/2, T^2]]``, computed with the operations of
    filterpy's ``Q_discrete_white_noise(dim=2, dt=T, var=var)`` in their order, so
    the two agree to the last bit (tested); filterpy itself is not imported: its
    ``filterpy.common`` loads ``scipy.stats``, which a session does not need.

    Args:
        dt: Sample period T [s].
        var: Variance of the white acceleration noise [(signal unit / s^2)^2].

    Returns:
        The (2, 2) covariance [signal unit^2, signal unit^2 / s, signal unit^2 / s^2].
    """
    return np.array([[0.25 * dt**4, 0.5 * dt**3], [0.5 * dt**3, dt**2]], dtype=np.float64) * var


def kalman_design(
    dt: float, noise_std: float, process_std: float
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Design the constant-velocity filter of one axis with filterpy's matrices.

    Args:
        dt: Sample period T [s].
        noise_std: Measurement noise standard deviation [signal unit].
        process_std: Standard deviation of the white acceleration noise
            [signal unit / s^2] (filterpy ``Q_discrete_white_noise(2, dt, var=process_std^2)``).

    Returns:
        ``(F, Q, K, P)``: transition, process covariance, steady-state gain
        (2,) and the steady-state *prior* covariance (2, 2), from the DARE
        ``P = F P F^T - F P H^T (H P H^T + R)^-1 H P F^T + Q``.
    """
    import scipy.linalg  # here, not at import: only a filter's design needs it

    F = np.array([[1.0, dt], [0.0, 1.0]])
    H = np.array([[1.0, 0.0]])
    Q = white_noise_q(dt, process_std**2)
    R = np.array([[noise_std**2]])
    P = scipy.linalg.solve_discrete_are(F.T, H.T, Q, R)
    K = (P @ H.T / (H @ P @ H.T + R)).ravel()
    return F, Q, K, P


class SteadyStateKalman:
    """Constant-velocity Kalman filters for ``n`` independent axes, in steady state.

    The state is stacked as ``X = [x_1..x_n, x'_1..x'_n]``. One sample ``z``
    (n,), k sample periods after the previous one, costs two matrix-vector
    products: ``X <- A_k X + B z`` with ``A_k = (I - K H) F^k`` and ``B = K``
    arranged block-diagonally (``F^k = [[1, kT], [0, 1]]`` per axis).

    Args:
        dt: Sample period [s].
        noise_std: Measurement noise per axis (scalar or (n,)).
        process_std: White acceleration noise per axis (scalar or (n,)).
        n: Number of axes.
    """

    def __init__(self, dt: float, noise_std: ArrayLike, process_std: ArrayLike, n: int):
        self.dt = check_positive("dt", dt)
        self.n = int(n)
        r = np.broadcast_to(np.asarray(noise_std, dtype=np.float64), (self.n,))
        q = np.broadcast_to(np.asarray(process_std, dtype=np.float64), (self.n,))
        if np.any(r <= 0) or not np.all(np.isfinite(r)):
            raise ConfigError("noise_std", noise_std, "must be finite and > 0 for a Kalman filter")
        if np.any(q <= 0) or not np.all(np.isfinite(q)):
            raise ConfigError("process_std", process_std, "must be finite and > 0")
        self.K = np.empty((2, self.n))
        self.P_prior = np.empty((self.n, 2, 2))
        cache: dict[tuple[float, float], tuple[NDArray[np.float64], NDArray[np.float64]]] = {}
        for i in range(self.n):
            key = (float(r[i]), float(q[i]))
            if key not in cache:
                _, _, K, P = kalman_design(self.dt, key[0], key[1])
                cache[key] = (K, P)
            self.K[:, i], self.P_prior[i] = cache[key]
        self.F = np.array([[1.0, self.dt], [0.0, 1.0]])
        n2 = self.n
        self.B = np.zeros((2 * n2, n2))
        self.B[:n2] = np.diag(self.K[0])
        self.B[n2:] = np.diag(self.K[1])
        # the matrix form X <- A_k X + B z (transition(), its cache _A, and B) is the reference the
        # tests check kalman_step against; the filter itself steps with kalman_step on the gains _K
        self._A: dict[int, NDArray[np.float64]] = {}
        self._gains = np.ascontiguousarray(self.K.ravel())  # [k0_1..k0_n, k1_1..k1_n], kalman_step's layout
        # the state X lives in row 0 of _store (its own (1, 2n) array), or in the field _field of
        # a 1-element record array that another object owns too (keep_state_in)
        self._store: NDArray[Any] = np.zeros((1, 2 * n2))
        self._field: str | None = None
        self.initialised = False

    @property
    def X(self) -> NDArray[np.float64]:
        """The state ``[x_1..x_n, x'_1..x'_n]`` (2n,), a view that the steps update in place."""
        field = self._field
        return self._store[0] if field is None else self._store[field][0]

    @X.setter
    def X(self, value: ArrayLike) -> None:
        self.X[:] = value

    def keep_state_in(self, record: NDArray[Any], field: str) -> None:
        """Keep the state in ``record[field][0]`` from now on (its current values carried over).

        ``record`` is a 1-element structured array whose ``field`` is (2n,) float64; a
        compiled caller that steps the state inside its own record then shares it
        with the filter's methods. The filter holds the record itself, not a view of
        it: a deep copy or a pickle of an object that holds both the record and the
        filter copies the record once, so the copy's filter keeps its state in the
        copy's record with nothing to re-point.
        """
        fields: Mapping[str, Any] = record.dtype.fields or {}
        kind = fields[field][0] if field in fields else None
        if record.shape != (1,) or kind is None or kind.shape != (2 * self.n,) or kind.base != np.float64:
            want = f"a 1-element record array with a ({2 * self.n},) float64 field {field!r}"
            raise ConfigError("record", f"shape {record.shape}, dtype {record.dtype}", f"must be {want}")
        record[field][0] = self.X
        self._store, self._field = record, field

    def transition(self, steps: int) -> NDArray[np.float64]:
        """``A_k = (I - K H) F^k`` for all axes (2n, 2n), cached per k."""
        A = self._A.get(steps)
        if A is None:
            n = self.n
            k0, k1 = self.K
            h = steps * self.dt
            A = np.zeros((2 * n, 2 * n))
            A[:n, :n] = np.diag(1.0 - k0)
            A[:n, n:] = np.diag((1.0 - k0) * h)
            A[n:, :n] = np.diag(-k1)
            A[n:, n:] = np.diag(1.0 - k1 * h)
            if len(self._A) < 64:
                self._A[steps] = A
        return A

    @property
    def gains(self) -> NDArray[np.float64]:
        """The steady-state gains flat, ``[k0_1..k0_n, k1_1..k1_n]`` (the layout :func:`kalman_step` takes; a copy)."""
        return self._gains.copy()

    @property
    def value(self) -> NDArray[np.float64]:
        """Filtered value per axis (a view; do not modify)."""
        return self.X[: self.n]

    @property
    def rate(self) -> NDArray[np.float64]:
        """Estimated rate per axis [unit/s] (a view)."""
        return self.X[self.n :]

    def reset(self, z: NDArray[np.float64] | None = None) -> None:
        """Restart the filter at ``z`` (rate 0), or uninitialised when None (in place on ``X``)."""
        self.X[:] = 0.0
        if z is not None:
            self.X[: self.n] = z
        self.initialised = z is not None

    def update(self, z: NDArray[np.float64], steps: int = 1) -> None:
        """Predict ``steps`` sample periods (>= 1), then correct with measurement ``z`` (n,) (:func:`kalman_step`)."""
        if not self.initialised:
            self.reset(z)
            return
        zz = np.ascontiguousarray(z, dtype=np.float64)
        kalman_step(self.X, self._gains, self.dt, zz, int(steps))

    def extrapolate(self, tau: float) -> NDArray[np.float64]:
        """Value predicted ``tau`` seconds after the last sample (new array)."""
        n = self.n
        return self.X[:n] + tau * self.X[n:]

    def posterior_std(self) -> NDArray[np.float64]:
        """Steady-state standard deviation of the value estimate per axis (``sqrt((1 - K_0) P_00)``)."""
        return np.asarray(np.sqrt((1.0 - self.K[0]) * self.P_prior[:, 0, 0]))

    def frequency_response(self, f_hz: ArrayLike, axis: int = 0) -> NDArray[np.complex128]:
        """Transfer function from measurement to value estimate at the sample instants.

        ``x_k = A x_{k-1} + K z_k`` with ``A = (I - K H) F``, so
        ``H(e^{jwT}) = H (I - A e^{-jwT})^-1 K``.
        """
        f = np.atleast_1d(np.asarray(f_hz, dtype=np.float64))
        K = self.K[:, axis]
        A = (np.eye(2) - np.outer(K, [1.0, 0.0])) @ self.F
        out = np.empty(f.shape, dtype=np.complex128)
        for i, fi in enumerate(f):
            zinv = np.exp(-2j * math.pi * fi * self.dt)
            x = np.linalg.solve(np.eye(2) - A * zinv, K.astype(np.complex128))
            out[i] = x[0]
        return out


class LowPass:
    """First-order low-pass filters for ``n`` axes: ``y <- y + a (z - y)``.

    Args:
        dt: Sample period [s].
        cutoff_hz: -3 dB frequency of the continuous prototype [Hz];
            ``a = 1 - exp(-2 pi cutoff_hz dt)``.
        n: Number of axes.
    """

    def __init__(self, dt: float, cutoff_hz: float, n: int):
        self.dt = check_positive("dt", dt)
        self.cutoff_hz = check_positive("cutoff_hz", cutoff_hz)
        self.n = int(n)
        self.alpha = 1.0 - math.exp(-2.0 * math.pi * self.cutoff_hz * self.dt)
        self.y = np.zeros(self.n)
        self.initialised = False

    @property
    def value(self) -> NDArray[np.float64]:
        """Filtered value (a view)."""
        return self.y

    @property
    def ramp_lag_s(self) -> float:
        """Steady-state delay of a ramp: ``T (1 - a) / a`` [s]."""
        return self.dt * (1.0 - self.alpha) / self.alpha

    def reset(self, z: NDArray[np.float64] | None = None) -> None:
        """Restart at ``z`` (or uninitialised)."""
        self.y[:] = 0.0 if z is None else z
        self.initialised = z is not None

    def update(self, z: NDArray[np.float64], steps: int = 1) -> None:
        """Fold in measurement ``z``; a gap of ``steps`` periods uses ``1 - (1 - a)^steps``."""
        if not self.initialised:
            self.reset(z)
            return
        a = self.alpha if steps == 1 else 1.0 - (1.0 - self.alpha) ** steps
        self.y += a * (z - self.y)

    def extrapolate(self, tau: float) -> NDArray[np.float64]:
        """The held value (a low-pass does not predict), a new array."""
        return self.y.copy()

    def frequency_response(self, f_hz: ArrayLike, axis: int = 0) -> NDArray[np.complex128]:
        """``a / (1 - (1 - a) e^{-jwT})`` at the sample instants."""
        f = np.atleast_1d(np.asarray(f_hz, dtype=np.float64))
        zinv = np.exp(-2j * math.pi * f * self.dt)
        return np.asarray(self.alpha / (1.0 - (1.0 - self.alpha) * zinv), dtype=np.complex128)


class Passthrough:
    """No filtering: the latest sample as is, for ``n`` axes.

    Args:
        n: Number of axes.
    """

    def __init__(self, n: int):
        self.n = int(n)
        self.y = np.zeros(self.n)
        self.initialised = False

    @property
    def value(self) -> NDArray[np.float64]:
        """The latest sample (a view)."""
        return self.y

    def reset(self, z: NDArray[np.float64] | None = None) -> None:
        """Restart at ``z`` (or uninitialised)."""
        self.y[:] = 0.0 if z is None else z
        self.initialised = z is not None

    def update(self, z: NDArray[np.float64], steps: int = 1) -> None:
        """Take ``z`` as the value (``steps`` is ignored)."""
        self.y[:] = z
        self.initialised = True

    def extrapolate(self, tau: float) -> NDArray[np.float64]:
        """The held value, a new array."""
        return self.y.copy()


def make_filter(kind: FilterKind, dt: float, noise: ArrayLike, process: ArrayLike, cutoff_hz: float, n: int) -> Filter:
    """The filter of one kind for ``n`` axes sampled every ``dt`` [s].

    Args:
        kind: ``"kalman"`` (:class:`SteadyStateKalman` designed from ``noise``
            and ``process``), ``"lowpass"`` (:class:`LowPass` at ``cutoff_hz``)
            or ``"none"`` (:class:`Passthrough`).
        dt: Sample period [s].
        noise: Measurement noise per axis (Kalman only) [signal unit].
        process: White acceleration noise per axis (Kalman only) [signal unit / s^2].
        cutoff_hz: Low-pass cutoff [Hz] (low-pass only).
        n: Number of axes.

    Raises:
        ConfigError: An unknown kind, or invalid filter parameters.
    """
    if kind == "kalman":
        return SteadyStateKalman(dt, noise, process, n)
    if kind == "lowpass":
        return LowPass(dt, cutoff_hz, n)
    if kind == "none":
        return Passthrough(n)
    raise ConfigError("filter", kind, "expected 'kalman', 'lowpass' or 'none'")
