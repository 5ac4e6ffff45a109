"""The public API is small and honest: every exported name resolves, the top level holds at most 15 concepts."""

import importlib
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

# Each package's exports, pinned: the concepts a user composes. Helpers stay importable from their
# modules; a name added here is a decision (and needs an entry in the package's docstring).
EXPORTS = {
    "forcectl": [
        "Anatomy",
        "DigitalTwin",
        "ForceCtlError",
        "ForceEstimator",
        "RobotModel",
        "SafetyParams",
        "SituationalAwareController",
        "StructureTable",
        "__version__",
        "compute_metrics",
        "read_recording",
        "run_session",
        "run_study",
        "temporal_bone_phantom",
    ],
    "forcectl.admittance": ["AdmittanceSolver", "JointLimits", "QPBackend", "RobotModel", "SolveResult"],
    "forcectl.hal": [
        "Clock",
        "Fault",
        "FaultInjection",
        "ForceEstimate",
        "ForceEstimator",
        "ForceSensor",
        "JointState",
        "NetFTSensor",
        "ReplayForceSensor",
        "ReplayRobot",
        "Robot",
        "SimClock",
        "SimulatedDrillSensor",
        "SimulatedREMS",
        "SimulatedWristSensor",
        "WallClock",
        "WrenchSample",
    ],
    "forcectl.io": ["Recording", "SessionRecorder", "read_recording"],
    "forcectl.lab": ["Lab", "LabConfig", "LabResult", "RobotBackend", "load_lab_config", "parse_lab_config", "run_lab"],
    "forcectl.metrics": [
        "SessionMetrics",
        "SetMetrics",
        "StructureMetrics",
        "StructureThreshold",
        "ThresholdEstimate",
        "compute_metrics",
        "derive_thresholds",
        "pool_metrics",
    ],
    "forcectl.safety": [
        "CommandLimiter",
        "DeadlineMonitor",
        "FaultLatch",
        "ForceLimitMonitor",
        "FreshnessWatchdog",
        "SafetyLimits",
        "SafetyParams",
        "SafetySupervisor",
        "SensorReading",
        "TickCheck",
        "TickOutcome",
    ],
    "forcectl.sim": [
        "DrillingPlan",
        "DrillingWorld",
        "Material",
        "SessionResult",
        "SimulatedSurgeon",
        "SurgeonProfile",
        "default_materials",
        "run_session",
        "surgeon_profile",
    ],
    "forcectl.study": [
        "AnatomySource",
        "ConditionSummary",
        "PairedTest",
        "SessionOutcome",
        "SessionSpec",
        "StudyResult",
        "run_session_spec",
        "run_study",
    ],
    "forcectl.twin": [
        "Anatomy",
        "BurrContact",
        "BurrDrilling",
        "DigitalTwin",
        "PhantomParams",
        "RigidRegistration",
        "SignedDistanceField",
        "TwinState",
        "drawn_anatomy",
        "load_anatomy",
        "load_mapping",
        "load_slicer_markups",
        "pivot_calibration",
        "register_points",
        "temporal_bone_phantom",
    ],
    "forcectl.view": ["Replay", "SessionView", "Timeline", "ViewSubscriber"],
}
PACKAGES = sorted(EXPORTS)


def _public_namespace(mod: object) -> set[str]:
    """Names a package offers besides its modules: everything without an underscore defined by forcectl.

    Imports of other libraries' names (``Any``, ``Path``) and ``annotations``
    (``from __future__``) are not the package's offer.
    """
    out = set()
    for n, v in vars(mod).items():
        if n.startswith("_") or isinstance(v, type(sys)) or n == "annotations":
            continue
        origin = getattr(v, "__module__", None)
        if isinstance(origin, str) and not origin.startswith("forcectl"):
            continue
        out.add(n)
    return out


def test_every_package_has_a_pinned_all():
    """Every package of forcectl (but the CLI's subcommand package) is pinned above."""
    import pkgutil

    import forcectl

    found = {"forcectl"} | {m.name for m in pkgutil.walk_packages(forcectl.__path__, "forcectl.") if m.ispkg}
    found -= {"forcectl.cli"}  # its interface is the command line (cli/__init__.COMMANDS), not names
    nested = {"forcectl.admittance.robots", "forcectl.twin.loaders"}  # sub-subpackages: helpers of their parent
    assert found - nested == set(EXPORTS), f"packages not pinned: {sorted(found - nested - set(EXPORTS))}"


@pytest.mark.parametrize("name", PACKAGES)
def test_exports_are_pinned(name):
    """The package exports exactly the pinned names, each resolves, and it offers no other name."""
    mod = importlib.import_module(name)
    assert hasattr(mod, "__all__") and mod.__all__, f"{name} has no __all__"
    assert len(set(mod.__all__)) == len(mod.__all__), f"{name}.__all__ repeats a name"
    assert sorted(mod.__all__) == sorted(EXPORTS[name]), (
        f"{name}.__all__ changed: added {sorted(set(mod.__all__) - set(EXPORTS[name]))}, "
        f"removed {sorted(set(EXPORTS[name]) - set(mod.__all__))}"
    )
    for attr in mod.__all__:
        assert hasattr(mod, attr), f"{name}.__all__ names {attr!r}, which does not exist"
    extra = _public_namespace(mod) - set(mod.__all__)
    assert not extra, f"{name} offers names outside __all__ (import them from their modules): {sorted(extra)}"


@pytest.mark.parametrize("name", PACKAGES)
def test_each_export_is_explained(name):
    """The package docstring names each export, and each class or function export has a docstring of its own."""
    import inspect

    mod = importlib.import_module(name)
    doc = mod.__doc__ or ""
    unnamed = [a for a in mod.__all__ if not a.startswith("__") and not re.search(rf"\b{re.escape(a)}\b", doc)]
    assert not unnamed, f"the docstring of {name} does not name {unnamed}"
    for attr in mod.__all__:
        obj = getattr(mod, attr)
        if inspect.isclass(obj) or inspect.isfunction(obj):
            own = obj.__dict__.get("__doc__") if inspect.isclass(obj) else obj.__doc__
            assert own and own.strip(), f"{name}.{attr} has no docstring"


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


# Names that left a package's __all__ (issue 11: helpers stay importable from their modules).
HELPERS = {
    "forcectl.admittance.backends": ["DEFAULT_BACKEND", "available_backends", "make_backend"],
    "forcectl.admittance.robots": ["EXAMPLE_ROBOTS"],
    "forcectl.io.reader": ["EVENT_TOPIC", "META_TOPIC", "TICK_TOPIC"],
    "forcectl.io.recording": ["EVENT_TOPIC", "META_TOPIC", "TICK_TOPIC", "flatten_tick"],
    "forcectl.lab.config": ["BackendConfig", "RunOptions"],
    "forcectl.lab.registry": ["ROBOT_BACKENDS", "SENSOR_BACKENDS", "resolve_factory"],
    "forcectl.metrics.sets": ["SET_NAMES", "SetName"],
    "forcectl.metrics.source": ["MetricsSource", "OperatingColumn", "tick_durations"],
    "forcectl.safety.deadline": ["Clock", "DeadlineStatus"],
    "forcectl.safety.engagement": ["SafetyState"],
    "forcectl.safety.freshness": ["FreshnessState", "SampleCounts"],
    "forcectl.safety.latch": ["TickRecord"],
    "forcectl.safety.limiter": ["LimitReport"],
    "forcectl.safety.readings": ["readings_from"],
    "forcectl.safety.supervisor": ["DEFAULT_ERROR_MASK", "DEFAULT_SATURATION_MASK", "LimitedRobot"],
    "forcectl.sim.materials": ["CORTICAL", "CRITICAL", "TRABECULAR"],
    "forcectl.sim.pacing": ["RateLimiter", "TickStats"],
    "forcectl.sim.plan": ["PlanRegion"],
    "forcectl.sim.runner": ["placement"],
    "forcectl.sim.surgeons": ["PROFILES"],
    "forcectl.sim.world": ["Contact", "WorldState"],
    "forcectl.sim.world_kernel": ["cap_depth", "cap_volume"],
    "forcectl.study.result": ["assemble_study"],
    "forcectl.study.serialise": ["json_safe"],
    "forcectl.study.session": ["fault_counts"],
    "forcectl.study.spec": [
        "ALL_CONDITIONS",
        "CONDITIONS",
        "DEFAULT_PROFILES",
        "NOMINAL_VARIANT",
        "SENSITIVITY_PARAMETERS",
    ],
    "forcectl.study.statistics": ["paired_wilcoxon", "summarise"],
    "forcectl.view.live": ["hold", "start_live_view"],
    "forcectl.view.records": ["record_from_loop_tick"],
}


@pytest.mark.parametrize("module", sorted(HELPERS))
def test_helpers_stay_in_their_modules(module):
    """Each helper is importable from its module, listed in the module's __all__ and named in its package docstring."""
    mod = importlib.import_module(module)
    package = importlib.import_module(module.rsplit(".", 1)[0])
    for name in HELPERS[module]:
        assert hasattr(mod, name), f"{module} has no {name}"
        assert name in getattr(mod, "__all__", [name]), f"{module}.__all__ does not list {name}"
        assert name not in package.__all__, f"{name} is back in {package.__name__}.__all__: unpin it from HELPERS"
        assert re.search(rf"\b{name}\b", package.__doc__ or ""), (
            f"{package.__name__}'s docstring does not say where {name} is"
        )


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
