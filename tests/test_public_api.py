"""The public API is small and honest: every exported name resolves, the top level holds at most 15 concepts."""

import importlib
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

PACKAGES = [
    "forcectl",
    "forcectl.twin",
    "forcectl.admittance",
    "forcectl.hal",
    "forcectl.sim",
    "forcectl.io",
    "forcectl.safety",
    "forcectl.study",
]


@pytest.mark.parametrize("name", PACKAGES)
def test_every_exported_name_resolves(name):
    mod = importlib.import_module(name)
    assert hasattr(mod, "__all__") and mod.__all__, f"{name} has no __all__"
    assert len(set(mod.__all__)) == len(mod.__all__), f"{name}.__all__ repeats a name"
    for attr in mod.__all__:
        assert hasattr(mod, attr), f"{name}.__all__ names {attr!r}, which does not exist"


def test_top_level_is_small():
    import forcectl

    assert len(forcectl.__all__) <= 15, f"forcectl.__all__ has {len(forcectl.__all__)} names: {forcectl.__all__}"
    public = {
        n
        for n, v in vars(forcectl).items()
        if not n.startswith("_") and not isinstance(v, type(sys)) and n != "annotations"
    }
    assert public <= set(forcectl.__all__), f"top-level names outside __all__: {sorted(public - set(forcectl.__all__))}"


def test_moved_names_stay_importable_from_their_modules():
    from forcectl.config import AdmittanceParams, GainParams, Structure  # noqa: F401
    from forcectl.errors import ConfigError, InputError, SafetyFault, SolverError  # noqa: F401
    from forcectl.gains import GainSchedule, GainState  # noqa: F401
    from forcectl.metrics import SessionMetrics, derive_thresholds, pool_metrics  # noqa: F401
    from forcectl.safety import SafetySupervisor  # noqa: F401
    from forcectl.study import AnatomySource, StudyResult  # noqa: F401


def test_version_everywhere_the_same():
    import forcectl

    assert isinstance(forcectl.__version__, str) and forcectl.__version__[0].isdigit()
    proc = subprocess.run(
        [sys.executable, "-m", "forcectl", "--version"], cwd=ROOT, capture_output=True, text=True, timeout=120
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == f"forcectl {forcectl.__version__}"
    assert 'version = { attr = "forcectl.__version__" }' in (ROOT / "pyproject.toml").read_text(encoding="utf-8")


def test_hal_exports_the_concepts_and_helpers_stay_in_their_modules():
    import forcectl.hal as hal

    assert len(hal.__all__) <= 20, f"forcectl.hal.__all__ has {len(hal.__all__)} names: {hal.__all__}"
    public = {n for n, v in vars(hal).items() if not n.startswith("_") and not isinstance(v, type(sys))}
    public.discard("annotations")
    assert public <= set(hal.__all__), f"forcectl.hal names outside __all__: {sorted(public - set(hal.__all__))}"
    for concept in ("Robot", "ForceSensor", "Clock", "JointState", "WrenchSample", "NetFTSensor", "SimulatedREMS"):
        assert concept in hal.__all__
    from forcectl.hal.base import STATUS_OK, status_names  # noqa: F401
    from forcectl.hal.filters import LowPass  # noqa: F401
    from forcectl.hal.replay import sample_columns  # noqa: F401
    from forcectl.hal.wrench import WrenchModel  # noqa: F401


_IMPORT_EVERYTHING = """
import importlib, json, os, pkgutil, sys
import numba
before = {k: repr(v) for k, v in vars(numba.config).items() if k.isupper()}
import forcectl
names = sorted(m.name for m in pkgutil.walk_packages(forcectl.__path__, "forcectl.") if not m.name.endswith("__main__"))
for name in names:
    importlib.import_module(name)
after = {k: repr(v) for k, v in vars(numba.config).items() if k.isupper()}
from forcectl import _jit
print(json.dumps({
    "modules": len(names),
    "config_changed": sorted(k for k in before.keys() | after.keys() if before.get(k) != after.get(k)),
    "cache_decided": _jit.kernel_folder.cache_info().currsize,
}))
"""


def _tree(folder: Path) -> set[str]:
    return {str(p.relative_to(folder)) for p in folder.rglob("*")}


def test_importing_every_module_only_loads_code(tmp_path):
    """In a fresh process, importing every module of forcectl writes no file and leaves numba's configuration alone.

    Home, cache and temporary folders point into ``tmp_path`` (as does the
    working folder), so a file created or pruned anywhere a library would put
    one shows up; the kernel cache folder must not even be decided.
    """
    import json
    import os

    home, cwd, tmp = tmp_path / "home", tmp_path / "cwd", tmp_path / "tmp"
    for folder in (home, cwd, tmp):
        folder.mkdir()
    (tmp / "forcectl-numba" / "0123456789abcdef").mkdir(parents=True)  # an old digest folder: not pruned at import
    env = {k: v for k, v in os.environ.items() if not k.startswith("NUMBA_") and k != "XDG_CACHE_HOME"}
    env.update(HOME=str(home), TMPDIR=str(tmp), PYTHONPATH=str(ROOT), PYTHONDONTWRITEBYTECODE="1")
    before = {f: _tree(f) for f in (home, cwd, tmp)}
    proc = subprocess.run(
        [sys.executable, "-c", _IMPORT_EVERYTHING], cwd=cwd, env=env, capture_output=True, text=True, timeout=240
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["modules"] > 50, out
    assert out["config_changed"] == [], f"importing forcectl changed numba.config: {out['config_changed']}"
    assert out["cache_decided"] == 0, "a kernel cache folder was decided at import"
    for folder, files in before.items():
        assert _tree(folder) == files, f"importing forcectl changed {folder.name}/: {_tree(folder) ^ files}"
