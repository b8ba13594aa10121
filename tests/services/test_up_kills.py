"""Each restart path under a real `proctor up --actors 2`: kill -9 one service mid-run (its pid from
<run-dir>/pids.json); `proctor up` restarts it, logs and counts it, and the run ends with exit 0 and a
complete summary.json. (That nothing is lost is tests/services/learner's and actor's business.)"""
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from common.transport import free_tcp_endpoint

ROOT = Path(__file__).resolve().parents[2]
STEPS = 1500


def read_json(path: Path) -> dict | None:
    try:
        return json.loads(path.read_text())
    except (FileNotFoundError, json.JSONDecodeError):
        return None


def metrics_rows(run_dir: Path) -> int:
    path = run_dir / "evaluator" / "metrics.jsonl"
    return sum(1 for line in path.read_text().splitlines() if line.strip()) if path.exists() else 0


def wait_for(predicate, what: str, up: subprocess.Popen, timeout: float):
    """Poll `predicate` until truthy (returned); fail if `up` ends first or after `timeout` s."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        value = predicate()
        if value:
            return value
        if up.poll() is not None:
            raise AssertionError(f"proctor up ended (exit {up.returncode}) while waiting for {what}")
        time.sleep(0.1)
    raise AssertionError(f"timed out after {timeout:g} s waiting for {what}")


class UpRun:
    """A `proctor up` child with its output collected in a thread (so its pipe never fills)."""

    def __init__(self, run_dir: Path):
        self.run_dir = run_dir
        argv = [sys.executable, "-m", "services.run", "up", "--actors", "2", "--steps", str(STEPS), "--router",
                free_tcp_endpoint(), "--run-dir", str(run_dir), "--compose", str(ROOT / "compose.yaml")]
        self.proc = subprocess.Popen(argv, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        self.lines: list[str] = []
        self._reader = threading.Thread(target=lambda: self.lines.extend(self.proc.stdout), daemon=True)
        self._reader.start()

    def output(self) -> str:
        return "".join(self.lines)

    def finish(self, timeout: float) -> int:
        code = self.proc.wait(timeout)
        self._reader.join(10)
        return code

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(60)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()


@pytest.mark.slow  # process kills: a whole `proctor up` run per victim, 1-1.5 min each
@pytest.mark.timeout(900)
@pytest.mark.parametrize("victim", ["router", "evaluator", "supervisor", "actor-1", "learner"])
def test_up_restarts_a_service_killed_with_sigkill_and_the_run_completes(tmp_path, victim):
    run_dir = tmp_path / "run"
    up = UpRun(run_dir)
    try:
        pids = wait_for(lambda: read_json(run_dir / "pids.json"), "pids.json", up.proc, 60)
        assert {"up", "router", "learner", "supervisor", "evaluator", "actor-0", "actor-1"} <= set(pids)
        wait_for(lambda: metrics_rows(run_dir) >= 2, "two evaluations (the run is under way)", up.proc, 400)
        rows_before = metrics_rows(run_dir)
        t_kill = time.monotonic()
        os.kill(pids[victim], signal.SIGKILL)
        new = wait_for(lambda: (p := read_json(run_dir / "pids.json")) and p[victim] != pids[victim] and p,
                       f"a new {victim} pid in pids.json", up.proc, 60)
        t_new = time.monotonic() - t_kill
        wait_for(lambda: metrics_rows(run_dir) > rows_before or up.proc.poll() is not None,
                 "an evaluation after the kill", up.proc, 400)
        t_eval = time.monotonic() - t_kill
        print(f"kill -9 {victim}: restarted (new pid {new[victim]}) after {t_new:.2f} s; next evaluation "
              f"{t_eval:.1f} s after the kill")
        code = up.finish(600)
    finally:
        up.stop()
    out = up.output()
    assert code == 0, out[-6000:]
    assert f"[up] restarting {victim} (exit -9, attempt 1)" in out, out[-6000:]
    restarts = read_json(run_dir / "restarts.json")
    assert restarts["restarts"][victim] >= 1 and restarts["events"][0]["service"] == victim
    assert restarts["events"][0]["exit"] == -9
    summary = read_json(run_dir / "summary.json")
    assert summary["complete"] is True and summary["topology"] == "up", summary
    assert summary["env_steps"] >= STEPS and summary["final_return"] is not None, summary
    codes = read_json(run_dir / "exit_codes.json")
    assert codes["learner"] == 0 and codes[victim] in (0, -signal.SIGTERM), codes
