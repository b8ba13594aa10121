"""Fixtures shared by every service test: a real Zenoh router on loopback and client sessions of it."""
import pytest

from common.transport import TransportConfig, free_tcp_endpoint, open_session, router_config


@pytest.fixture
def router():
    """An embedded Zenoh router on a free loopback port (multicast off); yields its endpoint."""
    import zenoh

    endpoint = free_tcp_endpoint()
    with zenoh.open(router_config(endpoint)):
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
