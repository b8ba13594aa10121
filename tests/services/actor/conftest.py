"""Fixtures for actor tests over real Zenoh: an embedded router on a free loopback port."""
import pytest

from common.transport import TransportConfig, free_tcp_endpoint, open_session, router_config


@pytest.fixture
def router():
    """The endpoint of an embedded router, open for the test's duration."""
    import zenoh

    ep = free_tcp_endpoint()
    with zenoh.open(router_config(ep)):
        yield ep


@pytest.fixture
def session(router):
    """A client session of the router (the test's own: fake supervisor, station, learner)."""
    with open_session(TransportConfig(router=router)) as s:
        yield s
