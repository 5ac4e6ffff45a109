"""The drilled bone's surface in tiles, re-meshed only where the burr removed bone.

Foxglove's 3D panel and the recording need the bone as it is drilled, at a
cost the control loop does not feel. Re-meshing a whole bone structure takes
a good fraction of a second; :class:`DrilledBone` cuts each bone structure
into tiles of ``tile_voxels`` cubed voxels (marching cubes on each tile, with
the tile's upper faces shared with its neighbours, so the tiles' surfaces are
exactly the whole structure's) and, after drilling, re-meshes only the tiles
the removed voxels touch, on a thread of its own that yields the GIL between
tiles (marching cubes of one tile is a short C call).

The carving rule is :class:`~forcectl.view.carve.BoneCarver`'s (bone voxels
whose centre lies within the burr radius of the tip, on ticks with the drill
on and |F_T| above C), vectorised over a chunk of ticks, so the recording,
the live view and the replay remove the same voxels.
"""

from __future__ import annotations

import itertools
import threading
import time
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike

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
        ijk = np.unique(np.rint(self.anatomy.world_to_voxel(tips[keep])).astype(np.int64).reshape(-1, 3), axis=0)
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
        p = np.stack([i, j, k], axis=1) + 1  # padded sample index
        T = self.tile_voxels
        lo, hi = (p - 1) // T, p // T  # a sample on a tile's lower face is also its lower neighbour's upper face
        tiles = np.unique(
            np.concatenate([np.where(np.array(c, dtype=bool), hi, lo) for c in itertools.product((0, 1), repeat=3)]),
            axis=0,
        )
        with self._lock:
            self._dirty.update((int(a), int(b), int(c)) for a, b, c in tiles.tolist())
        return True

    def carve_all(self, tips_m: ArrayLike, force_norm_N: ArrayLike, drill_on: ArrayLike) -> bool:
        """Same as :meth:`carve` (the name :class:`~forcectl.view.carve.BoneCarver` gives it)."""
        return self.carve(tips_m, force_norm_N, drill_on)

    def reset(self) -> None:
        """Put every removed voxel back (a seek backwards in replay); the tiles they were in are re-meshed next."""
        if not self.removed.any():
            return
        i, j, k = np.nonzero(self.removed)
        for name, solid in self._solid.items():
            solid[i + 1, j + 1, k + 1] = self.anatomy.mask(name)[i, j, k]
        self.removed[:] = False
        T = self.tile_voxels
        p = np.stack([i, j, k], axis=1) + 1
        lo, hi = (p - 1) // T, p // T
        tiles = np.unique(
            np.concatenate([np.where(np.array(c, dtype=bool), hi, lo) for c in itertools.product((0, 1), repeat=3)]),
            axis=0,
        )
        with self._lock:
            self._dirty.update((int(a), int(b), int(c)) for a, b, c in tiles.tolist())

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
        """True while a re-meshing runs."""
        return self._thread is not None and self._thread.is_alive()

    def request(self, t: float) -> bool:
        """Re-mesh the drilled tiles on the mesher's thread, stamped with time ``t`` [s].

        Returns False (and does nothing) while a re-meshing runs or when no tile changed.
        """
        if self.busy:
            return False
        with self._lock:
            tiles, self._dirty = sorted(self._dirty), set()
        if not tiles:
            return False
        self._thread = threading.Thread(target=self._run, args=(float(t), tiles), name="forcectl-bone-mesher")
        self._thread.daemon = True
        self._thread.start()
        return True

    def _run(self, t: float, tiles: list[Tile]) -> None:
        meshes = self._mesh_tiles(tiles, yield_gil=True)
        with self._lock:
            self._results.append((t, meshes))
            self._cache.update((m.name, m) for m in meshes)

    def updates(self) -> list[tuple[float, list[StructureMesh]]]:
        """The finished re-meshings since the last call: (time [s], the changed tiles' meshes)."""
        with self._lock:
            out, self._results = self._results, []
        return out

    def finish(self, t: float) -> list[tuple[float, list[StructureMesh]]]:
        """Wait for the re-meshing in flight, re-mesh what is left (stamped ``t`` [s]); every pending update."""
        if self._thread is not None:
            self._thread.join()
        if self.request(t) and self._thread is not None:
            self._thread.join()
        return self.updates()


def scene_options(anatomy: Anatomy, burr_radius_m: float, robot: object = None) -> dict[str, object]:
    """``SessionRecorder`` keyword arguments for a recording whose 3D scene follows the session.

    The critical structures' surfaces, the bone as :class:`DrilledBone` tiles
    (re-published as drilled) and the robot model whose tool frame the scene's
    tool follows. Needs scikit-image (the ``view`` extra).
    """
    bone = DrilledBone(anatomy, burr_radius_m)
    critical = tuple(s.name for s in anatomy.structures if s.is_critical)
    return {"meshes": structure_meshes(anatomy, names=critical), "bone": bone, "robot": robot}
