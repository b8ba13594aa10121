"""Helpers for tests that run services as real processes (`python -m services.run ROLE ...`)."""
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def spawn(*argv, log) -> subprocess.Popen:
    """Start `python -m services.run *argv` from the repository root, its output into `log`."""
    return subprocess.Popen([sys.executable, "-m", "services.run", *argv], cwd=ROOT, stdout=log,
                            stderr=subprocess.STDOUT, env={**os.environ, "OMP_NUM_THREADS": "1"})


def wait_for(predicate, what: str, timeout: float = 90.0, poll: float = 0.05, detail=None):
    """Poll `predicate` every `poll` s until it returns something truthy (returned) or `timeout` s pass:
    then AssertionError naming `what` (and `detail()`, what was last seen, when given)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        value = predicate()
        if value:
            return value
        time.sleep(poll)
    raise AssertionError(f"timed out after {timeout:g} s waiting for {what}" + (f"; {detail()}" if detail else ""))
