"""The browser view of a session, served from the process with viser (everything bundled: no internet).

:class:`SessionView` draws the anatomy's structures (marching cubes of the
label volume, one colour per structure, critical ones translucent), the bone
as it is drilled (:class:`~forcectl.view.drilled.DrilledBone`: the tiles the
burr touched are re-meshed at most once per ``mesh_period_s``, on the bone's own
thread, which yields the GIL between tiles, so a loop in the same process does
not wait for marching cubes), the burr and the tool shaft, the F_T (red) and
F_H (blue, force part) arrows at the tip, the operating structure highlighted,
and a panel with sigma, the regime, the operating structure, |F_T| against U
and the safety limit, the fault state, and time plots of |F_T| and sigma.

It is fed records (:mod:`forcectl.view.records`) with :meth:`SessionView.feed`
from any thread; a render thread of its own pushes the newest state to the
browsers at ``render_hz``. Replay (:mod:`forcectl.view.replay`) and the live
loop subscriber (:class:`ViewSubscriber`) feed it the same records. Scene
units are centimetres in the patient frame.
"""

from __future__ import annotations

import math
import socket
import threading
import time
from collections import deque
from collections.abc import Mapping
from typing import Any

import numpy as np

from ..errors import ConfigError
from ..twin.anatomy import Anatomy
from .drilled import DrilledBone
from .meshes import structure_meshes
from .records import record_from_loop_tick, vector

__all__ = ["SessionView", "ViewSubscriber", "check_port"]

_MM = 1e2  # scene units per metre: centimetres (viser's fog and near plane suit a scene a few units wide)
_F_T_RGB = (230, 30, 30)
_F_H_RGB = (30, 80, 230)
_TOOL_RGB = (200, 200, 215)
_HIGHLIGHT_RGB = (255, 0, 255)
_SHAFT_MM = 1.2  # drawn length of the tool shaft above the burr [scene units]


def _xyz(v: Any) -> tuple[float, float, float]:
    a = np.asarray(v, dtype=np.float64).ravel()
    return (float(a[0]), float(a[1]), float(a[2]))


def _wxyz_z_to(d: np.ndarray) -> tuple[float, float, float, float]:
    """Unit quaternion (w, x, y, z) rotating +z onto the unit vector ``d``."""
    dx, dy, dz = (float(v) for v in d)
    if dz < -1 + 1e-12:
        return (0.0, 1.0, 0.0, 0.0)
    x, y, w = -dy, dx, 1.0 + dz  # half-way quaternion: axis z cross d, w = 1 + cos
    n = math.sqrt(x * x + y * y + w * w)
    return (w / n, x / n, y / n, 0.0)


def check_port(host: str, port: int) -> None:
    """Raise a ConfigError naming ``port`` when it cannot be bound on ``host``."""
    if not isinstance(port, int) or isinstance(port, bool) or not 0 < port < 65536:
        raise ConfigError("--port", port, "expected a TCP port number 1-65535")
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        try:
            s.bind((host, port))
        except OSError as exc:
            raise ConfigError(
                "--port",
                port,
                f"port {port} on {host} is in use or not allowed ({exc.strerror}); choose another with --port",
            ) from None


class SessionView:
    """A live or replayed session in the browser.

    Args:
        anatomy: The anatomy the session runs on (None: no structures, the tool only).
        metadata: Session metadata (``T_base_from_patient`` rotates the base-frame
            forces into the patient frame; ``burr_radius_m``).
        host: Interface to serve on.
        port: TCP port (the page is ``http://host:port``).
        history_s: Time shown by the plots [s].
        render_hz: Browser updates per second [Hz].
        mesh_period_s: Shortest time between two re-meshings of the drilled bone [s].
        arrow_mm_per_N: Arrow length per newton [mm/N].
        contact_threshold_N: C [N] (carving, see :class:`~forcectl.view.carve.BoneCarver`).
        robot: A robot model with ``tool_pose(q) -> (p, R)``: the shaft follows the
            records' joints ``q_0..`` along the tool's +z (default: the base's +z, the
            REMS's drill pointing down), as in the recording's scene.

    Raises:
        ConfigError: The port is in use.
    """

    def __init__(
        self,
        anatomy: Anatomy | None,
        metadata: Mapping[str, Any] | None = None,
        *,
        host: str = "127.0.0.1",
        port: int = 8080,
        history_s: float = 10.0,
        render_hz: float = 20.0,
        mesh_period_s: float = 1.0,
        arrow_mm_per_N: float = 5.0,
        contact_threshold_N: float = 0.3,
        robot: Any = None,
    ):
        import viser

        check_port(host, port)
        meta = dict(metadata or {})
        T = np.asarray(meta.get("T_base_from_patient", np.eye(4)), dtype=np.float64)
        self._R_pb = (T[:3, :3] if T.shape == (4, 4) and np.all(np.isfinite(T)) else np.eye(3)).T
        self.burr_radius_m = float(meta.get("burr_radius_m") or 1e-3)
        self.robot = robot
        self.anatomy = anatomy
        self.history_s = history_s
        self.arrow_mm_per_N = arrow_mm_per_N
        self.mesh_period_s = mesh_period_s
        self._period = 1.0 / render_hz
        self.server = viser.ViserServer(host=host, port=port, verbose=False)
        if self.server.get_port() != port:  # taken between the check and the bind
            self.server.stop()
            raise ConfigError("--port", port, f"port {port} on {host} is in use; choose another with --port")
        self.port = port
        self.url = f"http://{host}:{port}"
        self._lock = threading.Lock()
        self._render_lock = threading.Lock()
        self._latest: dict[str, Any] | None = None
        self._history: deque[tuple[float, float, float, float, float]] = deque()
        self._events: deque[str] = deque(maxlen=5)
        self._dirty = False
        self.n_fed = 0
        self.carver = DrilledBone(anatomy, self.burr_radius_m, contact_threshold_N) if anatomy is not None else None
        self._mesh_time = 0.0
        self._meshes: dict[str, Any] = {}
        self._colours: dict[str, tuple[int, int, int]] = {}
        self._opacity: dict[str, float] = {}
        self._highlighted = ""
        self._build_scene()
        self._build_panel()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._render_loop, name="forcectl-view", daemon=True)
        self._thread.start()

    # -- construction ---------------------------------------------------------------------------
    def _build_scene(self) -> None:
        scene = self.server.scene
        scene.set_up_direction("+z")
        scene.configure_environment_map(None)  # the image-based light washes the colours out; the default lights stay
        centre = np.zeros(3)
        if self.anatomy is not None and self.carver is not None:
            critical = tuple(s.name for s in self.anatomy.structures if s.is_critical)
            self.carver.meshes()  # every tile of the bone, meshed once
            order = {s.name: k for k, s in enumerate(self.anatomy.structures)}
            meshes = structure_meshes(self.anatomy, names=critical) + self.carver.merged()
            for m in sorted(meshes, key=lambda m: order[m.name]):
                self._add_mesh(m)
            lo, hi = self.anatomy.bounds()
            centre = (lo + hi) / 2 * _MM
            extent = float(np.max(hi - lo)) * _MM
            self.server.initial_camera.look_at = _xyz(centre)
            self.server.initial_camera.position = _xyz(centre + np.array([0.55, -0.8, 0.75]) * extent)
        scene.add_light_ambient("/light/ambient", intensity=1.2)
        scene.add_light_directional("/light/key", intensity=2.0, position=_xyz(centre + np.array([2.0, -3.0, 6.0])))
        r = self.burr_radius_m * _MM
        self._burr: Any = scene.add_icosphere("/tool/burr", radius=r, color=_TOOL_RGB, position=_xyz(centre))
        self._shaft: Any = scene.add_cylinder("/tool/shaft", radius=0.35 * r, height=_SHAFT_MM, color=(120, 120, 135))
        self._shaft.position = _xyz(centre + np.array([0.0, 0.0, _SHAFT_MM / 2 + r]))
        self._arrows: Any = scene.add_arrows(
            "/forces", np.zeros((2, 2, 3)), np.array([_F_T_RGB, _F_H_RGB]), shaft_radius=0.12 * r, head_radius=0.35 * r,
            head_length=0.8 * r,
        )  # fmt: skip

    def _add_mesh(self, m: Any) -> None:
        rgb = (int(round(m.rgba[0] * 255)), int(round(m.rgba[1] * 255)), int(round(m.rgba[2] * 255)))
        self._colours[m.name] = rgb
        self._opacity[m.name] = float(m.rgba[3])
        self._meshes[m.name] = self.server.scene.add_mesh_simple(
            f"/anatomy/{m.name}",
            m.vertices * _MM,
            m.faces.astype(np.uint32),
            color=rgb,
            opacity=m.rgba[3] if m.rgba[3] < 1 else None,
            side="double",
        )

    def _build_panel(self) -> None:
        gui = self.server.gui
        gui.configure_theme(control_width="large", show_share_button=False)
        with gui.add_folder("Session"):
            self.gui_t: Any = gui.add_text("t [s]", "-", disabled=True)
            self.gui_sigma: Any = gui.add_text("sigma", "-", disabled=True)
            self.gui_regime: Any = gui.add_text("regime", "-", disabled=True)
            self.gui_operating: Any = gui.add_text("operating structure", "-", disabled=True)
            self.gui_force: Any = gui.add_text("|F_T| [N]", "-", disabled=True)
            self.gui_U: Any = gui.add_text("U [N]", "-", disabled=True)
            self.gui_limit: Any = gui.add_text("safety limit [N]", "-", disabled=True)
            self.gui_ratio: Any = gui.add_progress_bar(0.0, animated=False, color="green")
            self.gui_fault: Any = gui.add_text("fault", "none", disabled=True)
            self.gui_events: Any = gui.add_markdown("")
        from viser import uplot

        empty = (np.zeros(1), np.zeros(1), np.zeros(1), np.zeros(1))
        self.gui_force_plot: Any = gui.add_uplot(
            empty,
            (
                uplot.Series(label="t [s]"),
                uplot.Series(label="|F_T| [N]", stroke="#e41a1c", width=2),
                uplot.Series(label="U [N]", stroke="#7570b3", dash=(5.0, 5.0)),
                uplot.Series(label="safety limit [N]", stroke="black", dash=(2.0, 4.0)),
            ),
            title="|F_T| [N] against U and the safety limit",
            scales={"x": uplot.Scale(time=False)},
            aspect=2.0,
        )
        self.gui_sigma_plot: Any = gui.add_uplot(
            (np.zeros(1), np.zeros(1)),
            (uplot.Series(label="t [s]"), uplot.Series(label="sigma", stroke="#1b9e77", width=2)),
            title="sigma (admittance gain)",
            scales={"x": uplot.Scale(time=False)},
            aspect=2.0,
        )

    # -- feeding --------------------------------------------------------------------------------
    def feed(self, record: Mapping[str, Any]) -> None:
        """One tick's record (any thread); carves the bone and keeps it for the next render."""
        tip = vector(record, "tip_patient")
        f = float(record.get("force_norm", math.nan))
        with self._lock:
            if self.carver is not None:
                self.carver.carve(tip, f, bool(record.get("drill_on", True)))
            self._latest = dict(record)
            t = float(record["t"])
            U = float(record.get("U", math.nan))
            limit = float(record.get("safety_limit", math.nan))
            if not math.isfinite(limit):
                limit = U + 0.2
            self._history.append((t, f, U, limit, float(record.get("sigma", math.nan))))
            while self._history and self._history[0][0] < t - self.history_s:
                self._history.popleft()
            self._dirty = True
            self.n_fed += 1

    def set_metadata(self, metadata: Mapping[str, Any]) -> None:
        """Session metadata known only once the session is set up (``T_base_from_patient``)."""
        T = np.asarray(metadata.get("T_base_from_patient", np.eye(4)), dtype=np.float64)
        if T.shape == (4, 4) and np.all(np.isfinite(T)):
            with self._lock:
                self._R_pb = T[:3, :3].T

    def event(self, t: float, kind: str, detail: str = "") -> None:
        """An event to list under the panel (faults, engage, ...)."""
        with self._lock:
            self._events.append(f"`{t:8.3f} s` **{kind}** {detail}")
            self._dirty = True

    def reset(self) -> None:
        """Forget the history and the carved bone (a seek backwards)."""
        with self._lock:
            self._history.clear()
            if self.carver is not None:
                self.carver.reset()
            self._dirty = True

    # -- rendering ------------------------------------------------------------------------------
    def _render_loop(self) -> None:
        while not self._stop.wait(self._period):
            try:
                self.render()
            except Exception:  # a browser that went away mid-update: the next frame tries again
                if self._stop.is_set():
                    return

    def render(self) -> None:
        """Push the newest record to the browsers (the render thread calls this; so may a caller)."""
        with self._render_lock:  # one render at a time: an older frame never overwrites a newer one
            self._render_once()

    def _render_once(self) -> None:
        with self._lock:
            if not self._dirty or self._latest is None:
                return
            rec = self._latest
            hist = np.array(self._history, dtype=np.float64) if self._history else np.zeros((0, 5))
            events = list(self._events)
            self._dirty = False
        self._render_tool(rec)
        self._render_panel(rec, hist, events)
        bone = self.carver
        if bone is None:
            return
        now = time.monotonic()
        if now - self._mesh_time >= self.mesh_period_s and bone.request(float(rec["t"])):
            self._mesh_time = now
        if bone.updates():  # tiles re-meshed on the bone's thread: the structures they belong to are redrawn
            self._remesh()

    def _render_tool(self, rec: Mapping[str, Any]) -> None:
        tip = vector(rec, "tip_patient") * _MM
        if np.all(np.isfinite(tip)):
            r = self.burr_radius_m * _MM
            self._burr.position = _xyz(tip)
            axis = self._R_pb.T @ self._tool_axis_base(rec)  # the tool's +z, patient axes
            self._shaft.position = _xyz(tip + axis * (_SHAFT_MM / 2 + r))
            self._shaft.wxyz = _wxyz_z_to(axis)
            pts = np.zeros((2, 2, 3))
            for k, name in enumerate(("F_T", "F_H")):
                f = self._R_pb @ vector(rec, name)
                f = np.where(np.isfinite(f), f, 0.0)
                pts[k, 0] = tip
                pts[k, 1] = tip + f * self.arrow_mm_per_N * 1e-3 * _MM
            self._arrows.points = pts
        op = str(rec.get("operating") or "")
        if op != self._highlighted:
            for name in (self._highlighted, op):
                h = self._meshes.get(name)
                if h is not None:
                    on = name == op
                    base = self._colours[name]
                    mixed = tuple(int(v) for v in 0.65 * np.array(base) + 0.35 * np.array(_HIGHLIGHT_RGB))
                    h.color = mixed if on else base
                    h.opacity = min(1.0, self._opacity[name] + 0.15) if on else self._opacity[name]
            self._highlighted = op

    def _tool_axis_base(self, rec: Mapping[str, Any]) -> np.ndarray:
        """The tool's +z (burr towards the handle) in base axes: from the robot model and ``q_0..``, else +z."""
        if self.robot is not None:
            q: list[float] = []
            while f"q_{len(q)}" in rec:
                q.append(float(rec[f"q_{len(q)}"]))
            if q and all(map(math.isfinite, q)):
                R = np.asarray(self.robot.tool_pose(np.array(q))[1], dtype=np.float64)
                return R[:, 2]
        return np.array([0.0, 0.0, 1.0])

    def _render_panel(self, rec: Mapping[str, Any], hist: np.ndarray, events: list[str]) -> None:
        f = float(rec.get("force_norm", math.nan))
        U = float(rec.get("U", math.nan))
        limit = float(rec.get("safety_limit", math.nan))
        limit = limit if math.isfinite(limit) else U + 0.2
        self.gui_t.value = f"{float(rec['t']):.3f}"
        self.gui_sigma.value = f"{float(rec.get('sigma', math.nan)):.3f}"
        self.gui_regime.value = str(rec.get("regime") or "-")
        self.gui_operating.value = str(rec.get("operating") or "none")
        self.gui_force.value = f"{f:.3f}"
        self.gui_U.value = f"{U:.3f}"
        self.gui_limit.value = f"{limit:.3f}"
        ratio = f / limit if math.isfinite(f) and limit > 0 else 0.0
        self.gui_ratio.value = float(np.clip(100.0 * ratio, 0.0, 100.0))
        self.gui_ratio.color = "red" if ratio >= 1.0 else "orange" if f >= U else "green"
        fault = str(rec.get("fault") or "")
        self.gui_fault.value = fault or "none"
        self.gui_events.content = "  \n".join(events)
        if len(hist) >= 2:
            self.gui_force_plot.data = (hist[:, 0], hist[:, 1], hist[:, 2], hist[:, 3])
            self.gui_sigma_plot.data = (hist[:, 0], hist[:, 4])

    def _remesh(self) -> None:
        assert self.carver is not None
        for m in self.carver.merged():
            self._add_mesh(m)  # same scene name: replaces the mesh in the browser
        self._highlighted = ""  # re-apply the highlight to the new meshes

    def wait_for_client(self, timeout_s: float = 30.0) -> bool:
        """Block until a browser is connected (True) or ``timeout_s`` passed (False)."""
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if self.server.get_clients():
                return True
            time.sleep(0.05)
        return False

    def settle(self, timeout_s: float = 30.0) -> None:
        """Re-mesh what was drilled so far and draw it now (tests, screenshots; blocks up to ``timeout_s``)."""
        if self.carver is not None:
            t = float(self._latest["t"]) if self._latest is not None else 0.0
            self.carver.finish(t)
            with self._render_lock:
                self._remesh()
        self._dirty = True
        self.render()

    def close(self) -> None:
        """Stop the render thread and the server."""
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.server.stop()


class ViewSubscriber:
    """A control-loop subscriber (``forcectl.loop.Subscriber``) that feeds a :class:`SessionView`.

    Attach it with ``ControlLoop.subscribe(ViewSubscriber(view), queue_size=...)``:
    the loop's bounded queue and thread decouple the view from the control
    rate (ticks are dropped, never waited for, when the view falls behind).
    """

    def __init__(self, view: SessionView):
        self.view = view

    def on_tick(self, tick: Any) -> None:
        """A LoopTick: its record goes to the view."""
        self.view.feed(record_from_loop_tick(tick))

    def on_metadata(self, metadata: Mapping[str, Any]) -> None:
        """The session's metadata (the simulator calls this before the first tick)."""
        self.view.set_metadata(metadata)

    def on_event(self, event: Any) -> None:
        """A LoopEvent: listed under the panel."""
        self.view.event(float(event.t), str(event.kind), str(getattr(event, "detail", "")))
