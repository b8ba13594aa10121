"""open_session's words and timing against real routers on loopback: unreachable, wrong login,
untrusted TLS certificate, and a router that comes up after the client started waiting."""
import logging
import threading
import time

import pytest
import zenoh

from common.security import write_deployment_secrets
from common.transport import (LoginRejected, RouterConnectionError, RouterUnreachable, TransportConfig,
                              endpoint_address, free_tcp_endpoint, open_session)
from services.router.main import build_config

pytestmark = pytest.mark.timeout(90)


@pytest.fixture
def secure_router(tmp_path):
    endpoint = free_tcp_endpoint()
    files = write_deployment_secrets(tmp_path / "secrets", listen=endpoint)
    router = zenoh.open(build_config(endpoint, str(tmp_path / "secrets" / "router-secure.json5")))
    yield endpoint, files
    router.close()


def timed_failure(tc: TransportConfig):
    start = time.monotonic()
    with pytest.raises(RouterConnectionError) as info:
        open_session(tc)
    return info.value, time.monotonic() - start


def test_endpoint_address_reads_tcp_and_tls_endpoints():
    assert endpoint_address("tcp/127.0.0.1:7447") == ("tcp", "127.0.0.1", 7447)
    assert endpoint_address("tls/localhost:7447#iface=lo") == ("tls", "localhost", 7447)
    assert endpoint_address("tcp/[::1]:7447") == ("tcp", "::1", 7447)
    assert endpoint_address("udp/127.0.0.1:7447") is None
    assert endpoint_address("tcp/localhost") is None


def test_a_wrong_password_is_named_as_a_rejected_login_within_3_s(secure_router):
    endpoint, files = secure_router
    error, took = timed_failure(TransportConfig(router=endpoint, user="actor", password="wrong"))
    assert isinstance(error, LoginRejected)
    assert f"the Zenoh router at {endpoint} rejected the login of user 'actor' (wrong user name or password?)" \
        in str(error)
    assert took < 3.0, took
    error, took = timed_failure(TransportConfig(router=endpoint, user="mallory", password="x"))
    assert isinstance(error, LoginRejected) and "'mallory'" in str(error) and took < 3.0


def test_no_login_at_a_secure_router_says_that_one_is_required(secure_router):
    endpoint, _ = secure_router
    error, took = timed_failure(TransportConfig(router=endpoint))
    assert isinstance(error, LoginRejected)
    assert "refused a session without login" in str(error) and "PROCTOR_ZENOH_USER" in str(error)
    assert took < 3.0, took


def test_the_right_password_still_opens_a_session(secure_router):
    endpoint, files = secure_router
    password = open(files["evaluator"]).read().strip()
    with open_session(TransportConfig(router=endpoint, user="evaluator", password=password)) as s:
        assert str(s.zid())


def test_an_unreachable_router_is_named_as_such_and_warned_about_within_3_s(caplog):
    endpoint = free_tcp_endpoint()  # nothing listens there
    error, took = timed_failure(TransportConfig(router=endpoint, user="actor", password="x", connect_timeout_ms=2500))
    assert isinstance(error, RouterUnreachable)
    assert str(error).startswith(f"cannot reach the Zenoh router at {endpoint}")
    assert took < 3.0, took
    # a longer wait (the services' default, 10 s) says so after 2 s, while it goes on waiting
    caplog.set_level(logging.WARNING, logger="proctor.transport")
    warned = threading.Event()

    class Watch(logging.Handler):
        def emit(self, record):
            if "cannot reach the Zenoh router" in record.getMessage():
                warned.set()

    handler = Watch()
    logging.getLogger("proctor.transport").addHandler(handler)
    try:
        start = time.monotonic()
        t = threading.Thread(target=lambda: pytest.raises(RouterUnreachable, open_session,
                                                          TransportConfig(router=endpoint, connect_timeout_ms=6000)))
        t.start()
        assert warned.wait(5.0)
        assert time.monotonic() - start < 3.0
        t.join(10.0)
    finally:
        logging.getLogger("proctor.transport").removeHandler(handler)


def test_a_router_that_comes_up_later_is_waited_for(tmp_path):
    endpoint = free_tcp_endpoint()
    files = write_deployment_secrets(tmp_path / "secrets", listen=endpoint)
    password = open(files["learner"]).read().strip()
    opened, failed = threading.Event(), []

    def client():
        try:
            with open_session(TransportConfig(router=endpoint, user="learner", password=password,
                                              connect_timeout_ms=20_000)):
                opened.set()
        except Exception as exc:  # reported below
            failed.append(exc)

    t = threading.Thread(target=client)
    t.start()
    assert not opened.wait(1.0)  # nothing listens yet: still waiting, not failed
    assert not failed
    router = zenoh.open(build_config(endpoint, str(tmp_path / "secrets" / "router-secure.json5")))
    try:
        assert opened.wait(15.0), failed
    finally:
        t.join(5.0)
        router.close()


def test_tls_without_the_deployment_ca_names_the_untrusted_certificate(tmp_path):
    port = free_tcp_endpoint().rsplit(":", 1)[1]
    endpoint = f"tls/localhost:{port}"
    files = write_deployment_secrets(tmp_path / "secrets", listen=endpoint, tls_hosts=("localhost",))
    router = zenoh.open(build_config(endpoint, str(tmp_path / "secrets" / "router-secure.json5")))
    try:
        password = open(files["actor"]).read().strip()
        error, took = timed_failure(TransportConfig(router=endpoint, user="actor", password=password))
        assert "TLS certificate" in str(error) and "not trusted" in str(error) and "PROCTOR_ZENOH_TLS_CA" in str(error)
        assert took < 3.0
        error, took = timed_failure(TransportConfig(router=endpoint, user="actor", password="wrong",
                                                    tls_root_ca=files["tls_ca"]))
        assert isinstance(error, LoginRejected) and took < 3.0
        with open_session(TransportConfig(router=endpoint, user="actor", password=password, tls_root_ca=files["tls_ca"])):
            pass
    finally:
        router.close()
