"""The kernels' disk cache: keyed by every kernel module, pruned, placed where it can be written, decided per kernel."""

import os
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from forcectl import _jit

ROOT = Path(__file__).resolve().parents[1]


def _package(tmp_path):
    root = tmp_path / "pkg"
    (root / "sub").mkdir(parents=True)
    (root / "a.py").write_text("from ._jit import njit\n@njit\ndef f(x):\n    return x\n")
    (root / "sub" / "b.py").write_text("@njit\ndef g(x):\n    return f(x)\n")
    (root / "plain.py").write_text("def h():\n    return 1\n")
    return root


def test_digest_follows_every_kernel_module_and_only_those(tmp_path):
    root = _package(tmp_path)
    d0 = _jit.kernel_digest(root)
    assert d0 == _jit.kernel_digest(root)
    (root / "plain.py").write_text("def h():\n    return 2  # no kernel here\n")
    assert _jit.kernel_digest(root) == d0
    b = root / "sub" / "b.py"
    b.write_text("@njit\ndef g(x):\n    return f(x) + 1\n")  # a callee's module changed: new cache
    d1 = _jit.kernel_digest(root)
    assert d1 != d0
    st = b.stat()
    os.utime(b, ns=(st.st_atime_ns, st.st_mtime_ns + 1_000_000))  # touched only
    assert _jit.kernel_digest(root) not in (d0, d1)


def test_cache_dir_under_numba_cache_dir_and_pruned(tmp_path, monkeypatch):
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
    parent = tmp_path / "forcectl-numba"
    old = time.time() - 2 * _jit._STALE_S
    for i in range(5):
        d = parent / f"old{i}"
        d.mkdir(parents=True)
        os.utime(d, (old + i, old + i))
    fresh = parent / "recent"
    fresh.mkdir()
    here = _jit.cache_dir("abc")
    assert here == parent / "abc" and here.is_dir()
    left = sorted(p.name for p in parent.iterdir())
    assert "abc" in left and "recent" in left  # in use or recently used: kept
    assert left == sorted(["abc", "recent", "old4"])  # the newest 3 in all, stale ones beyond removed


def test_unwritable_bases_are_skipped(tmp_path, monkeypatch):
    blocked = tmp_path / "file"
    blocked.write_text("not a folder")
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(blocked))
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert _jit.cache_dir("d1") == tmp_path / "xdg" / "forcectl-numba" / "d1"


def test_no_home_folder_falls_back_to_the_temporary_folder(tmp_path, monkeypatch):
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    monkeypatch.delenv("XDG_CACHE_HOME", raising=False)
    monkeypatch.setattr(_jit.os.path, "expanduser", lambda p: p)  # "~" stays "~": no home
    monkeypatch.setattr(_jit.tempfile, "gettempdir", lambda: str(tmp_path))
    assert _jit.cache_dir("d2") == tmp_path / "forcectl-numba" / "d2"


def _run(code, env_extra, cwd):
    env = {k: v for k, v in os.environ.items() if k not in ("NUMBA_CACHE_DIR", "NUMBA_DISABLE_JIT")}
    env.update(env_extra)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), str(cwd)])
    proc = subprocess.run(
        [sys.executable, "-c", textwrap.dedent(code)], cwd=cwd, env=env, capture_output=True, text=True, timeout=240
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc.stdout.strip()


def test_a_library_kernel_caches_in_its_digest_folder():
    from forcectl.classifier import RULE_DTYPE, _best_k

    _best_k(np.array([0.5e-3, 2e-3]), np.zeros(2, dtype=RULE_DTYPE), True)
    folder = Path(_best_k.stats.cache_path)
    expected = _jit.kernel_folder(_jit.package_root(_jit.__file__))
    assert folder.parent == expected and expected.parent.name == "forcectl-numba"
    assert expected.name == _jit.kernel_digest(_jit.package_root(_jit.__file__))
    assert any(folder.glob("classifier._best_k-*.nbi")), "the kernel's index file is in the digest folder"


def test_import_forcectl_has_no_side_effects(tmp_path):
    """No hashing, no cache folder created or pruned, numba's global configuration untouched."""
    cache, xdg = tmp_path / "numba", tmp_path / "xdg"
    out = _run(
        """
        import numba
        before = numba.config.CACHE_DIR
        import forcectl, forcectl.admittance, forcectl.hal, forcectl.safety, forcectl.sim, forcectl.study
        import forcectl.twin, forcectl.io, forcectl.controller, forcectl.metrics, forcectl.report, forcectl.cli
        from forcectl import _jit
        assert numba.config.CACHE_DIR == before, (numba.config.CACHE_DIR, before)
        assert _jit.kernel_folder.cache_info().currsize == 0, "a cache folder was decided at import"
        print("ok")
        """,
        {"NUMBA_CACHE_DIR": str(cache), "XDG_CACHE_HOME": str(xdg)},
        tmp_path,
    )
    assert out == "ok"
    assert not cache.exists() and not xdg.exists(), "importing forcectl created a cache folder"


def test_another_numba_library_does_not_cache_into_forcectl_folder(tmp_path):
    other = tmp_path / "otherlib"
    other.mkdir()
    (other / "__init__.py").write_text("")
    (other / "mod.py").write_text("import numba\n\n@numba.njit(cache=True)\ndef twice(x):\n    return 2.0 * x\n")
    xdg = tmp_path / "xdg"
    out = _run(
        """
        import numpy as np
        import numba
        from pathlib import Path
        from forcectl import _jit
        from forcectl.classifier import RULE_DTYPE, _best_k
        _best_k(np.array([0.5e-3, 2e-3]), np.zeros(2, dtype=RULE_DTYPE), True)
        from otherlib.mod import twice
        assert twice(2.0) == 4.0
        print(_best_k.stats.cache_path)
        print(twice.stats.cache_path)
        """,
        {"XDG_CACHE_HOME": str(xdg)},
        tmp_path,
    )
    ours, theirs = (Path(line) for line in out.splitlines())
    assert xdg in ours.parents
    assert xdg not in theirs.parents and theirs == other / "__pycache__"
    assert not list((xdg / "forcectl-numba").rglob("mod.twice*")), "the other library cached into forcectl's folder"
    assert list((other / "__pycache__").glob("mod.twice*.nbi"))


def test_a_changed_callee_module_is_never_run_stale(tmp_path):
    """A kernel calling another module's kernel recompiles when that module changes (numba alone would not)."""
    pkg = tmp_path / "kpkg"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "a.py").write_text("from forcectl._jit import njit\n\n@njit\ndef f(x):\n    return x + 1.0\n")
    (pkg / "b.py").write_text(
        "from forcectl._jit import njit\n\nfrom .a import f\n\n@njit\ndef g(x):\n    return f(x) * 10.0\n"
    )
    code = "from kpkg.b import g\nprint(g(1.0))\n"
    env = {"XDG_CACHE_HOME": str(tmp_path / "xdg")}
    assert _run(code, env, tmp_path) == "20.0"
    assert _run(code, env, tmp_path) == "20.0"  # loaded from the cache
    a = pkg / "a.py"
    a.write_text("from forcectl._jit import njit\n\n@njit\ndef f(x):\n    return x + 2.0\n")
    st = a.stat()
    os.utime(a, ns=(st.st_atime_ns, st.st_mtime_ns + 2_000_000_000))
    assert _run(code, env, tmp_path) == "30.0", "g ran the stale compiled f"


def _weighted(state, x, out):
    """A kernel of a fixed state tuple and a per-call input: out = w * x + b, returns the sum."""
    w, b = state
    s = 0.0
    for i in range(x.size):
        out[i] = w[i] * x[i] + b
        s += out[i]
    return s


def test_kernel_entry_calls_the_overload_of_each_input_type():
    import numba

    kernel = numba.njit(_weighted)
    entry = _jit.KernelEntry(kernel)
    state = (np.arange(4.0), 0.5)
    big = np.arange(8.0) * 1.25
    readonly = big[:4].copy()
    readonly.setflags(write=False)
    strided = big[::2]  # another layout: must not be called through the contiguous overload
    for x in (big[:4].copy(), readonly, strided, big[:4].copy()):
        out, expected = np.empty(4), np.empty(4)
        assert entry((x,), state, x, out) == _weighted(state, x, expected)
        assert np.array_equal(out, expected)
    if isinstance(kernel, numba.core.dispatcher.Dispatcher):  # compiled: one overload per layout seen
        assert len(kernel.overloads) == 3


def test_kernel_entry_leaves_unfingerprinted_keys_and_plain_functions_to_their_call():
    import numba

    kernel = numba.njit(_weighted)
    x, out = np.arange(3.0), np.empty(3)
    state = (np.ones(3), 1.0)
    assert _jit.KernelEntry(kernel)((object(),), state, x, out) == 6.0  # the dispatcher's own call
    assert _jit.KernelEntry(_weighted)((x,), state, x, out) == 6.0  # a plain function (NUMBA_DISABLE_JIT=1)
    if isinstance(kernel, numba.core.dispatcher.Dispatcher):  # compiled: numba's typing error, as from a plain call
        with pytest.raises(numba.core.errors.TypingError):
            _jit.KernelEntry(kernel)(("x",), state, "x", out)
