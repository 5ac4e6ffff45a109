"""The parallel run's schedule (``serial_first``): serial tests first and alone, then module by module on all workers."""

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

pytest.importorskip("xdist")

HERE = Path(__file__).resolve().parent

LOG = textwrap.dedent(
    """
    import json, os, time
    import pytest

    @pytest.fixture(autouse=True)
    def log(request):
        start = time.time()
        yield
        time.sleep(0.2)
        with open(os.environ["SCHEDULE_LOG"], "a") as fh:
            fh.write(json.dumps([request.node.nodeid, os.getpid(), start, time.time()]) + "\\n")
    """
)


def _project(root: Path) -> None:
    (root / "pytest.ini").write_text(
        "[pytest]\naddopts = -p no:cacheprovider --strict-markers\nmarkers =\n    serial: alone\n    slow: long\n"
    )
    (root / "conftest.py").write_text((HERE / "conftest.py").read_text() + LOG)
    (root / "test_all_serial.py").write_text(
        "import pytest\npytestmark = pytest.mark.serial\n\ndef test_s1():\n    pass\n\ndef test_s2():\n    pass\n"
    )
    (root / "test_mixed.py").write_text(
        "import pytest\n\n@pytest.mark.serial\ndef test_s3():\n    pass\n\ndef test_plain():\n    pass\n"
    )
    for k in range(4):
        (root / f"test_m{k}.py").write_text("def test_a():\n    pass\n\ndef test_b():\n    pass\n")
    (root / "test_z_long.py").write_text("import pytest\n\n@pytest.mark.slow\ndef test_long():\n    pass\n")


def test_serial_tests_run_first_alone_then_modules_spread_over_the_workers(tmp_path):
    _project(tmp_path)
    log = tmp_path / "log.jsonl"
    env = {**os.environ, "SCHEDULE_LOG": str(log), "PYTHONPATH": str(HERE)}
    proc = subprocess.run(
        [sys.executable, "-m", "pytest", "-n", "2", "-q", str(tmp_path)],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=240,
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    runs = [json.loads(line) for line in log.read_text().splitlines()]
    assert len(runs) == 13
    serial = [r for r in runs if r[0].split("::")[1].startswith("test_s")]
    others = [r for r in runs if r not in serial]
    assert len(serial) == 3 and len({r[1] for r in serial}) == 1  # one worker ran them, one after the other
    serial_end = max(r[3] for r in serial)
    assert min(r[2] for r in serial) < min(r[2] for r in others)  # first
    assert all(r[2] >= serial_end for r in others), "a test ran while the serial tests were running"
    assert len({r[1] for r in others}) == 2  # then both workers
    after = sorted((r for r in others if r[1] == serial[0][1]), key=lambda r: r[2])
    assert after[0][0] == "test_z_long.py::test_long"  # the module with a slow test first, though collected last
    for k in range(4):  # a module's tests stay on one worker: its module fixtures are built once
        assert len({r[1] for r in others if r[0].startswith(f"test_m{k}.py")}) == 1
