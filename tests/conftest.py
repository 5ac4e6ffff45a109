"""Test configuration. Its presence puts tests/ on sys.path, so shared helpers such as
``sigkill_helpers`` import from any test folder.

``python -m pytest -n auto`` (the README's test command) runs the suite on
parallel pytest-xdist workers, the tests marked ``serial`` alone first (see
``serial_first``); without ``-n`` everything runs in this process as before.
"""

import pytest


def pytest_configure(config: pytest.Config) -> None:
    """Schedule a parallel run serial-first: xdist's default ``load`` becomes the suite's ``loadgroup``.

    Only ``loadgroup`` makes the workers report each test's group, which is how
    the serial tests are recognised; the scheduler itself is
    :class:`serial_first.SerialFirstScheduling`. An explicit other ``--dist``
    (``loadfile``, ``worksteal``, ...) is left as given.
    """
    if not config.pluginmanager.hasplugin("xdist"):
        return
    from serial_first import SerialFirstPlugin

    config.pluginmanager.register(SerialFirstPlugin(), "forcectl-serial-first")
    if config.getoption("dist") == "load" and config.getoption("tx"):
        config.option.dist = "loadgroup"
