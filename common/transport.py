"""Zenoh plumbing shared by every service: session config, the embedded router, rejection counters.

Services are Zenoh clients of one router with explicit endpoints and multicast scouting off (it
does not work in containers, and ACLs only see routed traffic). Open sessions only after any fork
(processes use the spawn start method).
"""
from __future__ import annotations

import contextlib
import json
import logging
import os
import signal
import threading
from collections import Counter
from dataclasses import dataclass, field

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
log = logging.getLogger("proctor.transport")


@dataclass
class TransportConfig:
    """How a service reaches Zenoh. Environment: PROCTOR_ROUTER, PROCTOR_PREFIX, PROCTOR_ZENOH_USER,
    PROCTOR_ZENOH_PASSWORD (or PROCTOR_ZENOH_PASSWORD_FILE), PROCTOR_ZENOH_TLS_CA."""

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
    """how long `open` waits for the router (-1: forever)"""

    @classmethod
    def from_env(cls, **overrides) -> "TransportConfig":
        env = os.environ
        password = env.get("PROCTOR_ZENOH_PASSWORD")
        if password is None and env.get("PROCTOR_ZENOH_PASSWORD_FILE"):
            with open(env["PROCTOR_ZENOH_PASSWORD_FILE"]) as f:
                password = f.read().strip()
        base = cls(router=env.get("PROCTOR_ROUTER", DEFAULT_ENDPOINT), prefix=env.get("PROCTOR_PREFIX", "proctor"),
                   user=env.get("PROCTOR_ZENOH_USER"), password=password, tls_root_ca=env.get("PROCTOR_ZENOH_TLS_CA"))
        for k, v in overrides.items():
            if v is not None:
                setattr(base, k, v)
        return base


def zenoh_config(tc: TransportConfig):
    """A zenoh.Config for a client (or peer) session of this deployment."""
    import zenoh

    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(tc.mode))
    conf.insert_json5("connect/endpoints", json.dumps([tc.router]))
    conf.insert_json5("listen/endpoints", json.dumps([]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("scouting/gossip/enabled", "false")
    conf.insert_json5("connect/timeout_ms", json.dumps(tc.connect_timeout_ms))
    if tc.user:
        conf.insert_json5("transport/auth/usrpwd", json.dumps({"user": tc.user, "password": tc.password or ""}))
    if tc.tls_root_ca:
        conf.insert_json5("transport/link/tls/root_ca_certificate", json.dumps(tc.tls_root_ca))
    return conf


def open_session(tc: TransportConfig):
    import zenoh

    return zenoh.open(zenoh_config(tc))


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
