"""docs/deploy.md's "one Zenoh router per host": a host router (`proctor router --config` with a
`connect` endpoint) chained to a central router, real processes on loopback; puts and queries cross
both routers both ways, and the chain comes back after the central router restarts."""
import json
import subprocess
import sys
import time
from pathlib import Path

import pytest

from common.protocol import Keys
from common.transport import TransportConfig, free_tcp_endpoint, open_session

ROOT = Path(__file__).resolve().parents[2]


def start_router(listen: str, config: Path | None = None) -> subprocess.Popen:
    argv = [sys.executable, "-m", "services.run", "router", "--listen", listen] + (["--config", str(config)] if config else [])
    proc = subprocess.Popen(argv, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    line = proc.stdout.readline()  # "[router] listening on ..." once it is up
    assert "listening on" in line, line
    return proc


def stop(proc: subprocess.Popen) -> None:
    proc.terminate()
    try:
        proc.wait(10)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(5)


def wait_for(predicate, what: str, timeout: float = 30.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return
        time.sleep(0.05)
    raise AssertionError(f"timed out after {timeout:g} s waiting for {what}")


def host_router_config(tmp_path: Path, central: str) -> Path:
    """The host router's config of docs/deploy.md (JSON is JSON5)."""
    path = tmp_path / "host-router.json5"
    path.write_text(json.dumps({"mode": "router", "connect": {"endpoints": [central]},
                                "listen": {"endpoints": ["tcp/127.0.0.1:7447"]},
                                "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}}}))
    return path


@pytest.mark.timeout(120)
def test_actor_host_router_chained_to_the_central_router(tmp_path):
    central, host = free_tcp_endpoint(), free_tcp_endpoint()
    K = Keys()
    routers = {"central": start_router(central)}
    try:
        routers["host"] = start_router(host, host_router_config(tmp_path, central))
        with open_session(TransportConfig(router=central)) as learner_side, \
                open_session(TransportConfig(router=host)) as actor_side:
            got_transitions, got_weights = [], []
            learner_side.declare_subscriber(K.transitions("*"), lambda s: got_transitions.append(s.payload.to_bytes()))
            actor_side.declare_subscriber(K.weights, lambda s: got_weights.append(s.payload.to_bytes()))
            queryable = learner_side.declare_queryable(K.weights, lambda q: q.reply(K.weights, b"v1"))

            def exchange(tag: bytes) -> None:
                pub_t = actor_side.declare_publisher(K.transitions("actor-3"))
                pub_w = learner_side.declare_publisher(K.weights)
                wait_for(lambda: (pub_t.put(tag), pub_w.put(tag), tag in got_transitions and tag in got_weights)[-1],
                         f"{tag!r} across both routers")
                replies = [r.ok.payload.to_bytes() for r in actor_side.get(K.weights, timeout=5.0) if r.ok is not None]
                assert replies == [b"v1"]

            exchange(b"first")
            stop(routers.pop("central"))  # the central router goes away and comes back on its endpoint
            routers["central"] = start_router(central)
            exchange(b"after the restart")  # the host router and the sessions reconnected by themselves
            queryable.undeclare()
    finally:
        for proc in routers.values():
            stop(proc)
