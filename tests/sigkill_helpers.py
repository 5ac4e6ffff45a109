"""Run a recording writer in a real subprocess and kill it with SIGKILL at a known point (test helper)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path


def run_and_sigkill(
    script: str, path: Path, progress: Path, timeout_s: float = 60.0, args: tuple[str, ...] = ()
) -> float:
    """Start ``python -c script path progress *args``, wait for "ready", freeze it, SIGKILL it.

    The child writes the time of its last written tick to ``progress`` as it goes.
    The child is frozen with SIGSTOP until ``progress`` holds a readable value,
    then killed. Returns that last written time [s]; asserts the child died by SIGKILL.
    """
    cmd = [sys.executable, "-c", script, str(path), str(progress), *args]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None and proc.stdout.readline().strip() == "ready"
        os.kill(proc.pid, signal.SIGSTOP)
        last_t = None
        while last_t is None:
            try:
                last_t = float(progress.read_text())
            except (FileNotFoundError, ValueError):  # not written yet, or caught mid-write
                os.kill(proc.pid, signal.SIGCONT)
                os.kill(proc.pid, signal.SIGSTOP)
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGKILL)  # never leave the writer running if the test failed early
            os.kill(proc.pid, signal.SIGCONT)
        proc.wait(timeout=timeout_s)
    assert proc.returncode == -signal.SIGKILL
    return last_t
