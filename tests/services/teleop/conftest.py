"""Fixtures for station tests over real Zenoh: embedded router, a fake supervisor, an actor thread.

The real supervisor lives in services/supervisor; the fake here follows docs/architecture.md just
enough for a station: grants a free actor with epoch + 1 and publishes `control`, refuses a human
lease held by another station, renews for the holder, ends leases on release or expiry (agent mode,
epoch + 1), renews on heartbeats, and republishes every actor's control every 0.5 s.
"""
import threading
import time
from collections import Counter

import pytest

from common.protocol import Keys, decode, encode

K = Keys()


class FakeSupervisor:
    """See the module docstring. Served from its own thread with channel handlers (no zenoh calls in
    callbacks); `grant(actor, station)` lets the test preempt from outside."""

    def __init__(self, session, ttl=1.0, refuse: str | None = None, republish=0.5):
        self.session, self.ttl, self.refuse, self.republish = session, ttl, refuse, republish
        self.takeovers = session.declare_queryable(K.takeover)
        self.releases = session.declare_queryable(K.release)
        self.heartbeat_sub = session.declare_subscriber(K.heartbeat)
        self.epochs: Counter = Counter()
        self.leases: dict = {}  # actor -> {"station", "epoch", "expires"}
        self.modes: dict = {}  # actor -> (mode, station)
        self.events: list = []
        self.heartbeats = 0
        self.lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, daemon=True)
        self._thread.start()

    def close(self):
        self._stop.set()
        self._thread.join(5)

    # the lease table (under self.lock)
    def _publish(self, actor, reason=""):
        mode, station = self.modes.get(actor, ("agent", "none"))
        self.session.put(K.control(actor), encode("control", {
            "actor": actor, "mode": mode, "station": station, "epoch": self.epochs[actor], "sent": time.time(),
            "reason": reason or "republish"}))

    def _grant(self, actor, station, now):
        self.epochs[actor] += 1
        self.leases[actor] = {"station": station, "epoch": self.epochs[actor], "expires": now + self.ttl}
        self.modes[actor] = ("human", station)
        self.events.append(("grant", actor, station, self.epochs[actor]))
        self._publish(actor, f"granted to {station}")

    def _end(self, actor, event):
        lease = self.leases.pop(actor)
        self.epochs[actor] += 1
        self.modes[actor] = ("agent", "none")
        self.events.append((event, actor, lease["station"], self.epochs[actor]))
        self._publish(actor, event)

    def grant(self, actor, station):
        """Give `actor` to `station` now (a preemption if someone holds it)."""
        with self.lock:
            self._grant(actor, station, time.monotonic())

    def _reply(self, q, granted, actor, station, epoch, reason):
        q.reply(q.key_expr, encode("lease_reply", {"granted": granted, "actor": actor, "station": station,
                                                   "epoch": epoch, "ttl": self.ttl if granted else 0.0,
                                                   "reason": reason}))

    def _on_takeover(self, q, now):
        req = decode("takeover", q.payload.to_bytes())
        actor, station = req["actor"], req["station"]
        lease = self.leases.get(actor)
        if self.refuse:
            self._reply(q, False, actor, station, self.epochs[actor], self.refuse)
        elif lease and lease["station"] == station:
            lease["expires"] = now + self.ttl
            self._reply(q, True, actor, station, lease["epoch"], "renewed")
        elif lease:
            self._reply(q, False, actor, station, self.epochs[actor], f"held by {lease['station']}")
        else:
            self._grant(actor, station, now)
            self._reply(q, True, actor, station, self.epochs[actor], "granted")

    def _on_release(self, q):
        req = decode("release", q.payload.to_bytes())
        actor, station = req["actor"], req["station"]
        lease = self.leases.get(actor)
        if lease and lease["station"] == station and lease["epoch"] == req["epoch"]:
            self._end(actor, "released")
            self._reply(q, True, actor, station, self.epochs[actor], "released")
        else:
            self._reply(q, False, actor, station, self.epochs[actor], "not held")

    def _serve(self):
        last_republish = 0.0
        while not self._stop.is_set():
            busy = False
            now = time.monotonic()
            with self.lock:
                for handler, fn in ((self.takeovers, lambda q: self._on_takeover(q, now)),
                                    (self.releases, self._on_release)):
                    q = handler.try_recv()
                    if q is not None:
                        busy = True
                        with q:
                            fn(q)
                sample = self.heartbeat_sub.try_recv()
                if sample is not None:
                    busy = True
                    hb = decode("heartbeat", sample.payload.to_bytes())
                    lease = self.leases.get(hb["actor"])
                    if lease and lease["station"] == hb["station"] and lease["epoch"] == hb["epoch"]:
                        lease["expires"] = now + self.ttl
                        self.heartbeats += 1
                for actor in [a for a, lease in self.leases.items() if now > lease["expires"]]:
                    self._end(actor, "expired")
                if now - last_republish >= self.republish:
                    for actor in list(self.modes):
                        self._publish(actor)
                    last_republish = now
            if not busy:
                time.sleep(0.002)


@pytest.fixture
def make_supervisor(session):
    """make_supervisor(**kw) -> a FakeSupervisor on the test's session, closed at teardown."""
    made = []

    def make(**kw):
        made.append(FakeSupervisor(session, **kw))
        return made[-1]

    yield make
    for sup in made:
        sup.close()


@pytest.fixture
def supervisor(make_supervisor):
    return make_supervisor()


