"""Authentication and access control on a real Zenoh router (loopback): who may connect and command."""
import time

import pytest
import zenoh

from common.protocol import Keys
from common.security import write_deployment_secrets
from common.transport import TransportConfig, free_tcp_endpoint, open_session
from services.router.main import build_config

pytestmark = pytest.mark.timeout(90)


@pytest.fixture
def secure_router(tmp_path):
    endpoint = free_tcp_endpoint()
    files = write_deployment_secrets(tmp_path / "secrets", stations=("station-1",), listen=endpoint)
    router = zenoh.open(build_config(endpoint, str(tmp_path / "secrets" / "router-secure.json5")))
    yield endpoint, files
    router.close()


def client(endpoint, files, user):
    password = open(files[user]).read().strip()
    return open_session(TransportConfig(router=endpoint, user=user, password=password, connect_timeout_ms=3000))


def test_unauthenticated_and_wrong_password_clients_cannot_connect(secure_router):
    endpoint, files = secure_router
    with pytest.raises(Exception):
        open_session(TransportConfig(router=endpoint, connect_timeout_ms=2000))
    with pytest.raises(Exception):
        open_session(TransportConfig(router=endpoint, user="station-1", password="wrong", connect_timeout_ms=2000))
    with pytest.raises(Exception):
        open_session(TransportConfig(router=endpoint, user="mallory", password="x", connect_timeout_ms=2000))
    with client(endpoint, files, "evaluator"):
        pass  # a known user with its password connects


def collect(session, key):
    got = []
    session.declare_subscriber(key, lambda s: got.append(s.payload.to_bytes()))
    return got


def test_only_stations_command_actors_and_only_the_supervisor_controls_them(secure_router):
    endpoint, files = secure_router
    K = Keys()
    with client(endpoint, files, "actor") as actor, client(endpoint, files, "station-1") as station, \
            client(endpoint, files, "evaluator") as other, client(endpoint, files, "supervisor") as sup:
        cmds, controls = collect(actor, K.cmd("a0")), collect(actor, K.control("a0"))
        time.sleep(0.5)
        for s, name in ((station, b"station"), (other, b"evaluator"), (sup, b"supervisor")):
            s.put(K.cmd("a0"), name)
            s.put(K.control("a0"), name)
        time.sleep(1.0)
        assert sorted(cmds) == [b"station", b"supervisor"]  # the oracle runs in the supervisor
        assert controls == [b"supervisor"]


def test_only_stations_take_over_and_only_the_supervisor_answers(secure_router):
    endpoint, files = secure_router
    K = Keys()
    with client(endpoint, files, "supervisor") as sup, client(endpoint, files, "station-1") as station, \
            client(endpoint, files, "learner") as learner:
        def serve(q):
            with q:
                q.reply(K.takeover, b"granted")

        sup.declare_queryable(K.takeover, serve)
        # an impostor supervisor: its queryable must not be reachable
        learner.declare_queryable(K.takeover, lambda q: q.reply(K.takeover, b"forged"))
        time.sleep(0.5)
        replies = [r.ok.payload.to_bytes() for r in station.get(K.takeover, timeout=2.0,
                                                               target=zenoh.QueryTarget.ALL) if r.ok]
        assert replies == [b"granted"]
        # a non-station's takeover query never reaches the supervisor (only its own local queryable,
        # which the router never sees, answers it)
        got = [r.ok.payload.to_bytes() for r in learner.get(K.takeover, timeout=1.0, target=zenoh.QueryTarget.ALL) if r.ok]
        assert b"granted" not in got


def test_only_the_learner_publishes_weights(secure_router):
    endpoint, files = secure_router
    K = Keys()
    with client(endpoint, files, "actor") as actor, client(endpoint, files, "learner") as learner, \
            client(endpoint, files, "station-1") as station:
        weights = collect(actor, K.weights)
        time.sleep(0.5)
        learner.put(K.weights, b"real")
        station.put(K.weights, b"forged")
        time.sleep(1.0)
        assert weights == [b"real"]


def test_tls_router_needs_the_deployment_ca_and_credentials(tmp_path):
    port = free_tcp_endpoint().rsplit(":", 1)[1]
    endpoint = f"tls/localhost:{port}"
    files = write_deployment_secrets(tmp_path / "secrets", listen=endpoint, tls_hosts=("localhost", "127.0.0.1"))
    router = zenoh.open(build_config(endpoint, str(tmp_path / "secrets" / "router-secure.json5")))
    try:
        password = open(files["actor"]).read().strip()
        with open_session(TransportConfig(router=endpoint, user="actor", password=password,
                                          tls_root_ca=files["tls_ca"], connect_timeout_ms=3000)):
            pass
        with pytest.raises(Exception):  # the CA is not trusted without the deployment's ca.pem
            open_session(TransportConfig(router=endpoint, user="actor", password=password, connect_timeout_ms=2000))
        with pytest.raises(Exception):  # TLS but no credentials
            open_session(TransportConfig(router=endpoint, tls_root_ca=files["tls_ca"], connect_timeout_ms=2000))
        with pytest.raises(Exception):  # plain TCP to a TLS listener
            open_session(TransportConfig(router=f"tcp/127.0.0.1:{port}", user="actor", password=password,
                                         connect_timeout_ms=2000))
    finally:
        router.close()
