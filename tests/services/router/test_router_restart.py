"""The router (`proctor router`, a real process) killed with SIGKILL and started again on the same endpoint:
open client sessions reconnect by themselves, with their subscribers, queryables and liveliness tokens;
a service started while no router listens waits for it (PROCTOR_ZENOH_CONNECT_TIMEOUT_MS=-1, as under
`proctor up`) instead of failing."""
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from common.protocol import Keys
from common.transport import TransportConfig, free_tcp_endpoint, open_session, zenoh_config

ROOT = Path(__file__).resolve().parents[3]
K = Keys()


def start_router(endpoint: str, log) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "services.run", "router", "--listen", endpoint], cwd=ROOT,
                            stdout=log, stderr=subprocess.STDOUT)


def wait_for(predicate, what: str, timeout: float = 30.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return time.monotonic()
        time.sleep(0.05)
    raise AssertionError(f"timed out after {timeout:g} s waiting for {what}")


def test_sessions_retry_a_lost_router_quickly():
    conf = zenoh_config(TransportConfig(router="tcp/127.0.0.1:7447"))
    assert '"period_max_ms":1000' in conf.get_json("connect/retry").replace(" ", "")


@pytest.mark.timeout(120)
def test_sessions_reconnect_with_their_declarations_after_a_router_restart(tmp_path):
    endpoint = free_tcp_endpoint()
    log = (tmp_path / "router.log").open("w")
    router = start_router(endpoint, log)
    tc = TransportConfig(router=endpoint, connect_timeout_ms=20_000)
    try:
        with open_session(tc) as service, open_session(tc) as other:
            got = []
            service.declare_subscriber("test/data", lambda s: got.append(s.payload.to_bytes()))
            service.declare_queryable("test/query", lambda q: q.reply("test/query", b"answer"))
            token = service.liveliness().declare_token(K.alive("test", "0"))  # noqa: F841 (kept declared)
            pub = other.declare_publisher("test/data")

            def delivered() -> bool:
                n = len(got)
                pub.put(b"x")
                time.sleep(0.05)
                return len(got) > n

            def answered() -> bool:
                return any(r.ok is not None for r in other.get("test/query", timeout=0.3))

            def alive() -> bool:
                return any(r.ok is not None for r in other.liveliness().get(K.alive("test", "*"), timeout=0.3))

            wait_for(lambda: delivered() and answered() and alive(), "everything before the restart")
            router.send_signal(signal.SIGKILL)
            router.wait(10)
            assert not answered()  # nobody routes now
            router = start_router(endpoint, log)
            t_start = time.monotonic()
            t_pub = wait_for(delivered, "the subscriber back")
            t_query = wait_for(answered, "the queryable back")
            t_alive = wait_for(alive, "the liveliness token back")
            print(f"after the router restart: subscriber {t_pub - t_start:.2f} s, queryable {t_query - t_start:.2f} s, "
                  f"liveliness {t_alive - t_start:.2f} s")
            assert t_alive - t_start < 15
    finally:
        router.send_signal(signal.SIGTERM)
        router.wait(10)
        log.close()


@pytest.mark.slow  # router process restarts (~15 s)
@pytest.mark.timeout(120)
def test_a_service_started_while_the_router_is_down_waits_for_it(tmp_path):
    endpoint = free_tcp_endpoint()
    logs = {n: (tmp_path / f"{n}.log").open("w") for n in ("evaluator", "router")}
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PROCTOR_ZENOH_CONNECT_TIMEOUT_MS": "-1"}
    evaluator = subprocess.Popen([sys.executable, "-m", "services.run", "evaluator", "--router", endpoint, "--run-dir",
                                  str(tmp_path / "eval"), "--query-timeout", "0.5"],
                                 cwd=ROOT, env=env, stdout=logs["evaluator"], stderr=subprocess.STDOUT)
    router = None
    try:
        # it says it is waiting (after 2 s) and keeps waiting: 10 s is where the default timeout would give up
        wait_for(lambda: "cannot reach the Zenoh router" in (tmp_path / "evaluator.log").read_text(), "its warning", 60)
        assert "waiting for ever" in (tmp_path / "evaluator.log").read_text()
        t_warned = time.monotonic()
        wait_for(lambda: time.monotonic() - t_warned > 9 or evaluator.poll() is not None, "past the 10 s default", 20)
        assert evaluator.poll() is None, (tmp_path / "evaluator.log").read_text()
        router = start_router(endpoint, logs["router"])
        with open_session(TransportConfig(router=endpoint, connect_timeout_ms=20_000)) as s:
            wait_for(lambda: any(r.ok is not None for r in s.liveliness().get(K.alive("evaluator", "*"), timeout=0.5)),
                     "the evaluator's liveliness token", 60)
        assert evaluator.poll() is None
    finally:
        evaluator.send_signal(signal.SIGTERM)
        assert evaluator.wait(30) == 0
        if router is not None:
            router.send_signal(signal.SIGTERM)
            router.wait(10)
        for f in logs.values():
            f.close()
