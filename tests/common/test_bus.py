"""The in-process bus: key-expression matching, FIFO delivery in publication order, queries, and
protocol validation on the way (as on the wire)."""
import numpy as np
import pytest

from common.bus import InProcessBus, key_matches
from common.protocol import Keys, ProtocolError

K = Keys()


@pytest.mark.parametrize("pattern, key, expected", [
    ("proctor/actor/*/state", "proctor/actor/a1/state", True),
    ("proctor/actor/*/state", "proctor/actor/a1/cmd", False),
    ("proctor/actor/*/state", "proctor/actor/a/b/state", False),
    ("proctor/**", "proctor/actor/a1/state", True),
    ("proctor/**/state", "proctor/state", True),
    ("proctor/actor/a1/state", "proctor/actor/a1/state", True),
    ("proctor/actor/a1", "proctor/actor/a1/state", False),
])
def test_key_matches(pattern, key, expected):
    assert key_matches(pattern, key) is expected


def _control(actor, epoch, mode="agent"):
    return {"actor": actor, "mode": mode, "station": "-", "epoch": epoch, "sent": 0.0}


def test_delivery_is_fifo_and_includes_messages_published_by_handlers():
    bus = InProcessBus()
    seen = []
    bus.subscribe(K.control("*"), "control", lambda key, m: seen.append((key, m["epoch"])))

    def echo(key, m):  # a handler that publishes: delivered after what was queued before it
        if m["epoch"] == 1:
            bus.publish(K.control("b"), "control", _control("b", 9))

    bus.subscribe(K.control("a"), "control", echo)
    bus.publish(K.control("a"), "control", _control("a", 1))
    bus.publish(K.control("b"), "control", _control("b", 2))
    assert seen == [] and bus.pending == 2  # nothing moves until deliver()
    assert bus.deliver() == 3
    assert seen == [(K.control("a"), 1), (K.control("b"), 2), (K.control("b"), 9)]


def test_query_calls_matching_queryables_and_returns_replies():
    bus = InProcessBus()
    bus.serve(K.takeover, "takeover", "lease_reply", lambda key, m: {
        "granted": True, "actor": m["actor"], "station": m["station"], "epoch": 3, "ttl": 1.0, "reason": "granted"})
    replies = bus.query(K.takeover, "takeover", {"actor": "a1", "station": "s", "kind": "human", "sent": 0.0})
    assert [(r["granted"], r["epoch"]) for r in replies] == [(True, 3)]
    assert bus.query(K.release, "release", {"actor": "a1", "station": "s", "epoch": 3, "sent": 0.0}) == []


def test_messages_go_through_the_protocol():
    bus = InProcessBus()
    got = []
    bus.subscribe(K.cmd("a1"), "cmd", lambda key, m: got.append(m))
    bus.publish(K.cmd("a1"), "cmd", {"actor": "a1", "station": "s", "epoch": 1, "seq": 1, "sent": 0.0,
                                      "action": np.array([0.5, -0.5, 0.0], np.float32)})
    bus.deliver()
    assert got[0]["action"].dtype == np.float32 and got[0]["action"].tolist() == [0.5, -0.5, 0.0]
    with pytest.raises(ProtocolError):
        bus.publish(K.cmd("a1"), "cmd", {"actor": "a1"})  # missing fields: never queued
    assert bus.pending == 0 and bus.rejected == 1
