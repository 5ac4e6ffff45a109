"""The kernels' disk cache: keyed by every kernel module, pruned, placed where it can be written."""

import os
import time

from forcectl import _jit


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


def test_library_kernels_use_the_digest_folder():
    import numba

    folder = numba.config.CACHE_DIR
    assert os.path.basename(folder) == _jit.DIGEST and os.path.isdir(folder)
    assert os.path.basename(os.path.dirname(folder)) == "forcectl-numba"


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
