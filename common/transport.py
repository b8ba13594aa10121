"""Zenoh plumbing shared by every service: session config, the embedded router, rejection counters.

Services are Zenoh clients of one router with explicit endpoints and multicast scouting off (it
does not work in containers, and ACLs only see routed traffic). Open sessions only after any fork
(processes use the spawn start method).

`open_session` says why a session cannot be opened, within `login_timeout_ms` once the router's
port answers: it first connects to the endpoint's TCP port (and, for tls/, shakes hands with the
deployment CA), retrying for `connect_timeout_ms` (a router that comes up later is waited for);
nothing listening -> `RouterUnreachable`; port fine but no Zenoh session -> `LoginRejected`; a
TLS failure -> `RouterConnectionError` naming the certificate problem.
"""
from __future__ import annotations

import contextlib
import json
import logging
import os
import signal
import socket
import threading
import time
from collections import Counter
from dataclasses import dataclass, field

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
#: seconds of an unanswered port before `open_session` warns that the router cannot be reached (yet)
UNREACHABLE_NOTICE_S = 2.0
log = logging.getLogger("proctor.transport")


@dataclass
class TransportConfig:
    """How a service reaches Zenoh. Environment: PROCTOR_ROUTER, PROCTOR_PREFIX, PROCTOR_ZENOH_USER,
    PROCTOR_ZENOH_PASSWORD (or PROCTOR_ZENOH_PASSWORD_FILE), PROCTOR_ZENOH_TLS_CA,
    PROCTOR_ZENOH_CONNECT_TIMEOUT_MS (`proctor up` sets -1: its services wait for a restarting router).

    An open session whose router goes away reconnects by itself when it comes back on the same
    endpoint (zenoh re-declares its subscribers, queryables and liveliness tokens), trying every
    `reconnect_initial_ms` doubling to `reconnect_max_ms`; messages published meanwhile are lost."""

    router: str = DEFAULT_ENDPOINT
    """endpoint of the Zenoh router, e.g. tcp/127.0.0.1:7447"""
    prefix: str = "proctor"
    """key-expression prefix of this deployment"""
    user: str | None = None
    password: str | None = field(default=None, repr=False)
    tls_root_ca: str | None = None
    """CA certificate that signed the router's (for tls/ endpoints)"""
    mode: str = "client"
    connect_timeout_ms: int = 10_000
    """how long `open` waits for the router's port to accept connections (-1: forever)"""
    login_timeout_ms: int = 2_500
    """how long the Zenoh open may take once the port accepts; longer = the router refused the session"""
    reconnect_initial_ms: int = 250
    """an open session that lost its router tries again after this long (then doubling)"""
    reconnect_max_ms: int = 1_000
    """the longest wait between two tries to reach a lost router (zenoh's default is 4 s)"""

    @classmethod
    def from_env(cls, **overrides) -> "TransportConfig":
        env = os.environ
        password = env.get("PROCTOR_ZENOH_PASSWORD")
        if password is None and env.get("PROCTOR_ZENOH_PASSWORD_FILE"):
            with open(env["PROCTOR_ZENOH_PASSWORD_FILE"]) as f:
                password = f.read().strip()
        base = cls(router=env.get("PROCTOR_ROUTER") or DEFAULT_ENDPOINT, prefix=env.get("PROCTOR_PREFIX") or "proctor",
                   user=env.get("PROCTOR_ZENOH_USER"), password=password, tls_root_ca=env.get("PROCTOR_ZENOH_TLS_CA"))
        if env.get("PROCTOR_ZENOH_CONNECT_TIMEOUT_MS"):
            base.connect_timeout_ms = int(env["PROCTOR_ZENOH_CONNECT_TIMEOUT_MS"])
        for k, v in overrides.items():
            if v is not None:
                setattr(base, k, v)
        return base


def zenoh_config(tc: TransportConfig, timeout_ms: int | None = None):
    """A zenoh.Config for a client (or peer) session of this deployment (`timeout_ms`: the open's
    connect timeout, default `tc.connect_timeout_ms`)."""
    import zenoh

    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(tc.mode))
    conf.insert_json5("connect/endpoints", json.dumps([tc.router]))
    conf.insert_json5("listen/endpoints", json.dumps([]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("scouting/gossip/enabled", "false")
    conf.insert_json5("connect/timeout_ms", json.dumps(tc.connect_timeout_ms if timeout_ms is None else timeout_ms))
    conf.insert_json5("connect/retry", json.dumps({"period_init_ms": tc.reconnect_initial_ms,
                                                   "period_max_ms": tc.reconnect_max_ms, "period_increase_factor": 2}))
    if tc.user:
        conf.insert_json5("transport/auth/usrpwd", json.dumps({"user": tc.user, "password": tc.password or ""}))
    if tc.tls_root_ca:
        conf.insert_json5("transport/link/tls/root_ca_certificate", json.dumps(tc.tls_root_ca))
    return conf


class RouterConnectionError(ConnectionError):
    """A session with the Zenoh router could not be opened; the message says why, for a person."""


class RouterUnreachable(RouterConnectionError):
    """Nothing accepted a connection on the router's endpoint within `connect_timeout_ms`."""


class LoginRejected(RouterConnectionError):
    """The router's port accepts connections but the router refused the session (credentials)."""


def endpoint_address(endpoint: str) -> tuple[str, str, int] | None:
    """(protocol, host, port) of a tcp/ or tls/ endpoint (`tcp/[::1]:7447#iface=lo` too); None otherwise."""
    protocol, _, rest = endpoint.partition("/")
    if protocol not in ("tcp", "tls") or not rest:
        return None
    address = rest.split("?", 1)[0].split("#", 1)[0]
    host, sep, port = address.rpartition(":")
    if not sep or not port.isdigit():
        return None
    return protocol, host.strip("[]"), int(port)


def _connect_once(host: str, port: int, timeout: float) -> socket.socket:
    return socket.create_connection((host, port), timeout=timeout)


def wait_for_port(tc: TransportConfig, host: str, port: int) -> None:
    """Connect to host:port until it accepts, for `tc.connect_timeout_ms` (-1: forever); after
    `UNREACHABLE_NOTICE_S` of waiting, a warning says that the router cannot be reached yet."""
    start = time.monotonic()
    deadline = None if tc.connect_timeout_ms < 0 else start + tc.connect_timeout_ms / 1000
    told = False
    while True:
        try:
            _connect_once(host, port, 1.0).close()
            if told:
                log.warning("the Zenoh router at %s accepts connections now", tc.router)
            return
        except OSError as exc:
            last = exc
        now = time.monotonic()
        if not told and now - start >= UNREACHABLE_NOTICE_S and (deadline is None or now < deadline):
            told = True
            limit = "for ever" if deadline is None else f"up to {tc.connect_timeout_ms / 1000:g} s"
            log.warning("cannot reach the Zenoh router at %s yet (%s); waiting %s", tc.router, last, limit)
        if deadline is not None and time.monotonic() >= deadline:
            waited = f"{tc.connect_timeout_ms / 1000:g} s"
            raise RouterUnreachable(f"cannot reach the Zenoh router at {tc.router} (waited {waited}: {last})") from None
        time.sleep(0.2)


def check_tls(tc: TransportConfig, host: str, port: int) -> None:
    """A TLS handshake with the router, verified against `tc.tls_root_ca` (else the system CAs)."""
    import ssl

    context = ssl.create_default_context(cafile=tc.tls_root_ca) if tc.tls_root_ca else ssl.create_default_context()
    try:
        with _connect_once(host, port, 2.0) as raw, context.wrap_socket(raw, server_hostname=host):
            pass
    except ssl.SSLCertVerificationError as exc:
        hint = "" if tc.tls_root_ca else " (set PROCTOR_ZENOH_TLS_CA to the deployment's ca.pem)"
        raise RouterConnectionError(f"the TLS certificate of the Zenoh router at {tc.router} is not trusted"
                                    f"{hint}: {exc.verify_message}") from None
    except (ssl.SSLError, OSError) as exc:
        raise RouterConnectionError(f"TLS handshake with the Zenoh router at {tc.router} failed: {exc}") from None


def rejected_login_message(tc: TransportConfig) -> str:
    if tc.user:
        return (f"the Zenoh router at {tc.router} rejected the login of user {tc.user!r} (wrong user name or "
                f"password?)")
    return (f"the Zenoh router at {tc.router} refused a session without login (it requires one: set "
            "PROCTOR_ZENOH_USER and PROCTOR_ZENOH_PASSWORD_FILE)")


def open_session(tc: TransportConfig):
    """A Zenoh session with the router, or a `RouterConnectionError` that says why not (module docstring)."""
    import zenoh

    address = endpoint_address(tc.router)
    if address is None:  # no probe for this protocol: one of the two, without telling which
        try:
            return zenoh.open(zenoh_config(tc))
        except zenoh.ZError as exc:
            raise RouterConnectionError(f"cannot open a session with the Zenoh router at {tc.router}: it is "
                                        f"unreachable or rejected the login ({exc})") from None
    protocol, host, port = address
    wait_for_port(tc, host, port)
    if protocol == "tls":
        check_tls(tc, host, port)
    try:
        return zenoh.open(zenoh_config(tc, timeout_ms=tc.login_timeout_ms))
    except zenoh.ZError as exc:
        log.debug("zenoh open of %s failed: %s", tc.router, exc)
        if protocol == "tcp":
            raise LoginRejected(rejected_login_message(tc) + "; if it listens with TLS, use a tls/ endpoint") from None
        raise LoginRejected(rejected_login_message(tc)) from None


def router_config(listen: str = DEFAULT_ENDPOINT, extra: dict | None = None):
    """A zenoh.Config for an embedded router listening on `listen` (multicast off)."""
    import zenoh

    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps("router"))
    conf.insert_json5("listen/endpoints", json.dumps([listen]))
    conf.insert_json5("connect/endpoints", json.dumps([]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("scouting/gossip/enabled", "false")
    for key, value in (extra or {}).items():
        conf.insert_json5(key, json.dumps(value))
    return conf


class RejectCounter:
    """Counts messages rejected per reason, logging the first few of each; thread-safe."""

    def __init__(self, name: str, log_first: int = 5):
        self.name, self.log_first = name, log_first
        self.counts: Counter = Counter()
        self._lock = threading.Lock()

    def reject(self, reason: str, detail: str = "") -> None:
        with self._lock:
            self.counts[reason] += 1
            n = self.counts[reason]
        if n <= self.log_first:
            logging.getLogger(f"proctor.{self.name}").warning("rejected (%s #%d): %s", reason, n, detail)

    @property
    def total(self) -> int:
        with self._lock:
            return sum(self.counts.values())

    def snapshot(self) -> dict:
        with self._lock:
            return dict(self.counts)


def install_stop_handlers(stop):
    """Make SIGINT/SIGTERM call `stop()`; returns a function that puts the old handlers back.

    Only from the main thread, where Python delivers signals (services also run in test threads,
    where this does nothing)."""
    if threading.current_thread() is not threading.main_thread():
        return lambda: None
    previous = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    for s in previous:
        signal.signal(s, lambda signum, frame: stop())

    def restore():
        for s, h in previous.items():
            signal.signal(s, h)

    return restore


@contextlib.contextmanager
def stop_on_signals(stop):
    """`install_stop_handlers` for the duration of a block."""
    restore = install_stop_handlers(stop)
    try:
        yield
    finally:
        restore()


def free_tcp_endpoint() -> str:
    """A loopback TCP endpoint on a port free right now (for tests and `proctor up`).

    The port is drawn below Linux's ephemeral range (32768+), where the OS never hands out ports for
    outgoing connections: a port picked with bind(0) can be taken by some client's connection before
    the router binds it.
    """
    import random
    import socket

    rng = random.SystemRandom()
    for _ in range(200):
        port = rng.randrange(20000, 32000)
        with socket.socket() as s:
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                continue
            return f"tcp/127.0.0.1:{port}"
    with socket.socket() as s:  # everything taken: fall back to the OS's choice
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"
