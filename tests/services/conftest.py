"""Fixtures shared by every service test: a real Zenoh router on loopback, client sessions of it, and
an actor service running in a thread."""
import contextlib
import threading

import pytest

from common.transport import TransportConfig, free_tcp_endpoint, open_session, router_config
from services.actor.core import ActorConfig
from services.actor.main import ActorService


@pytest.fixture
def router():
    """An embedded Zenoh router on a free loopback port (multicast off); yields its endpoint."""
    import zenoh

    endpoint = free_tcp_endpoint()
    # nothing to scout (no multicast, no gossip, no connect endpoints): open at once instead of
    # waiting zenoh's scouting delay (500 ms) in every test
    with zenoh.open(router_config(endpoint, {"scouting/delay": 0})):
        yield endpoint


@pytest.fixture
def session(router):
    """One client session of the test router (the test's own: fake supervisor, station, learner)."""
    with open_session(TransportConfig(router=router)) as s:
        yield s


@pytest.fixture
def client(router):
    """A factory of client sessions of the test router (endpoint: `client.router`), closed at the end."""
    sessions = []

    def open_client():
        s = open_session(TransportConfig(router=router))
        sessions.append(s)
        return s

    open_client.router = router
    yield open_client
    for s in sessions:
        s.close()


@contextlib.contextmanager
def running_actor(router, **kw):
    """An ActorService in a thread; stopped (and checked for exit 0) on leaving."""
    cfg = ActorConfig(**{"actor_id": "a1", "task": "active_track", "seed": 1, **kw})
    service = ActorService(cfg, TransportConfig(router=router))
    result = {}
    thread = threading.Thread(target=lambda: result.setdefault("rc", service.run()), daemon=True)
    thread.start()
    assert service.ready.wait(60), "actor did not come up"
    try:
        yield service
    finally:
        service.stop()
        thread.join(20)
        assert not thread.is_alive(), "actor did not stop"
    assert result["rc"] == 0


@pytest.fixture
def actor_factory(router):
    """`actor_factory(**ActorConfig fields)`: a context manager running an actor on the test router."""
    return lambda **kw: running_actor(router, **kw)


@contextlib.contextmanager
def running_supervisor(router, cfg=None, **kw):
    """The real SupervisorService (services/supervisor/main.py) in a thread; stopped on leaving."""
    from services.supervisor.core import SupervisorConfig
    from services.supervisor.main import SupervisorService

    svc = SupervisorService(cfg or SupervisorConfig(), TransportConfig(router=router), **kw)
    stop, result = threading.Event(), {}
    thread = threading.Thread(target=lambda: result.update(svc.run(stop)), daemon=True)
    thread.start()
    assert svc.ready.wait(20), "supervisor did not come up"
    try:
        yield svc
    finally:
        stop.set()
        thread.join(20)
        assert not thread.is_alive(), "supervisor did not stop"


@pytest.fixture
def supervisor_factory(router):
    """`supervisor_factory(cfg=None, **SupervisorService kwargs)`: a context manager running the real
    supervisor on the test router."""
    return lambda cfg=None, **kw: running_supervisor(router, cfg, **kw)
