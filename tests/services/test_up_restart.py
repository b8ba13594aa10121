"""`proctor up`'s restart policy with real processes: small compose files whose services crash on purpose,
a real embedded router, pids.json and restarts.json read while the run goes on."""
import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from common.transport import TransportConfig, free_tcp_endpoint, open_session
from services.up import should_restart
from tests.services.processes import wait_for

ROOT = Path(__file__).resolve().parents[2]


def compose_file(tmp_path: Path, services: dict[str, tuple[str, str]]) -> Path:
    """A compose file with the router and `services`: name -> (restart policy, python code to run)."""
    lines = ["services:", "  zenoh-router:", "    image: eclipse/zenoh:1.10.2", "    restart: on-failure"]
    for name, (restart, code) in services.items():
        script = tmp_path / f"{name}.py"
        script.write_text(textwrap.dedent(code))
        lines += [f"  {name}:", f"    restart: {restart}", f'    command: ["${{PYTHON}}", "{script}"]']
    path = tmp_path / "compose.yaml"
    path.write_text("\n".join(lines) + "\n")
    return path


def start_up(tmp_path: Path, compose: Path, *flags: str, endpoint: str | None = None) -> subprocess.Popen:
    argv = [sys.executable, "-m", "services.run", "up", "--compose", str(compose), "--insecure",
            "--run-dir", str(tmp_path / "run"), "--router", endpoint or free_tcp_endpoint(), *flags]
    return subprocess.Popen(argv, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            env={**os.environ, "PYTHON": sys.executable, "MARK_DIR": str(tmp_path)})


def read_json(path: Path) -> dict | None:
    try:
        return json.loads(path.read_text())
    except (FileNotFoundError, json.JSONDecodeError):
        return None


def finish(up: subprocess.Popen, timeout: float = 90.0) -> str:
    out, _ = up.communicate(timeout=timeout)
    return out


# a service that crashes (exit 3) the first time it runs and exits 0 the second
FLAKY = """
    import os, pathlib, sys
    mark = pathlib.Path(os.environ["MARK_DIR"]) / "flaky-ran"
    if not mark.exists():
        mark.write_text("1")
        sys.exit(3)
"""
# a service that runs until the file `done` exists
SLEEPER = """
    import os, pathlib, time
    done = pathlib.Path(os.environ["MARK_DIR"]) / "done"
    while not done.exists():
        time.sleep(0.05)
"""


def test_restart_follows_compose_policies():
    assert should_restart("on-failure", 1) and should_restart("on-failure", -9)
    assert not should_restart("on-failure", 0) and not should_restart("no", -9)
    assert should_restart("always", 0) and should_restart("unless-stopped", 0)


@pytest.mark.timeout(120)
def test_a_crashed_service_is_restarted_logged_and_counted(tmp_path):
    compose = compose_file(tmp_path, {"flaky": ("on-failure", FLAKY),
                                      "once": ("'no'", "import sys; sys.exit(2)")})
    up = start_up(tmp_path, compose)
    out = finish(up)
    assert up.returncode == 0, out
    assert "[up] restarting flaky (exit 3, attempt 1)" in out
    assert "restarting once" not in out  # restart: "no" (the station's) is never restarted
    restarts = read_json(tmp_path / "run" / "restarts.json")
    assert restarts["restarts"] == {"router": 0, "flaky": 1, "once": 0} and restarts["total"] == 1
    (event,) = restarts["events"]
    assert event["service"] == "flaky" and event["exit"] == 3 and event["attempt"] == 1
    assert 0.4 <= event["down_s"] < 5  # the first backoff is 0.5 s
    assert "[up] restarting flaky (exit 3, attempt 1)" in (tmp_path / "run" / "logs" / "flaky.log").read_text()
    assert json.loads((tmp_path / "run" / "exit_codes.json").read_text()) == {"router": 0, "flaky": 0, "once": 2}


@pytest.mark.timeout(120)
def test_a_crash_loop_stops_the_run_with_exit_1(tmp_path):
    compose = compose_file(tmp_path, {"broken": ("on-failure", "import sys; sys.exit(5)"),
                                      "sleeper": ("on-failure", SLEEPER)})
    up = start_up(tmp_path, compose, "--max-restarts", "2", "--restart-window", "60")
    out = finish(up)
    assert up.returncode == 1, out
    assert "[up] restarting broken (exit 5, attempt 1)" in out and "[up] restarting broken (exit 5, attempt 2)" in out
    assert "broken crashed 3 times within 60 s (last exit 5); stopping the run" in out
    events = read_json(tmp_path / "run" / "restarts.json")["events"]
    assert [e["attempt"] for e in events] == [1, 2]
    assert events[1]["down_s"] >= 0.9  # backoff doubled: 0.5 s, then 1 s
    assert json.loads((tmp_path / "run" / "exit_codes.json").read_text())["sleeper"] != -9  # stopped by SIGTERM


@pytest.mark.slow  # process kills
@pytest.mark.timeout(120)
def test_sigkilled_service_and_router_come_back_and_pids_json_follows(tmp_path):
    endpoint = free_tcp_endpoint()
    compose = compose_file(tmp_path, {"sleeper": ("on-failure", SLEEPER)})
    up = start_up(tmp_path, compose, endpoint=endpoint)
    pids_path = tmp_path / "run" / "pids.json"
    try:
        first = wait_for(lambda: read_json(pids_path), "pids.json", timeout=60.0)
        assert first["up"] == up.pid and set(first) == {"up", "router", "sleeper"}
        for name in ("sleeper", "router"):
            t_kill = time.monotonic()
            os.kill(first[name], signal.SIGKILL)
            pids = wait_for(lambda: (p := read_json(pids_path)) and p[name] != first[name] and p, f"a new {name} pid",
                            timeout=60.0)
            print(f"{name}: new pid in pids.json {time.monotonic() - t_kill:.2f} s after SIGKILL")
            os.kill(pids[name], 0)  # it runs
        with open_session(TransportConfig(router=endpoint, connect_timeout_ms=20_000)):
            pass  # the router is back on the same endpoint
    finally:
        (tmp_path / "done").write_text("")
    out = finish(up)
    assert up.returncode == 0, out
    assert "[up] restarting sleeper (exit -9, attempt 1)" in out and "[up] restarting router (exit -9, attempt 1)" in out
    assert read_json(tmp_path / "run" / "restarts.json")["restarts"] == {"router": 1, "sleeper": 1}


@pytest.mark.timeout(120)
def test_ctrl_c_stops_everything_and_restarts_nothing(tmp_path):
    compose = compose_file(tmp_path, {"sleeper": ("on-failure", SLEEPER)})
    up = start_up(tmp_path, compose)
    pids = wait_for(lambda: read_json(tmp_path / "run" / "pids.json"), "pids.json", timeout=60.0)
    up.send_signal(signal.SIGINT)
    out = finish(up)
    assert up.returncode == 130, out
    assert "restarting" not in out
    for name in ("sleeper", "router"):
        with pytest.raises(ProcessLookupError):
            os.kill(pids[name], 0)
    assert json.loads((tmp_path / "run" / "exit_codes.json").read_text())["sleeper"] == -signal.SIGTERM
