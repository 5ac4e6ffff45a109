"""The one place numba is configured: every compiled kernel of the library uses :func:`njit`.

Kernels are plain functions on floats and NumPy arrays (no objects), compiled on
first call and cached on disk, so a fresh process or a Dask worker loads them
instead of compiling again. The public classes stay the API: they validate at
the boundary and call the kernels, so a kernel has exactly one implementation,
used by the class and by the session loop.

Cache location and validity, decided per kernel: numba keys a cached kernel on
its own source file only, so a kernel that calls a kernel of another module
(the twin calls the classifier's rule, hal and the runner call the compiled
kinematics) would keep running the old callee after that module changed. Each
kernel made by :func:`njit` therefore gets its own cache (:class:`KernelCache`,
set on its dispatcher) whose folder is named after a digest of every kernel
module of its package (size and modification time of each module that uses
``njit``): ``<cache>/forcectl-numba/<digest>``, ``<cache>`` being
``NUMBA_CACHE_DIR`` when set, else ``$XDG_CACHE_HOME`` or ``~/.cache``, else the
temporary folder (the first writable one). Any edit or upgrade of a kernel
module starts a fresh cache; older digests are removed once unused for an hour
(the newest few are kept).

Nothing of this happens at import: the digest is computed, the folder chosen,
created and pruned when the first kernel is compiled or loaded. numba's global
configuration (``numba.config.CACHE_DIR``) is never touched, so another numba
library in the same process caches where numba would put it anyway.

The GIL is kept (no ``nogil``): some kernels write workspaces owned by their
object (e.g. the kinematics' tables), so an object shared between threads stays
as safe as it was with the pure-Python code.

``NUMBA_DISABLE_JIT=1`` (numba's own switch) runs every kernel as plain Python,
for debugging and line coverage; results are the same, only slower.

:class:`KernelEntry` is the one way a caller skips the dispatcher's type
resolution: numba's dispatcher types every argument of every call (each array
of a nested tuple), which a caller that passes the same long-lived state on
every call pays again per tick. The entry resolves the compiled overload once
per fingerprint of the arguments whose types may change and calls the
overload's entry point, the function the dispatcher itself calls after
resolving: the same compiled code, the same values.
"""

from __future__ import annotations

import functools
import hashlib
import inspect
import os
import shutil
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar, cast

import numba
from numba._dispatcher import compute_fingerprint
from numba.core.caching import CompileResultCacheImpl, FunctionCache, _CacheLocator
from numba.core.typing.typeof import Purpose

__all__ = ["KernelCache", "KernelEntry", "cache_dir", "kernel_digest", "kernel_folder", "njit", "package_root"]

F = TypeVar("F", bound=Callable[..., Any])

_KEEP = 3  # digests kept in the cache folder (e.g. switching between branches)
_STALE_S = 3600.0  # an older digest is removed only when unused this long [s]


def package_root(py_file: str | Path) -> Path:
    """The folder of the top-level package that holds ``py_file`` (its own folder outside a package)."""
    folder = Path(py_file).resolve().parent
    while (folder.parent / "__init__.py").is_file():
        folder = folder.parent
    return folder


def kernel_digest(root: Path) -> str:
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


def cache_dir(digest: str) -> Path:
    """The folder of the compiled kernels of one digest (created), pruning older digests beside it.

    Raises:
        OSError: No candidate folder is writable.
    """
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


@functools.cache
def kernel_folder(root: Path) -> Path:
    """The cache folder of the kernels of the package at ``root``, decided once per process."""
    return cache_dir(kernel_digest(root))


class _KernelLocator(_CacheLocator):
    """numba cache locator: a kernel's files go to its package's digest folder (see the module docstring)."""

    def __init__(self, py_func: Callable[..., Any], py_file: str) -> None:
        self._py_file = py_file
        self._lineno = py_func.__code__.co_firstlineno
        folder = kernel_folder(package_root(py_file))
        self._cache_path = str(folder / self.get_suitable_cache_subpath(py_file))

    def get_cache_path(self) -> str:
        return self._cache_path

    def get_source_stamp(self) -> Any:
        st = os.stat(self._py_file)
        return st.st_mtime_ns, st.st_size

    def get_disambiguator(self) -> str:
        return str(self._lineno)

    @classmethod
    def from_function(cls, py_func: Callable[..., Any], py_file: str) -> _KernelLocator:
        return cls(py_func, py_file)


class _KernelCacheImpl(CompileResultCacheImpl):
    _locator_classes = [_KernelLocator]


class _FunctionCache(FunctionCache):
    _impl_class = _KernelCacheImpl


class KernelCache:
    """The disk cache of one kernel, built on its first load or save (so importing a module does no I/O).

    It implements numba's per-dispatcher cache protocol (``load_overload``,
    ``save_overload``, ``flush``, ``enable``, ``disable``, ``cache_path``) and
    delegates to a numba ``FunctionCache`` whose locator is :class:`_KernelLocator`.

    Args:
        py_func: The kernel's Python function.
    """

    def __init__(self, py_func: Callable[..., Any]) -> None:
        self._py_func = py_func
        self._cache: FunctionCache | None = None
        self._enabled = True

    def _real(self) -> FunctionCache:
        if self._cache is None:
            self._cache = _FunctionCache(self._py_func)
            if not self._enabled:
                self._cache.disable()
        return self._cache

    @property
    def cache_path(self) -> str:
        """The folder of this kernel's index and data files."""
        return str(self._real().cache_path)

    def load_overload(self, sig: Any, target_context: Any) -> Any:
        """numba: the cached compile result of ``sig``, or None."""
        return self._real().load_overload(sig, target_context)

    def save_overload(self, sig: Any, data: Any) -> None:
        """numba: store the compile result of ``sig``."""
        self._real().save_overload(sig, data)

    def enable(self) -> None:
        """numba: use the cache."""
        self._enabled = True
        if self._cache is not None:
            self._cache.enable()

    def disable(self) -> None:
        """numba: do not use the cache."""
        self._enabled = False
        if self._cache is not None:
            self._cache.disable()

    def flush(self) -> None:
        """numba: forget the index (a no-op before the first use)."""
        if self._cache is not None:
            self._cache.flush()


def njit(fn: F) -> F:
    """Compile ``fn`` in nopython mode, cached on disk in its package's digest folder, without fastmath.

    fastmath stays off so compiled and interpreted runs agree to the last bit on
    the operations IEEE 754 defines (no reassociation), which the equivalence
    tests rely on. Under ``NUMBA_DISABLE_JIT=1`` ``fn`` itself is returned.
    """
    disp = numba.njit(fn)
    if isinstance(disp, numba.core.dispatcher.Dispatcher) and os.path.exists(inspect.getfile(fn)):
        disp._cache = KernelCache(fn)  # type: ignore[attr-defined]  # the slot cache=True would fill
    return cast(F, disp)


class KernelEntry:
    """One kernel called through the entry point of its compiled overload, resolved per fingerprint of ``key``.

    For a caller that passes arguments whose types are fixed by its own
    construction (state arrays it owns, scratch arrays, a fresh ``np.empty``
    of one shape) together with some whose types may change between calls
    (the tick's inputs: a caller's arrays may be read-only or strided):
    ``entry(key, *args)`` runs ``kernel(*args)``, resolving the overload
    through the dispatcher (compiled or loaded from the disk cache as for a
    plain call) the first time ``key``'s numba fingerprint is seen, and
    calling its entry point directly after that. ``key`` must hold every
    argument (or the tuple holding it) whose type is not fixed by the caller;
    the fingerprint (numba's own, computed in C) is what the dispatcher
    computes for a tuple argument. Under ``NUMBA_DISABLE_JIT=1`` the kernel is
    a plain function and is called as such.

    Args:
        kernel: A kernel made by :func:`njit`.
    """

    def __init__(self, kernel: Callable[..., Any]) -> None:
        self._kernel = kernel
        self._compiled = isinstance(kernel, numba.core.dispatcher.Dispatcher)
        self._entries: dict[bytes, Callable[..., Any]] = {}

    def __call__(self, key: Any, *args: Any) -> Any:
        """``kernel(*args)``; ``key``: the arguments whose types may change between calls (see the class)."""
        if not self._compiled:
            return self._kernel(*args)
        try:
            fp = compute_fingerprint(key)
        except (TypeError, ValueError, NotImplementedError):  # a type numba fingerprints in Python only
            return self._kernel(*args)  # the dispatcher types it (or reports why it cannot)
        entry = self._entries.get(fp)
        if entry is None:
            entry = self._resolve(args)
            self._entries[fp] = entry
        return entry(*args)

    def _resolve(self, args: tuple[Any, ...]) -> Callable[..., Any]:
        """The entry point of the overload for ``args``' types (compiled or loaded from the cache when new)."""
        kernel = cast(Any, self._kernel)
        sig = tuple(numba.typeof(a, Purpose.argument) for a in args)
        return cast(Callable[..., Any], kernel.compile(sig))
