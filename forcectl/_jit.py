"""The one place numba is configured: every compiled kernel of the library uses :func:`njit`.

Kernels are plain functions on floats and NumPy arrays (no objects), compiled on
first call and cached on disk, so a fresh process or a Dask worker loads them
instead of compiling again. The public classes stay the API: they validate at
the boundary and call the kernels, so a kernel has exactly one implementation,
used by the class and by the session loop.

Cache location and validity: numba keys a cached kernel on its own source
file only, so a kernel that calls a kernel of another module (the twin calls the
classifier's rule, hal and the runner call the compiled kinematics) would keep
running the old callee after that module changed. The cache therefore lives in
a folder named after a digest of every kernel module's size and modification
time (``<cache>/forcectl-numba/<digest>``, ``<cache>`` being ``NUMBA_CACHE_DIR``
when set, else ``$XDG_CACHE_HOME`` or ``~/.cache``, else the temporary folder):
any edit or upgrade of a kernel module starts a fresh cache, and older digests
are removed once unused for an hour (the newest few are kept).

The GIL is kept (no ``nogil``): some kernels write workspaces owned by their
object (e.g. the kinematics' tables), so an object shared between threads stays
as safe as it was with the pure-Python code.

``NUMBA_DISABLE_JIT=1`` (numba's own switch) runs every kernel as plain Python,
for debugging and line coverage; results are the same, only slower.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar, cast

import numba

__all__ = ["DIGEST", "cache_dir", "kernel_digest", "njit"]

F = TypeVar("F", bound=Callable[..., Any])

_PACKAGE = Path(__file__).resolve().parent
_KEEP = 3  # digests kept in the cache folder (e.g. switching between branches)
_STALE_S = 3600.0  # an older digest is removed only when unused this long [s]


def kernel_digest(root: Path = _PACKAGE) -> str:
    """Digest of the size and modification time of every module under ``root`` that defines kernels."""
    h = hashlib.sha256()
    for path in sorted(root.rglob("*.py")):
        try:
            st = path.stat()
            if b"njit" not in path.read_bytes():
                continue
        except OSError:
            continue
        h.update(f"{path.relative_to(root)}:{st.st_size}:{st.st_mtime_ns};".encode())
    return h.hexdigest()[:16]


def _writable(folder: Path) -> bool:
    try:
        folder.mkdir(parents=True, exist_ok=True)
        probe = folder / f".probe-{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
        return True
    except OSError:
        return False


def cache_dir(digest: str | None = None) -> Path:
    """The folder of this code's compiled kernels (created), pruning older digests."""
    digest = kernel_digest() if digest is None else digest
    bases = []
    if os.environ.get("NUMBA_CACHE_DIR"):
        bases.append(Path(os.environ["NUMBA_CACHE_DIR"]))
    user = Path(os.environ.get("XDG_CACHE_HOME") or Path(os.path.expanduser("~")) / ".cache")
    if user.is_absolute():  # without a home folder "~" stays relative: never a cache under the cwd
        bases.append(user)
    bases.append(Path(tempfile.gettempdir()))
    for base in bases:
        parent = base / "forcectl-numba"
        folder = parent / digest
        if _writable(folder):
            _prune(parent, keep=folder)
            return folder
    raise OSError(f"no writable folder for the compiled kernels under {[str(b) for b in bases]}")


def _prune(parent: Path, keep: Path) -> None:
    try:
        others = sorted(
            (p for p in parent.iterdir() if p.is_dir() and p != keep), key=lambda p: p.stat().st_mtime, reverse=True
        )
    except OSError:
        return
    now = time.time()
    for old in others[_KEEP - 1 :]:
        try:
            idle = now - old.stat().st_mtime
        except OSError:
            continue
        if idle > _STALE_S:  # not one that another process may still be writing
            shutil.rmtree(old, ignore_errors=True)


#: The digest of the kernel modules this process compiled or loaded its kernels for.
DIGEST = kernel_digest()
numba.config.CACHE_DIR = str(cache_dir(DIGEST))  # type: ignore[attr-defined]  # read when a kernel is decorated


def njit(fn: F) -> F:
    """Compile ``fn`` in nopython mode, cached on disk (see the module docstring), without fastmath.

    fastmath stays off so compiled and interpreted runs agree to the last bit on
    the operations IEEE 754 defines (no reassociation), which the equivalence
    tests rely on.
    """
    return cast(F, numba.njit(cache=True)(fn))
