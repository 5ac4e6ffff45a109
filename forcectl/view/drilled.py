"""The drilled bone's surface in tiles, re-meshed only where the burr removed bone.

Foxglove's 3D panel and the recording need the bone as it is drilled, at a
cost the control loop does not feel. Re-meshing a whole bone structure takes
a good fraction of a second; :class:`DrilledBone` cuts each bone structure
into tiles of ``tile_voxels`` cubed voxels (marching cubes on each tile, with
the tile's upper faces shared with its neighbours, so the tiles' surfaces are
exactly the whole structure's) and, after drilling, re-meshes only the tiles
the removed voxels touch, on a thread of its own that yields the GIL between
tiles (marching cubes of one tile is a short C call that holds the GIL).
The recorder also hands its carving to that thread (:meth:`DrilledBone.submit`):
its control thread only builds the chunk's tip, force and drill arrays.

The carving rule is :class:`~forcectl.view.carve.BoneCarver`'s (bone voxels
whose centre lies within the burr radius of the tip, on ticks with the drill
on and |F_T| above C), vectorised over a chunk of ticks, so the recording,
the live view and the replay remove the same voxels.
"""

from __future__ import annotations

import itertools
import queue
import threading
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..io.scene import StructureMesh
from ..twin.anatomy import Anatomy
from .meshes import structure_meshes, structure_rgba

__all__ = ["DrilledBone", "scene_options"]

Tile = tuple[int, int, int]


class DrilledBone:
    """The bone structures of an anatomy as tiles, carved and re-meshed as they are drilled.

    Args:
        anatomy: The anatomy (its non-critical structures are the bone).
        burr_radius_m: Burr radius [m].
        contact_threshold_N: C [N]: only ticks with |F_T| above it carve.
        tile_voxels: Tile edge [voxels].

    Mesh names are ``"<structure>/<i>_<j>_<k>"`` (the tile's index); a tile
    whose structure was drilled away entirely comes back with no vertices.
    """

    def __init__(
        self, anatomy: Anatomy, burr_radius_m: float, contact_threshold_N: float = 0.3, *, tile_voxels: int = 16
    ):
        if tile_voxels < 2:
            raise ValueError(f"tile_voxels must be at least 2, got {tile_voxels}")
        self.anatomy = anatomy
        self.contact_threshold_N = float(contact_threshold_N)
        self.tile_voxels = int(tile_voxels)
        structures = list(anatomy.structures)
        self._index = {s.name: k for k, s in enumerate(structures)}
        self.names = tuple(s.name for s in structures if not s.is_critical)
        self._shape = np.array(anatomy.shape)
        self._solid = {name: np.pad(anatomy.mask(name), 1) for name in self.names}  # padded: closed surfaces
        self._bone = np.zeros(anatomy.shape, dtype=bool)
        for name in self.names:
            self._bone |= anatomy.mask(name)
        self.removed = np.zeros(anatomy.shape, dtype=bool)
        sp = np.asarray(anatomy.spacing, dtype=np.float64)
        r = np.ceil(burr_radius_m / sp).astype(int)
        grid = np.mgrid[-r[0] : r[0] + 1, -r[1] : r[1] + 1, -r[2] : r[2] + 1].reshape(3, -1).T
        self._stencil = grid[np.sum((grid * sp) ** 2, axis=1) <= burr_radius_m**2]
        padded = self._shape + 2
        ni, nj, nk = (int(v) for v in np.ceil((padded - 1) / self.tile_voxels))
        self._n_tiles = (ni, nj, nk)
        self._dirty: set[Tile] = set()
        self._results: list[tuple[float, list[StructureMesh]]] = []
        self._cache: dict[str, StructureMesh] = {}  # the newest surface of every tile, by mesh name
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._jobs: queue.SimpleQueue[tuple[str, Any]] = queue.SimpleQueue()
        self._encoder: Callable[[list[StructureMesh], float], bytes] | None = None
        self._encoded: list[tuple[float, bytes]] = []
        self._pending = 0  # jobs handed to the bone's thread and not done
        self._meshing = False  # a re-meshing is queued or running
        self._visited = np.zeros(anatomy.shape, dtype=bool)  # burr centres carved already (their sphere is gone)

    # -- carving --------------------------------------------------------------------------------
    def carve(self, tips_m: ArrayLike, force_norm_N: ArrayLike, drill_on: ArrayLike) -> bool:
        """Carve along ticks: (n, 3) tips in the patient frame [m], |F_T| [N], drill flags; True if bone went."""
        tips = np.asarray(tips_m, dtype=np.float64).reshape(-1, 3)
        force = np.asarray(force_norm_N, dtype=np.float64).reshape(-1)
        drill = np.asarray(drill_on, dtype=bool).reshape(-1)
        with np.errstate(invalid="ignore"):
            keep = drill & (force > self.contact_threshold_N) & np.all(np.isfinite(tips), axis=1)
        if not keep.any():
            return False
        ijk = _unique_rows(np.rint(self.anatomy.world_to_voxel(tips[keep])).astype(np.int64).reshape(-1, 3))
        inside = np.all((ijk >= 0) & (ijk < self._shape), axis=1)
        centres = ijk[inside]
        fresh = ~self._visited[centres[:, 0], centres[:, 1], centres[:, 2]]
        self._visited[centres[fresh, 0], centres[fresh, 1], centres[fresh, 2]] = True
        ijk = np.concatenate([centres[fresh], ijk[~inside]])  # a centre carved before has no bone left around it
        if len(ijk) == 0:
            return False
        idx = (ijk[:, None, :] + self._stencil[None, :, :]).reshape(-1, 3)
        idx = idx[np.all((idx >= 0) & (idx < self._shape), axis=1)]
        i, j, k = idx.T
        hit = self._bone[i, j, k] & ~self.removed[i, j, k]
        if not hit.any():
            return False
        i, j, k = i[hit], j[hit], k[hit]
        self.removed[i, j, k] = True
        for solid in self._solid.values():
            solid[i + 1, j + 1, k + 1] = False
        self._touch(i, j, k)
        return True

    def _touch(self, i: NDArray[np.int64], j: NDArray[np.int64], k: NDArray[np.int64]) -> None:
        """Mark the tiles whose surface the voxels (i, j, k) change as to be re-meshed."""
        p = np.stack([i, j, k], axis=1) + 1  # padded sample index
        T = self.tile_voxels
        lo, hi = (p - 1) // T, p // T  # a sample on a tile's lower face is also its lower neighbour's upper face
        corners = [np.where(np.array(c, dtype=bool), hi, lo) for c in itertools.product((0, 1), repeat=3)]
        tiles = _unique_rows(np.concatenate(corners))
        with self._lock:
            self._dirty.update((int(a), int(b), int(c)) for a, b, c in tiles.tolist())

    def carve_all(self, tips_m: ArrayLike, force_norm_N: ArrayLike, drill_on: ArrayLike) -> bool:
        """Same as :meth:`carve` (the name :class:`~forcectl.view.carve.BoneCarver` gives it)."""
        return self.carve(tips_m, force_norm_N, drill_on)

    def reset(self) -> None:
        """Put every removed voxel back (a seek backwards in replay); the tiles they were in are re-meshed next."""
        self._visited[:] = False
        if not self.removed.any():
            return
        i, j, k = np.nonzero(self.removed)
        for name, solid in self._solid.items():
            solid[i + 1, j + 1, k + 1] = self.anatomy.mask(name)[i, j, k]
        self.removed[:] = False
        self._touch(i, j, k)

    # -- meshing --------------------------------------------------------------------------------
    def _tile_mesh(self, name: str, tile: Tile) -> StructureMesh | None:
        """The surface of ``name`` within one tile (no vertices: nothing left; None: no such tile)."""
        from skimage.measure import marching_cubes

        T = self.tile_voxels
        origin = np.array(tile) * T
        sl = tuple(slice(int(o), int(o) + T + 1) for o in origin)
        vol = self._solid[name][sl]
        if min(vol.shape) < 2:
            return None
        s = self.anatomy.structures[name]
        rgba = structure_rgba(name, self._index[name], s.is_critical)
        label = f"{name}/{tile[0]}_{tile[1]}_{tile[2]}"
        if not vol.any() or vol.all():
            return StructureMesh(label, np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64), rgba, s.is_critical)
        verts, faces, _, _ = marching_cubes(vol.astype(np.float32), 0.5, allow_degenerate=False)
        pts = self.anatomy.voxel_to_world(verts + origin - 1.0)  # undo the padding
        return StructureMesh(label, pts, faces.astype(np.int64), rgba, s.is_critical)

    def _mesh_tiles(self, tiles: Sequence[Tile], yield_gil: bool) -> list[StructureMesh]:
        out = []
        for tile in tiles:
            for name in self.names:
                m = self._tile_mesh(name, tile)
                if m is not None:
                    out.append(m)
                if yield_gil:
                    time.sleep(0)  # let a waiting control thread take the GIL between two tiles
        return out

    def meshes(self) -> list[StructureMesh]:
        """Every tile's surface now (the anatomy at the start; empty tiles left out)."""
        ni, nj, nk = self._n_tiles
        tiles = list(itertools.product(range(ni), range(nj), range(nk)))
        meshes = self._mesh_tiles(tiles, yield_gil=False)
        with self._lock:
            self._cache = {m.name: m for m in meshes}
        return [m for m in meshes if len(m.vertices)]

    def merged(self) -> list[StructureMesh]:
        """One surface per bone structure, joined from the newest tiles (for a viewer that draws whole structures)."""
        with self._lock:
            tiles = list(self._cache.values())
        out = []
        for name in self.names:
            mine = [m for m in tiles if m.name.split("/")[0] == name and len(m.vertices)]
            if not mine:
                continue
            starts = np.cumsum([0] + [len(m.vertices) for m in mine[:-1]])
            verts = np.concatenate([m.vertices for m in mine])
            faces = np.concatenate([m.faces + s0 for m, s0 in zip(mine, starts, strict=True)])
            out.append(StructureMesh(name, verts, faces, mine[0].rgba, mine[0].critical))
        return out

    # -- updates off the caller's thread ---------------------------------------------------------
    @property
    def busy(self) -> bool:
        """True while the bone's thread has carving or meshing to do."""
        return self._pending > 0

    def _start(self) -> None:
        if self._thread is None:
            self._thread = threading.Thread(target=self._work, name="forcectl-bone", daemon=True)
            self._thread.start()

    def submit(self, tips_m: ArrayLike, force_norm_N: ArrayLike, drill_on: ArrayLike) -> None:
        """:meth:`carve` on the bone's thread (the recorder's path: the control thread only hands the arrays over)."""
        with self._lock:
            self._pending += 1
        self._start()
        self._jobs.put(("carve", (tips_m, force_norm_N, drill_on)))

    def request(self, t: float) -> bool:
        """Re-mesh the drilled tiles on the bone's thread (after the carving handed over before), stamped ``t`` [s].

        Returns False (and does nothing) while a re-meshing is queued or running.
        """
        with self._lock:
            if self._meshing:
                return False
            self._meshing = True
            self._pending += 1
        self._start()
        self._jobs.put(("mesh", float(t)))
        return True

    def _work(self) -> None:
        while True:
            kind, arg = self._jobs.get()
            try:
                if kind == "carve":
                    self.carve(*arg)
                elif kind == "mesh":
                    self._mesh_dirty(arg)
                elif kind == "sync":
                    arg.set()
            finally:
                with self._lock:
                    self._pending -= kind != "sync"
                    if kind == "mesh":
                        self._meshing = False

    def _mesh_dirty(self, t: float) -> None:
        with self._lock:
            tiles, self._dirty = sorted(self._dirty), set()
        if not tiles:
            return
        meshes = self._mesh_tiles(tiles, yield_gil=True)
        blob = self._encoder(meshes, t) if self._encoder is not None else None
        with self._lock:
            self._results.append((t, meshes))
            if blob is not None:
                self._encoded.append((t, blob))
            self._cache.update((m.name, m) for m in meshes)

    def updates(self) -> list[tuple[float, list[StructureMesh]]]:
        """The finished re-meshings since the last call: (time [s], the changed tiles' meshes)."""
        with self._lock:
            out, self._results = self._results, []
        return out

    def set_encoder(self, encode: Callable[[list[StructureMesh], float], bytes] | None) -> None:
        """Also encode every re-meshing on the bone's thread (``encode(meshes, t)``; see :meth:`encoded`)."""
        self._encoder = encode

    def encoded(self) -> list[tuple[float, bytes]]:
        """The encoded re-meshings since the last call (time [s], bytes); clears :meth:`updates` too."""
        with self._lock:
            out, self._encoded, self._results = self._encoded, [], []
        return out

    def finish(self, t: float) -> list[tuple[float, list[StructureMesh]]]:
        """Carve and re-mesh everything handed over (what is left stamped ``t`` [s]); every pending update."""
        self._start()
        with self._lock:
            self._meshing = True
            self._pending += 1
        self._jobs.put(("mesh", float(t)))
        done = threading.Event()
        self._jobs.put(("sync", done))
        done.wait()
        return self.updates()


def _unique_rows(a: NDArray[np.int64]) -> NDArray[np.int64]:
    """The distinct rows of an (n, 3) array of non-negative-offset integers (one 1-D unique, not a row sort)."""
    if len(a) == 0:
        return a
    lo = a.min(axis=0)
    span = a.max(axis=0) - lo + 1
    code = ((a[:, 0] - lo[0]) * span[1] + (a[:, 1] - lo[1])) * span[2] + (a[:, 2] - lo[2])
    u = np.unique(code)
    c2 = u % span[2]
    c1 = (u // span[2]) % span[1]
    c0 = u // (span[2] * span[1])
    return np.stack([c0 + lo[0], c1 + lo[1], c2 + lo[2]], axis=1)


def scene_options(anatomy: Anatomy, burr_radius_m: float, robot: object = None) -> dict[str, object]:
    """``SessionRecorder`` keyword arguments for a recording whose 3D scene follows the session.

    The critical structures' surfaces, the bone as :class:`DrilledBone` tiles
    (re-published as drilled) and the robot model whose tool frame the scene's
    tool follows. Needs scikit-image (the ``view`` extra).
    """
    bone = DrilledBone(anatomy, burr_radius_m)
    critical = tuple(s.name for s in anatomy.structures if s.is_critical)
    return {"meshes": structure_meshes(anatomy, names=critical), "bone": bone, "robot": robot}
