"""The scene's quaternion of a rotation matrix: the Python-float version gives numpy's bits."""

import math

import numpy as np

from forcectl.io.scene import _quat_from_matrix


def _numpy_reference(R):
    """The earlier implementation on numpy scalars (Shepperd's method)."""
    tr = float(np.trace(R))
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        w, x, y, z = 0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s
    else:
        i = int(np.argmax(np.diag(R)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = math.sqrt(1.0 + R[i, i] - R[j, j] - R[k, k]) * 2
        q = [0.0, 0.0, 0.0]
        q[i] = 0.25 * s
        q[j] = (R[j, i] + R[i, j]) / s
        q[k] = (R[k, i] + R[i, k]) / s
        w = (R[k, j] - R[j, k]) / s
        x, y, z = q
    n = math.sqrt(w * w + x * x + y * y + z * z)
    return (float(x / n), float(y / n), float(z / n), float(w / n))


def _bits(q):
    return np.array(q, dtype=np.float64).view(np.uint64).tolist()


def test_quaternion_bits_equal_the_numpy_version():
    rng = np.random.default_rng(11)
    mats = [np.eye(3), np.diag([1.0, -1.0, -1.0]), np.diag([-1.0, 1.0, -1.0]), np.diag([-1.0, -1.0, 1.0])]
    mats += [-np.eye(3), np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])]
    mats += [np.array([[-0.0, 1.0, 0.0], [1.0, -0.0, 0.0], [0.0, 0.0, -1.0]])]  # 180 degrees, a tie on the diagonal
    for _ in range(3000):
        Q, _ = np.linalg.qr(rng.standard_normal((3, 3)))
        mats.append(Q * np.sign(np.linalg.det(Q)))
        a = rng.uniform(-np.pi, np.pi)  # near 180 degrees about an axis: the trace <= 0 branch
        c, s = math.cos(np.pi - 1e-3 * a), math.sin(np.pi - 1e-3 * a)
        mats.append(np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])[rng.permutation(3)][:, rng.permutation(3)])
    branches = set()
    for R in mats:
        branches.add(float(np.trace(R)) > 0)
        assert _bits(_quat_from_matrix(R)) == _bits(_numpy_reference(R))
    assert branches == {True, False}
