"""The session as Foxglove's well-known 3D schemas, written beside the ticks of a recording.

Channels (protobuf, schemas from Foxglove's published ``foxglove`` package as
compiled in ``foxglove-schemas-protobuf``):

* ``/forcectl/tf`` (``foxglove.FrameTransform``): ``base -> patient`` (the
  registration, from the metadata ``T_base_from_patient``; once at the start)
  and ``patient -> tool_tip`` (the tip position, at ``scene_rate_hz``).
* ``/forcectl/scene/anatomy`` (``foxglove.SceneUpdate``): one triangle-list
  entity per structure in frame ``patient`` (marching cubes of the label
  volume, one colour per structure, critical ones translucent); at the start,
  then, while the bone is drilled, the re-meshed tiles of the bone (entities of
  the same id replace the old ones; tiles drilled away are deleted).
* ``/forcectl/scene/tool`` (``foxglove.SceneUpdate``), in frame ``tool_tip``: the
  burr (a sphere of the metadata's ``burr_radius_m``), the shaft (a cylinder
  along the tool's +z axis, from the burr towards the handle), the tool-tissue force F_T (red) and the
  hand force (force part of F_H, blue) as arrows at the tip [``arrow_m_per_N``
  metres per newton], and a text with sigma, the regime and the operating
  structure; at ``scene_rate_hz``.
* ``/forcectl/log`` (``foxglove.Log``): every event, for Foxglove's Log panel.

Forces are recorded in base axes. The ``tool_tip`` frame is the tool's own
(``R_base_from_tool`` from the recorded joint positions ``q_0..`` through a
robot model's ``tool_pose``, when the recorder is given one; else the base
axes, the REMS's drill pointing down -z), placed at the recorded tip. The
tool needs the tick columns ``tip_patient_0..2`` [m] (or ``tip_0..2``, taken
as patient frame), ``F_T_0..2`` and ``F_H_0..2`` [N].
"""

from __future__ import annotations

import math
from bisect import bisect_left
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from operator import itemgetter
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ._mcap import MessageBlock
from .toolwire import ToolWire

TF_TOPIC = "/forcectl/tf"
ANATOMY_TOPIC = "/forcectl/scene/anatomy"
TOOL_TOPIC = "/forcectl/scene/tool"
LOG_TOPIC = "/forcectl/log"


@dataclass(frozen=True)
class StructureMesh:
    """The surface of one structure.

    Attributes:
        name: Structure name.
        vertices: (m, 3) vertex positions, patient frame [m].
        faces: (k, 3) vertex indices of the triangles.
        rgba: Colour, components in 0..1.
        critical: True for structures that must not be drilled.
    """

    name: str
    vertices: NDArray[np.float64]
    faces: NDArray[np.int64]
    rgba: tuple[float, float, float, float]
    critical: bool


def descriptor_set(message_cls: Any) -> bytes:
    """Serialised ``FileDescriptorSet`` of a protobuf message class and all its dependencies."""
    from google.protobuf import descriptor_pb2

    out = descriptor_pb2.FileDescriptorSet()
    seen: set[str] = set()

    def add(fd: Any) -> None:
        if fd.name in seen:
            return
        seen.add(fd.name)
        for dep in fd.dependencies:
            add(dep)
        proto = descriptor_pb2.FileDescriptorProto()
        fd.CopyToProto(proto)
        out.file.append(proto)

    add(message_cls.DESCRIPTOR.file)
    return out.SerializeToString()


def quaternion_from_x(direction: Sequence[float]) -> tuple[float, float, float, float]:
    """Unit quaternion (x, y, z, w) rotating the +x axis onto ``direction`` (any length > 0)."""
    dx, dy, dz = direction
    dx, dy, dz = float(dx), float(dy), float(dz)
    n = math.sqrt(dx * dx + dy * dy + dz * dz)
    c = dx / n
    if c < -1 + 1e-12:
        return (0.0, 0.0, 1.0, 0.0)
    # half-way quaternion: axis x cross d, w = 1 + cos
    qx, qy, qz, qw = 0.0, -dz / n, dy / n, 1.0 + c
    m = math.sqrt(qy * qy + qz * qz + qw * qw)
    return (qx, qy / m, qz / m, qw / m)


class SceneWriter:
    """Encode the Foxglove scene messages of a recording (see the module docstring).

    Args:
        metadata: The session metadata (``T_base_from_patient``, ``burr_radius_m``).
        meshes: Structure surfaces for the anatomy channel, or None for none.
        scene_rate_hz: Tool messages per second of recorded time [Hz].
        arrow_m_per_N: Arrow length per newton [m/N].
        tool_rotation: ``q -> R_base_from_tool`` (3, 3) (e.g. ``lambda q: model.tool_pose(q)[1]``
            of a :class:`~forcectl.admittance.kinematics.RobotModel`), or None for base axes.
        shaft_length_m: Drawn length of the shaft above the burr [m].
        shaft_diameter_m: Shaft diameter [m] (the REMS burr shaft: 2.35 mm).
    """

    def __init__(
        self,
        metadata: Mapping[str, Any],
        meshes: Sequence[StructureMesh] | None = None,
        *,
        scene_rate_hz: float = 30.0,
        arrow_m_per_N: float = 0.01,
        tool_rotation: Callable[[NDArray[np.float64]], Any] | None = None,
        shaft_length_m: float = 0.03,
        shaft_diameter_m: float = 2.35e-3,
    ):
        from foxglove_schemas_protobuf import FrameTransform_pb2, Log_pb2, SceneEntityDeletion_pb2, SceneUpdate_pb2

        self._pb = (FrameTransform_pb2, SceneUpdate_pb2, Log_pb2)
        self._deletion = SceneEntityDeletion_pb2.SceneEntityDeletion
        self._points_field = (
            SceneUpdate_pb2.SceneUpdate().entities.add().triangles.add().DESCRIPTOR.fields_by_name["points"].number
        )
        T = np.asarray(metadata.get("T_base_from_patient", np.eye(4)), dtype=np.float64)
        self.T_base_from_patient = T if T.shape == (4, 4) and np.all(np.isfinite(T)) else np.eye(4)
        self.R_patient_from_base = self.T_base_from_patient[:3, :3].T
        self._q_base = _quat_from_matrix(self.R_patient_from_base)
        self.tool_rotation = tool_rotation
        self.shaft_length_m = float(shaft_length_m)
        self.shaft_diameter_m = float(shaft_diameter_m)
        self._q_cols: list[int] = []
        self._tip_cols: list[int] | None = None
        self._force_cols: list[tuple[str, list[int]]] = []
        self._force_flat: list[int] = []
        self._time_key_index = -1
        self._time_key: Callable[[Sequence[Any]], Any] = itemgetter(0)
        self._label_cols: list[tuple[str, int]] = []
        self.burr_radius_m = float(metadata.get("burr_radius_m", 1e-3) or 1e-3)
        self.meshes = list(meshes or [])
        self.period_s = 1.0 / scene_rate_hz
        self.arrow_m_per_N = arrow_m_per_N
        self._next_t = -math.inf

    def schemas(self) -> dict[str, tuple[str, bytes]]:
        """Topic -> (schema name, serialised descriptor set) of every scene channel."""
        ft, su, log = self._pb
        return {
            TF_TOPIC: ("foxglove.FrameTransform", descriptor_set(ft.FrameTransform)),
            ANATOMY_TOPIC: ("foxglove.SceneUpdate", descriptor_set(su.SceneUpdate)),
            TOOL_TOPIC: ("foxglove.SceneUpdate", descriptor_set(su.SceneUpdate)),
            LOG_TOPIC: ("foxglove.Log", descriptor_set(log.Log)),
        }

    # -- messages -------------------------------------------------------------------------------
    def registration(self) -> bytes:
        """``base -> patient`` FrameTransform at time 0."""
        ft = self._pb[0].FrameTransform(parent_frame_id="base", child_frame_id="patient")
        T = self.T_base_from_patient
        ft.translation.x, ft.translation.y, ft.translation.z = (float(v) for v in T[:3, 3])
        q = _quat_from_matrix(T[:3, :3])
        ft.rotation.x, ft.rotation.y, ft.rotation.z, ft.rotation.w = q
        return ft.SerializeToString()

    def anatomy(self) -> bytes:
        """SceneUpdate with one triangle list per structure (frame ``patient``)."""
        return self.anatomy_update(self.meshes, 0.0)

    def anatomy_update(self, meshes: Sequence[StructureMesh], t: float) -> bytes:
        """SceneUpdate of the given surfaces at time ``t`` [s]: entity ``anatomy/<name>`` per mesh.

        An entity replaces the one of the same id; a mesh without vertices deletes it (a tile
        of bone drilled away). The entity's ``structure`` metadata is the name up to a ``/``.
        """
        su = self._pb[1].SceneUpdate()
        sec, nanos = divmod(int(t * 1e9) if t > 0 else 0, 1_000_000_000)
        for m in meshes:
            if not len(m.vertices):
                gone = su.deletions.add(id=f"anatomy/{m.name}", type=self._deletion.MATCHING_ID)
                gone.timestamp.seconds, gone.timestamp.nanos = sec, nanos
                continue
            ent = su.entities.add(frame_id="patient", id=f"anatomy/{m.name}")
            ent.timestamp.seconds, ent.timestamp.nanos = sec, nanos
            ent.metadata.add(key="structure", value=m.name.split("/")[0])
            tri = ent.triangles.add()
            tri.pose.orientation.w = 1.0
            tri.MergeFromString(_points_wire(self._points_field, m.vertices))  # parsed in C, not a Point3 per vertex
            tri.indices.extend(m.faces.ravel().tolist())
            tri.color.r, tri.color.g, tri.color.b, tri.color.a = m.rgba
        return su.SerializeToString()

    def log(self, t: float, kind: str, detail: str) -> bytes:
        """foxglove.Log of an event (faults at level ERROR, others INFO)."""
        lg = self._pb[2].Log(name=f"forcectl.{kind}", message=f"{kind}: {detail}" if detail else kind)
        lg.level = 4 if kind == "fault" else 2
        lg.timestamp.FromNanoseconds(int(t * 1e9) if t > 0 else 0)
        return lg.SerializeToString()

    def set_columns(self, columns: Sequence[str]) -> None:
        """The tick columns, to find the tip, forces, sigma, regime and operating structure."""
        c = {name: i for i, name in enumerate(columns)}
        self._tip_cols = next(
            (
                [c[f"{p}_{i}"] for i in range(3)]
                for p in ("tip_patient", "tip")
                if all(f"{p}_{i}" in c for i in range(3))
            ),
            None,
        )
        self._force_cols = [
            (name, [c[f"{name}_{i}"] for i in range(3)])
            for name in ("F_T", "F_H")
            if all(f"{name}_{i}" in c for i in range(3))
        ]
        self._force_flat = [i for _, cols in self._force_cols for i in cols]
        self._label_cols = [(key, c[key]) for key in ("sigma", "regime", "operating") if key in c]
        self._q_cols = []
        while f"q_{len(self._q_cols)}" in c:
            self._q_cols.append(c[f"q_{len(self._q_cols)}"])
        self._build_templates()

    def _build_templates(self) -> None:
        """The tool messages' fixed parts, serialised once (:class:`~forcectl.io.toolwire.ToolWire`)."""
        from foxglove_schemas_protobuf import ArrowPrimitive_pb2, SceneEntity_pb2, TextPrimitive_pb2

        entity = SceneEntity_pb2.SceneEntity
        fixed = entity(frame_id="tool_tip", id="tool", frame_locked=True).SerializeToString()
        shapes = entity()
        sph = shapes.spheres.add()
        sph.pose.orientation.w = 1.0
        d = 2 * self.burr_radius_m
        sph.size.x = sph.size.y = sph.size.z = d
        sph.color.r, sph.color.g, sph.color.b, sph.color.a = (0.75, 0.75, 0.8, 1.0)
        shaft = shapes.cylinders.add()  # along the tool's +z, from the burr's centre towards the handle
        shaft.pose.position.z = self.shaft_length_m / 2
        shaft.pose.orientation.w = 1.0
        shaft.size.x = shaft.size.y = self.shaft_diameter_m
        shaft.size.z = self.shaft_length_m
        shaft.bottom_scale = shaft.top_scale = 1.0
        shaft.color.r, shaft.color.g, shaft.color.b, shaft.color.a = (0.55, 0.55, 0.6, 1.0)
        arrow = ArrowPrimitive_pb2.ArrowPrimitive
        arrows = []
        for name, _ in self._force_cols:
            rest = arrow(head_diameter=0.4 * d)
            rest.color.r, rest.color.g, rest.color.b, rest.color.a = _ARROW_RGBA[name]
            arrows.append((arrow(shaft_diameter=0.15 * d).SerializeToString(), rest.SerializeToString()))
        style = None
        if self._label_cols:
            text = TextPrimitive_pb2.TextPrimitive(billboard=True, font_size=14, scale_invariant=True)
            text.pose.position.z = 3 * d
            text.pose.orientation.w = 1.0
            text.color.r = text.color.g = text.color.b = text.color.a = 1.0
            style = text.SerializeToString()
        self._wire = ToolWire(fixed, shapes.SerializeToString(), arrows, style, self.arrow_m_per_N)

    def tool_blocks(
        self, rows: Sequence[Sequence[Any]], t_index: int, channels: Mapping[str, int], seq: int
    ) -> list[MessageBlock]:
        """Tool and tip-transform messages for the ticks in ``rows`` due at ``scene_rate_hz``.

        ``rows`` are in non-decreasing time (as the recorder's chunks). The due ticks are found by
        bisection (a tick is due once ``1 / scene_rate_hz`` after the last one written, if its tip
        is finite) and picked here, with their label text and, with a robot model, the tool frame;
        their messages are written by one kernel call (:class:`~forcectl.io.toolwire.ToolWire`).
        """
        if self._tip_cols is None:
            return []
        ix, iy, iz = self._tip_cols
        isfinite = math.isfinite
        next_t, period = self._next_t, self.period_s
        fixed_axes = self.tool_rotation is None or not self._q_cols
        force_cols = self._force_flat
        values: list[float] = []
        texts: list[bytes] = []
        times: list[int] = []
        key = self._time_key if self._time_key_index == t_index else self._set_time_key(t_index)
        n = len(rows)
        i = bisect_left(rows, next_t, 0, n, key=key)
        while i < n:
            row = rows[i]
            x, y, z = row[ix], row[iy], row[iz]
            if not (isfinite(x) and isfinite(y) and isfinite(z)):
                i += 1  # not drawn: the next tick is due in its place
                continue
            t = row[t_index]
            next_t = t + period
            times.append(int(t * 1e9) if t > 0 else 0)
            R_bt = _EYE3 if fixed_axes else self._tool_axes(row)
            if R_bt is _EYE3:  # no robot model: the tool frame has the base's axes, the same every time
                values += (x, y, z, *self._q_base, *_EYE3_FLAT)
            else:
                values += (x, y, z, *_quat_from_matrix(self.R_patient_from_base @ R_bt), *R_bt.T.ravel().tolist())
            values += [row[c] for c in force_cols]
            if self._label_cols:
                texts.append(self._label(row).encode())
            i = bisect_left(rows, next_t, i + 1, n, key=key)
        self._next_t = next_t
        if not times:
            return []
        wire = self._wire
        table = np.array(values, dtype=np.float64).reshape(len(times), wire.width)
        ns = np.array(times, dtype=np.uint64)
        return wire.blocks(table, ns, texts, (channels[TF_TOPIC], channels[TOOL_TOPIC]), seq)

    def _set_time_key(self, t_index: int) -> Callable[[Sequence[Any]], Any]:
        """The rows' time getter (for the bisection), kept for the next chunk."""
        self._time_key_index = t_index
        self._time_key = itemgetter(t_index)
        return self._time_key

    def _tool_axes(self, row: Sequence[Any]) -> NDArray[np.float64]:
        """R_base_from_tool of a row (identity without a robot model or joint columns)."""
        if self.tool_rotation is None or not self._q_cols:
            return _EYE3
        values = [row[i] for i in self._q_cols]
        if not all(map(math.isfinite, values)):  # per value in C, not numpy's all() on a new array
            return _EYE3
        return np.asarray(self.tool_rotation(np.array(values, dtype=np.float64)), dtype=np.float64).reshape(3, 3)

    def _label(self, row: Sequence[Any]) -> str:
        """The tool's label: sigma, the regime and the operating structure of a row."""
        parts = []
        for key, c in self._label_cols:
            v = row[c]
            parts.append(f"{key} {v:.2f}" if isinstance(v, float) else f"{key} {v or '-'}")
        return "  ".join(parts)


_EYE3 = np.eye(3)
_EYE3_FLAT = tuple(_EYE3.ravel().tolist())
#: A ``foxglove.Point3`` as a length-delimited repeated field: tag, length 27, then x, y, z (fields 1-3, doubles).
_POINT_WIRE = np.dtype(
    [("tag", "u1"), ("len", "u1"), ("tx", "u1"), ("x", "<f8"), ("ty", "u1"), ("y", "<f8"), ("tz", "u1"), ("z", "<f8")]
)


def _points_wire(field_number: int, vertices: NDArray[np.float64]) -> bytes:
    """The wire bytes of ``vertices`` as the repeated ``Point3`` field ``field_number`` of a message."""
    if field_number >= 16:
        raise ValueError(f"points field number {field_number} needs a longer tag")
    out = np.empty(len(vertices), dtype=_POINT_WIRE)
    out["tag"], out["len"], out["tx"], out["ty"], out["tz"] = (field_number << 3) | 2, 27, 0x09, 0x11, 0x19
    v = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    out["x"], out["y"], out["z"] = v[:, 0], v[:, 1], v[:, 2]
    return out.tobytes()


_ARROW_RGBA = {"F_T": (0.9, 0.1, 0.1, 1.0), "F_H": (0.1, 0.3, 0.9, 1.0)}


def _quat_from_matrix(R: NDArray[np.float64]) -> tuple[float, float, float, float]:
    """Unit quaternion (x, y, z, w) of a rotation matrix (Shepperd's method).

    Computed on the matrix as Python floats (one ``tolist``, no numpy scalar per element):
    the same operations in the same order as on the array, so the same bits.
    """
    m = np.asarray(R, dtype=np.float64).tolist()
    tr = m[0][0] + m[1][1] + m[2][2]
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        w, x, y, z = 0.25 * s, (m[2][1] - m[1][2]) / s, (m[0][2] - m[2][0]) / s, (m[1][0] - m[0][1]) / s
    else:
        diag = (m[0][0], m[1][1], m[2][2])
        i = max(range(3), key=diag.__getitem__)  # the first of equal maxima, as numpy's argmax
        j, k = (i + 1) % 3, (i + 2) % 3
        s = math.sqrt(1.0 + m[i][i] - m[j][j] - m[k][k]) * 2
        q = [0.0, 0.0, 0.0]
        q[i] = 0.25 * s
        q[j] = (m[j][i] + m[i][j]) / s
        q[k] = (m[k][i] + m[i][k]) / s
        w = (m[k][j] - m[j][k]) / s
        x, y, z = q
    n = math.sqrt(w * w + x * x + y * y + z * z)
    return (float(x / n), float(y / n), float(z / n), float(w / n))
