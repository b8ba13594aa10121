"""Authentication and access control on a real Zenoh router (loopback): who may connect, and the
access matrix: every user against every key and message kind, compared with the table below.

The counterpart of every check is the router's own session (`R`), which the access list does not
filter: it observes what users put, publishes to their subscribers, answers and sends queries, and
declares or looks for liveliness tokens. Barriers instead of sleeps: a query or liveliness query
that the router denies is answered at once (final, no replies), after everything the session sent
before it on the same priority lane (data: puts and queries; control: declarations) was routed.
"""
import time

import pytest
import zenoh

from common.security import write_deployment_secrets
from common.transport import TransportConfig, free_tcp_endpoint, open_session
from services.router.main import build_config

pytestmark = pytest.mark.timeout(90)

P = "proctor"
A = f"{P}/actor/a0"
#: name -> a concrete key of that kind
KEYS = {
    "transitions": f"{A}/transitions", "state": f"{A}/state", "frame": f"{A}/frame", "control": f"{A}/control",
    "cmd": f"{A}/cmd", "sync": f"{A}/sync", "weights": f"{P}/learner/weights", "flow": f"{P}/learner/flow", "stats": f"{P}/learner/stats",
    "ack": f"{P}/learner/ack",
    "takeover": f"{P}/supervisor/takeover", "release": f"{P}/supervisor/release",
    "heartbeat": f"{P}/supervisor/heartbeat", "leases": f"{P}/supervisor/leases",
    "interventions": f"{P}/supervisor/interventions", "metrics": f"{P}/evaluator/metrics",
    "alive_as_data": f"{P}/alive/actor/a0",
    # the dVRK's keys: zenoh-bridge-ros2dds layout (optionally namespaced) and rmw_zenoh layout
    "mtmr_pose": "MTMR/measured_cp", "mtml_gripper": "MTML/gripper/measured_js",
    "presence": "console/operator_present", "ns_clutch": "dvrk/console/clutch",
    "rmw_pose": "0/MTMR/measured_cp/geometry_msgs::msg::dds_::PoseStamped_/RIHS01_10f3786d",
    "rmw_presence": "0/console/operator_present/sensor_msgs::msg::dds_::Joy_/RIHS01_aa",
    # an actor named MTMR: its state is an actor key, whatever the device patterns say
    "mtmr_actor_state": f"{P}/actor/MTMR/state",
    "other_in_prefix": f"{P}/other/key", "outside": "elsewhere/key",
}
DEVICE = {"mtmr_pose", "mtml_gripper", "presence", "ns_clutch", "rmw_pose", "rmw_presence"}
#: user name -> role
USERS = {"actor": "actor", "learner": "learner", "supervisor": "supervisor", "evaluator": "evaluator",
         "watcher": "watcher", "station-1": "station", "bridge": "bridge"}
NONE: set = set()
#: what each role may do with KEYS: put (and be received), subscribe (and receive), query (and get
#: the reply), serve (receive queries and reply); a publisher sees subscribers exactly where it may put
MAY = {
    "actor": {"put": {"transitions", "state", "frame", "mtmr_actor_state"},
              "subscribe": {"control", "cmd", "sync", "weights", "flow", "ack"}, "query": {"weights"}, "serve": NONE},
    "learner": {"put": {"weights", "flow", "stats", "ack", "sync"}, "subscribe": {"transitions"}, "query": NONE,
                "serve": {"weights"}},
    "supervisor": {"put": {"control", "cmd", "sync", "leases", "interventions"},
                   "subscribe": {"state", "heartbeat", "mtmr_actor_state"}, "query": NONE,
                   "serve": {"takeover", "release"}},
    "evaluator": {"put": {"metrics"}, "subscribe": {"weights", "leases"}, "query": {"weights"}, "serve": NONE},
    "watcher": {"put": NONE, "subscribe": {"metrics", "leases"}, "query": NONE, "serve": NONE},
    "station": {"put": {"cmd", "heartbeat", *DEVICE}, "subscribe": {"state", "control", "frame", "mtmr_actor_state",
                                                                    *DEVICE},
                "query": {"takeover", "release", *DEVICE}, "serve": NONE},
    "bridge": {"put": DEVICE, "subscribe": NONE, "query": NONE, "serve": DEVICE},
}
#: liveliness token keys, {u} = the declaring user
TOKENS = {"alive_actor": f"{P}/alive/actor/{{u}}", "alive_learner": f"{P}/alive/learner/{{u}}",
          "alive_supervisor": f"{P}/alive/supervisor/{{u}}", "alive_evaluator": f"{P}/alive/evaluator/{{u}}",
          "alive_station": f"{P}/alive/station/{{u}}", "alive_watcher": f"{P}/alive/watcher/{{u}}",
          "alive_bridge": f"{P}/alive/bridge/{{u}}", "watch": f"{A}/watch/{{u}}", "device": "console/{u}",
          "other": f"{P}/other/{{u}}"}
#: declare a token; watch tokens (liveliness subscriber with history); ask for tokens (liveliness query)
MAY_TOKENS = {
    "actor": {"declare": {"alive_actor"}, "watch": {"watch", "alive_learner"}, "ask": NONE},
    "learner": {"declare": {"alive_learner"}, "watch": NONE, "ask": NONE},
    "supervisor": {"declare": {"alive_supervisor"}, "watch": NONE, "ask": NONE},
    "evaluator": {"declare": {"alive_evaluator"}, "watch": NONE, "ask": {"alive_learner"}},
    "watcher": {"declare": NONE, "watch": NONE, "ask": NONE},
    "station": {"declare": {"alive_station", "watch"}, "watch": NONE, "ask": {"alive_supervisor"}},
    "bridge": {"declare": NONE, "watch": NONE, "ask": NONE},
}


def expected(kind: str, table=MAY) -> set:
    return {(u, name) for u, role in USERS.items() for name in table[role][kind]}


def data_barrier(session) -> None:
    """Returns once the router has routed everything this session sent before on the data lane."""
    list(session.get("barrier/data", timeout=10.0))


def control_barrier(session) -> None:
    """The same for declarations (subscribers, queryables, tokens, interests)."""
    list(session.liveliness().get("barrier/control", timeout=10.0))


@pytest.fixture
def deployment(tmp_path):
    """(router session R, {user: client session}) on a router with the generated ACL."""
    endpoint = free_tcp_endpoint()
    files = write_deployment_secrets(tmp_path / "secrets", prefix=P, stations=("station-1",), listen=endpoint)
    router = zenoh.open(build_config(endpoint, str(tmp_path / "secrets" / "router-secure.json5")))
    clients = {}
    try:
        for user in USERS:
            password = open(files[user]).read().strip()
            clients[user] = open_session(TransportConfig(router=endpoint, user=user, password=password))
        yield router, clients
    finally:
        for s in clients.values():
            s.close()
        router.close()


def test_puts_and_deletes_reach_the_router_only_where_the_role_may_put(deployment):
    R, clients = deployment
    got = {"publisher": set(), "session": set(), "delete": set()}

    def observer(name):  # one per key: a publisher must learn of this subscriber to send at all
        def record(sample):
            user, via = sample.attachment.to_bytes().decode().split("|")
            got["delete" if sample.kind == zenoh.SampleKind.DELETE else via].add((user, name))
        return record

    subs = [R.declare_subscriber(key, observer(name)) for name, key in KEYS.items()]
    # declared publishers, as the services use: they send only while they know of a subscriber
    publishers = {(user, name): s.declare_publisher(key) for user, s in clients.items() for name, key in KEYS.items()}
    for s in clients.values():
        control_barrier(s)
    for (user, _), pub in publishers.items():
        pub.put(b"x", attachment=f"{user}|publisher".encode())
        pub.delete(attachment=f"{user}|publisher".encode())
    for user, s in clients.items():  # and plain session puts, which no matching status holds back
        for key in KEYS.values():
            s.put(key, b"x", attachment=f"{user}|session".encode())
            s.delete(key, attachment=f"{user}|session".encode())
    for s in clients.values():
        data_barrier(s)
    want = expected("put")  # as for subscribers below: the barrier may overtake the samples
    deadline = time.monotonic() + 10.0
    while not (want <= got["publisher"] and want <= got["session"]) and time.monotonic() < deadline:
        time.sleep(0.05)
    for s in clients.values():
        data_barrier(s)
    matching = {un for un, pub in publishers.items() if pub.matching_status.matching}
    for sub in subs:
        sub.undeclare()
    assert matching == expected("put")
    assert got["publisher"] == expected("put")
    assert got["session"] == expected("put")
    assert got["delete"] == set()  # nobody deletes


def test_subscribers_receive_only_what_the_role_may_read(deployment):
    R, clients = deployment
    got = set()
    for user, s in clients.items():
        for name, key in KEYS.items():
            s.declare_subscriber(key, lambda _s, u=user, n=name: got.add((u, n)))
        control_barrier(s)
    for key in KEYS.values():
        R.put(key, b"from the router")
    for s in clients.values():
        data_barrier(s)
    # the barrier's reply may overtake the puts (another lane): wait for every expected sample,
    # then one more barrier, so a sample that should not arrive has had the same chance to
    want = expected("subscribe")
    deadline = time.monotonic() + 10.0
    while not want <= got and time.monotonic() < deadline:
        time.sleep(0.05)
    for s in clients.values():
        data_barrier(s)
    assert got == want


def test_queries_are_routed_and_answered_only_where_the_role_may_query(deployment):
    R, clients = deployment
    asked = set()
    name_of = {k: n for n, k in KEYS.items()}

    def answer(query):
        asked.add((query.payload.to_bytes().decode(), name_of[str(query.key_expr)]))
        query.reply(query.key_expr, b"answer")

    qable = R.declare_queryable("**", answer)
    answered = set()
    for user, s in clients.items():
        for name, key in KEYS.items():
            if any(r.ok is not None for r in s.get(key, payload=user.encode(), timeout=10.0)):
                answered.add((user, name))
    qable.undeclare()
    assert asked == expected("query")
    assert answered == expected("query")


def test_queryables_are_reachable_only_where_the_role_may_serve(deployment):
    R, clients = deployment
    for user, s in clients.items():
        for key in KEYS.values():
            s.declare_queryable(key, lambda q, u=user: q.reply(q.key_expr, u.encode()))
        control_barrier(s)
    served = set()
    for name, key in KEYS.items():
        for reply in R.get(key, target=zenoh.QueryTarget.ALL, timeout=10.0):
            if reply.ok is not None:
                served.add((reply.ok.payload.to_bytes().decode(), name))
    assert served == expected("serve")


def test_liveliness_tokens_only_where_the_role_declares_them(deployment):
    R, clients = deployment
    owner = {}
    tokens = []
    for user, s in clients.items():
        for name, template in TOKENS.items():
            key = template.format(u=user)
            owner[key] = (user, name)
            tokens.append(s.liveliness().declare_token(key))
        control_barrier(s)
    seen = {owner[str(r.ok.key_expr)] for r in R.liveliness().get("**", timeout=10.0) if r.ok is not None}
    assert seen == expected("declare", MAY_TOKENS)


def test_liveliness_subscribers_see_tokens_only_where_the_role_may_watch(deployment):
    R, clients = deployment
    router_tokens = [R.liveliness().declare_token(t.format(u="router")) for t in TOKENS.values()]
    watched = set()
    for user, s in clients.items():
        for name, template in TOKENS.items():
            s.liveliness().declare_subscriber(template.format(u="*"), lambda _s, u=user, n=name: watched.add((u, n)),
                                              history=True)
        control_barrier(s)
    assert watched == expected("watch", MAY_TOKENS)
    assert len(router_tokens) == len(TOKENS)


def test_liveliness_queries_see_tokens_only_where_the_role_may_ask(deployment):
    R, clients = deployment  # fresh sessions: a liveliness subscriber would answer its session's queries
    router_tokens = [R.liveliness().declare_token(t.format(u="router")) for t in TOKENS.values()]
    asked = set()
    for user, s in clients.items():
        for name, template in TOKENS.items():
            if any(r.ok is not None for r in s.liveliness().get(template.format(u="*"), timeout=10.0)):
                asked.add((user, name))
    assert asked == expected("ask", MAY_TOKENS)
    assert len(router_tokens) == len(TOKENS)


def test_unauthenticated_and_wrong_password_clients_cannot_connect(tmp_path):
    endpoint = free_tcp_endpoint()
    files = write_deployment_secrets(tmp_path / "secrets", stations=("station-1",), listen=endpoint)
    router = zenoh.open(build_config(endpoint, str(tmp_path / "secrets" / "router-secure.json5")))
    try:
        with pytest.raises(Exception):
            open_session(TransportConfig(router=endpoint, connect_timeout_ms=2000))
        with pytest.raises(Exception):
            open_session(TransportConfig(router=endpoint, user="station-1", password="wrong", connect_timeout_ms=2000))
        with pytest.raises(Exception):
            open_session(TransportConfig(router=endpoint, user="mallory", password="x", connect_timeout_ms=2000))
        password = open(files["bridge"]).read().strip()
        with open_session(TransportConfig(router=endpoint, user="bridge", password=password, connect_timeout_ms=3000)):
            pass  # a known user with its password connects (the ROS 2 bridge's login too)
    finally:
        router.close()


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
