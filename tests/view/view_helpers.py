"""Helpers of the view tests: a free port and a synthetic session on the phantom."""

import socket

import numpy as np

from forcectl.io import SessionRecorder


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def write_session(path, anatomy, n=1000, *, bone=None, robot=None, q=None, meshes=None):
    """2 s at 500 Hz: the tip goes down into the bone near the centre; sigma and the forces vary every tick."""
    lo, hi = anatomy.bounds()
    c = (lo + hi) / 2
    t = np.arange(n) * 0.002
    depth = np.clip(t - 0.4, 0, None) * 2.5e-3
    tip = np.stack([c[0] + 1e-3 * np.sin(3 * t), c[1] + 1e-3 * np.cos(3 * t), hi[2] - 1e-3 - depth], axis=1)
    force = np.where(t > 0.4, 0.9 + 0.6 * np.sin(5 * t) ** 2, 0.0)
    sigma = np.where(force < 0.3, 1.7, 0.3 + 0.4 * np.cos(7 * t) ** 2)
    meta = {"anatomy": anatomy.source, "burr_radius_m": 1e-3, "T_base_from_patient": np.eye(4).tolist(), "assist": True}
    extra = {} if q is None else {"q": q}
    with SessionRecorder(path, meta, bone=bone, robot=robot, meshes=meshes) as rec:
        for i in range(n):
            F_T = np.array([0.1, -0.2, -1.0]) * force[i]
            rec.write_tick(
                {
                    "t": float(t[i]),
                    "F_H": np.array([0.2, 0.1, -1.5, 0, 0, 0]) * (force[i] + 0.2),
                    "F_T": F_T,
                    "force_norm": float(np.linalg.norm(F_T)),
                    "sigma": float(sigma[i]),
                    "regime": "free" if force[i] < 0.3 else "contact",
                    "operating": "cortical_bone" if force[i] >= 0.3 else None,
                    "U": 1.3,
                    "drill_on": True,
                    "fault": "",
                    "tip_patient": tip[i],
                    **extra,
                }
            )
    return path
