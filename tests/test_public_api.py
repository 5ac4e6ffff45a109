import importlib

import pytest

PACKAGES = [
    "forcectl",
    "forcectl.twin",
    "forcectl.admittance",
    "forcectl.hal",
    "forcectl.sim",
    "forcectl.io",
    "forcectl.safety",
]


@pytest.mark.parametrize("name", PACKAGES)
def test_every_exported_name_resolves(name):
    mod = importlib.import_module(name)
    assert hasattr(mod, "__all__") and mod.__all__, f"{name} has no __all__"
    for attr in mod.__all__:
        assert hasattr(mod, attr), f"{name}.__all__ names {attr!r}, which does not exist"


def test_version():
    import forcectl

    assert isinstance(forcectl.__version__, str)
