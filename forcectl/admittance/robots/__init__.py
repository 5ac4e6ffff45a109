"""Robot files: the bundled REMS-like URDF and the example-robot-data lookup.

The REMS-like URDF ships inside the package (``rems.urdf``, located with
:mod:`importlib.resources`). Robots from ``example-robot-data`` are found from
the installed distribution's file list (``importlib.metadata``), never from a
hard-coded path.
"""

from __future__ import annotations

import importlib.metadata
import importlib.resources
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from ...errors import ModelError

__all__ = [
    "EXAMPLE_ROBOTS",
    "REMS_SENSOR_FRAME",
    "REMS_TOOL_FRAME",
    "ExampleRobot",
    "example_robot",
    "rems_urdf_path",
]

REMS_TOOL_FRAME = "tool_tip"
REMS_SENSOR_FRAME = "wrist_sensor"
_DISTRIBUTION = "example-robot-data"


@dataclass(frozen=True)
class ExampleRobot:
    """How to load one example-robot-data robot.

    Attributes:
        name: Short name ("panda", "ur5").
        relative_urdf: URDF path below the package's ``robots/`` folder.
        tool_frame: Default tool frame.
        locked_joints: Joints fixed at their neutral value (e.g. gripper fingers).
        q_neutral: Neutral configuration of the reduced model [rad].
    """

    name: str
    relative_urdf: str
    tool_frame: str
    locked_joints: tuple[str, ...]
    q_neutral: tuple[float, ...]


@dataclass(frozen=True)
class ResolvedRobot(ExampleRobot):
    """An :class:`ExampleRobot` with the URDF located on disk."""

    urdf: Path = Path()


EXAMPLE_ROBOTS: dict[str, ExampleRobot] = {
    # Franka Emika Panda: the classic "ready" pose, far from singularities.
    "panda": ExampleRobot(
        "panda",
        "panda_description/urdf/panda.urdf",
        "panda_hand",
        ("panda_finger_joint1", "panda_finger_joint2"),
        (0.0, -0.785398, 0.0, -2.356194, 0.0, 1.570796, 0.785398),
    ),
    # Universal Robots UR5: elbow up, wrist pointing down.
    "ur5": ExampleRobot(
        "ur5",
        "ur_description/urdf/ur5_robot.urdf",
        "tool0",
        (),
        (0.0, -1.570796, 1.570796, -1.570796, -1.570796, 0.0),
    ),
}
"""The example robots of ``example-robot-data`` a :class:`~forcectl.admittance.RobotModel` can load by name."""


@contextmanager
def rems_urdf_path() -> Iterator[Path]:
    """Context manager yielding a filesystem path of the bundled ``rems.urdf``."""
    resource = importlib.resources.files(__name__).joinpath("rems.urdf")
    with importlib.resources.as_file(resource) as path:
        yield Path(path)


def _robots_root() -> Path:
    """The ``robots/`` folder of the installed example-robot-data distribution."""
    try:
        dist = importlib.metadata.distribution(_DISTRIBUTION)
    except importlib.metadata.PackageNotFoundError:
        raise ModelError(_DISTRIBUTION, "package not installed (pip install example-robot-data)") from None
    marker = "share/example-robot-data/robots/"
    for f in dist.files or ():
        s = str(f).replace("\\", "/")
        if marker in s:
            root = s[: s.index(marker) + len(marker)]
            return Path(str(dist.locate_file(root)))
    raise ModelError(_DISTRIBUTION, f"no files under '{marker}' in the installed distribution")


def example_robot(name: str) -> ResolvedRobot:
    """Look up a known example-robot-data robot and locate its URDF.

    Raises:
        ModelError: unknown name (lists the known ones) or missing files.
    """
    if name not in EXAMPLE_ROBOTS:
        raise ModelError(str(name), f"unknown example-robot-data robot; known robots: {sorted(EXAMPLE_ROBOTS)}")
    spec = EXAMPLE_ROBOTS[name]
    urdf = _robots_root() / spec.relative_urdf
    if not urdf.is_file():
        raise ModelError(f"example-robot-data:{name}", f"URDF not found at {urdf}")
    return ResolvedRobot(spec.name, spec.relative_urdf, spec.tool_frame, spec.locked_joints, spec.q_neutral, urdf)
