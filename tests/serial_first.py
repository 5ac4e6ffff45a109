"""How the suite shares the machine's cores: pytest-xdist workers, and the tests marked ``serial`` alone first.

The suite's command (the README's, ``.ci/run``) runs it on ``-n auto``
workers: one per core. Work goes out one test module at a time, so a module's module-scoped fixtures are built once. A
test marked ``@pytest.mark.serial`` is one whose result depends on having the
machine to itself: it waits on the wall clock (pacing, deadlines, watchdogs,
timeouts), kills processes, starts its own Dask workers or drives a browser.
Those tests run first, one after the other on one worker, while every other
worker waits; only when the last of them has finished do the other modules
start, on all workers. Modules holding a ``slow`` test are handed out before
the others, so no long module is left for the end while the other workers idle.

The plugin is registered by ``conftest.py`` when pytest-xdist is installed; with
``-n 0`` (or without xdist) everything runs in one process in collection order
and the marks change nothing.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import pytest
from xdist.scheduler import LoadGroupScheduling

SERIAL = "serial"  # the marker, and the xdist group its tests travel in


def mark_serial_group(items: list[pytest.Item]) -> None:
    """Worker side: put every ``serial`` test into one xdist group; order the modules, longest first.

    Modules holding a ``slow`` test come first, then the modules with more
    tests; the order within a module stays. The group name is what tells the
    controller which tests are serial (it sees only node ids and group names).
    """
    count: dict[str, int] = {}
    slow: set[str] = set()
    for item in items:
        module = _module(item.nodeid)
        count[module] = count.get(module, 0) + 1
        if item.get_closest_marker("slow") is not None:
            slow.add(module)
        if item.get_closest_marker(SERIAL) is not None:
            item.add_marker(pytest.mark.xdist_group(SERIAL))
    items.sort(key=lambda item: (_module(item.nodeid) not in slow, -count[_module(item.nodeid)]))  # a stable sort


def _module(nodeid: str) -> str:
    return nodeid.split("::", 1)[0]


class SerialFirstScheduling(LoadGroupScheduling):
    """xdist scheduler: the ``serial`` group alone on one worker, then module by module on all workers."""

    def __init__(self, config: pytest.Config, log: Any = None) -> None:
        super().__init__(config, log)
        config.option.loadscopereorder = False  # the workers ordered the modules (mark_serial_group): keep it
        self._serial_node: Any = None  # the worker running the serial group

    def _split_scope(self, nodeid: str) -> str:
        """The unit of work: the xdist group of a grouped test, else its module."""
        scope = super()._split_scope(nodeid)
        return scope if scope != nodeid else _module(nodeid)

    @property
    def _serial_running(self) -> bool:
        if self._serial_node is None:
            return False
        unit = self.assigned_work.get(self._serial_node, {}).get(SERIAL, {})
        return not all(unit.values())

    def _assign_work_unit(self, node: Any) -> None:
        if SERIAL in self.workqueue and self._serial_node is None:
            self._serial_node = node
            self.workqueue.move_to_end(SERIAL, last=False)
            super()._assign_work_unit(node)
            if self.workqueue:  # a worker runs a test only once it knows the next: give it one
                super()._assign_work_unit(node)
            return
        if self._serial_running and node is not self._serial_node:
            return  # the other workers wait while the serial tests run
        super()._assign_work_unit(node)

    def mark_test_complete(self, node: Any, item_index: int, duration: float = 0) -> None:
        """Record a finished test; when the serial group has just finished, start the waiting workers."""
        was_running = self._serial_running
        super().mark_test_complete(node, item_index, duration)
        if was_running and not self._serial_running:
            for other in self.nodes:
                if other is not node:
                    self._reschedule(other)
                    self._reschedule(other)  # two units, as xdist does at the start

    def remove_node(self, node: Any) -> str | None:
        """A worker went away: if it held the serial group, the group is handed out again (alone)."""
        if node is self._serial_node:
            self._serial_node = None
        return super().remove_node(node)


class SerialFirstPlugin:
    """Registered on the controller and the workers when pytest-xdist is installed."""

    @pytest.hookimpl(tryfirst=True)
    def pytest_xdist_make_scheduler(self, config: pytest.Config, log: Any) -> SerialFirstScheduling | None:
        """Controller: the suite's ``--dist loadgroup`` is :class:`SerialFirstScheduling`."""
        if config.getvalue("dist") == "loadgroup":
            return SerialFirstScheduling(config, log)
        return None

    def pytest_configure_node(self, node: Any) -> None:
        """Controller: tell each worker to report the groups (a worker parses the original command line)."""
        node.workerinput[_WORKER_FLAG] = node.config.getvalue("dist") == "loadgroup"

    @pytest.hookimpl(trylast=True)
    def pytest_collection_modifyitems(self, config: pytest.Config, items: list[pytest.Item]) -> None:
        """Worker: tag the serial tests and order the modules (after every other hook has run)."""
        if getattr(config, "workerinput", {}).get(_WORKER_FLAG):
            config.option.loadgroup = True  # xdist then sends each test's group with the collection
            mark_serial_group(items)


_WORKER_FLAG = "forcectl_serial_first"


__all__: Sequence[str] = ("SERIAL", "SerialFirstPlugin", "SerialFirstScheduling", "mark_serial_group")
