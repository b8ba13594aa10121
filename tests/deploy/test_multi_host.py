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


# ---------------------------------------------------------------- the secured router-to-router link
#
# docs/deploy.md's "Security across hosts", for real: the central router runs the deployment's
# secure config (usrpwd, deny-by-default access control) listening with TLS; the host router runs
# proctor.mesh.host_router_config of it (the same dictionary and access control for its local
# sessions, the TLS link up, logging in as `actor`). Sessions log in as the services do.


def secure_pair(tmp_path: Path, actor_password: str | None = None):
    """(central endpoint, host endpoint, credentials, host-router config path) of a secure chain."""
    from common.security import write_deployment_secrets
    from proctor.mesh import host_router_config

    central = "tls/localhost:" + free_tcp_endpoint().rsplit(":", 1)[1]
    files = write_deployment_secrets(tmp_path / "secrets", listen=central, tls_hosts=("localhost", "127.0.0.1"))
    conf = json.loads((tmp_path / "secrets" / "router-secure.json5").read_text())
    password = actor_password if actor_password is not None else Path(files["actor"]).read_text().strip()
    host_conf = tmp_path / f"host-router-{len(list(tmp_path.glob('host-router-*')))}.json5"
    host_conf.write_text(json.dumps(host_router_config(conf, central, password, files["tls_ca"])))
    return central, files, host_conf


def login(files: dict, user: str, router: str) -> TransportConfig:
    return TransportConfig(router=router, user=user, password=Path(files[user]).read_text().strip(),
                           tls_root_ca=files["tls_ca"] if router.startswith("tls/") else None)


def collect(session, key: str) -> list:
    got = []
    session.declare_subscriber(key, lambda s: got.append(s.payload.to_bytes()))
    return got


@pytest.mark.timeout(120)
def test_the_host_router_logs_in_as_an_actor_and_the_central_acl_applies_across_the_link(tmp_path):
    central, files, host_conf = secure_pair(tmp_path)
    host = free_tcp_endpoint()
    K = Keys()
    routers = {"central": start_router(central, tmp_path / "secrets" / "router-secure.json5")}
    try:
        routers["host"] = start_router(host, host_conf)
        with open_session(login(files, "learner", central)) as learner, \
                open_session(login(files, "evaluator", central)) as evaluator, \
                open_session(login(files, "actor", host)) as actor, \
                open_session(login(files, "learner", host)) as learner_on_host, \
                open_session(login(files, "station", central)) as station, \
                open_session(login(files, "actor", host)) as other_actor:
            transitions, weights_at_actor = collect(learner, K.transitions("*")), collect(actor, K.weights)
            weights_at_evaluator = collect(evaluator, K.weights)
            learner.declare_queryable(K.weights, lambda q: q.reply(K.weights, b"v1"))
            pub_t, pub_w = actor.declare_publisher(K.transitions("actor-3")), learner.declare_publisher(K.weights)
            # what an actor does crosses the link both ways: transitions up, weights down, a weights query
            wait_for(lambda: (pub_t.put(b"t"), pub_w.put(b"w"), b"t" in transitions and b"w" in weights_at_actor)[-1],
                     "transitions and weights across the authenticated link")
            replies = [r.ok.payload.to_bytes() for r in actor.get(K.weights, timeout=5.0) if r.ok is not None]
            assert replies == [b"v1"]
            # the host router lets a `learner` login on its host publish weights (its own access
            # control grants the learner that), but the link up is an actor's: the central router
            # drops them, while the central learner's weights keep reaching the evaluator
            rogue = learner_on_host.declare_publisher(K.weights)
            weights_at_evaluator.clear()
            end = time.monotonic() + 3.0
            while time.monotonic() < end:
                rogue.put(b"from the actor host")
                pub_w.put(b"central")
                time.sleep(0.05)
            wait_for(lambda: b"central" in weights_at_evaluator, "the central learner's weights at the evaluator")
            assert b"from the actor host" not in weights_at_evaluator
            # a station's commands on the central host reach an actor behind the host router, while
            # the host router's own access control stops a local actor commanding it
            cmds = collect(other_actor, K.cmd("actor-4"))
            pub_cmd, rogue_cmd = station.declare_publisher(K.cmd("actor-4")), actor.declare_publisher(K.cmd("actor-4"))
            wait_for(lambda: (pub_cmd.put(b"station"), rogue_cmd.put(b"actor"), b"station" in cmds)[-1],
                     "a central station's command at the actor host")
            for _ in range(20):
                rogue_cmd.put(b"actor")
                pub_cmd.put(b"station")
                time.sleep(0.05)
            wait_for(lambda: cmds.count(b"station") >= 20, "the station's commands")
            assert b"actor" not in cmds
    finally:
        for proc in routers.values():
            stop(proc)


@pytest.mark.timeout(120)
def test_a_host_router_with_a_wrong_password_is_refused(tmp_path):
    central, files, good_conf = secure_pair(tmp_path)
    conf = json.loads(good_conf.read_text())
    conf["transport"]["auth"]["usrpwd"]["password"] += "-wrong"
    bad_conf = tmp_path / "host-router-bad.json5"
    bad_conf.write_text(json.dumps(conf))
    good, bad = free_tcp_endpoint(), free_tcp_endpoint()
    K = Keys()
    routers = {"central": start_router(central, tmp_path / "secrets" / "router-secure.json5")}
    try:
        routers["good"] = start_router(good, good_conf)
        routers["bad"] = start_router(bad, bad_conf)
        with open_session(login(files, "learner", central)) as learner, \
                open_session(login(files, "actor", good)) as on_good, open_session(login(files, "actor", bad)) as on_bad:
            transitions = collect(learner, K.transitions("*"))
            pub_good, pub_bad = on_good.declare_publisher(K.transitions("actor-3")), on_bad.declare_publisher(K.transitions("actor-4"))
            wait_for(lambda: (pub_good.put(b"good"), b"good" in transitions)[-1], "transitions through the right login")
            end = time.monotonic() + 5.0  # the refused host router keeps retrying meanwhile
            while time.monotonic() < end:
                pub_good.put(b"good")
                pub_bad.put(b"bad")
                time.sleep(0.05)
            assert transitions.count(b"good") > 10
            assert b"bad" not in transitions
    finally:
        for proc in routers.values():
            stop(proc)
