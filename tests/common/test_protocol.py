"""The wire protocol: round trips, validation of every malformed shape, documentation coverage."""
from pathlib import Path

import msgpack
import numpy as np
import pytest

from common.protocol import SCHEMAS, Keys, ProtocolError, decode, encode, pack_array, unpack_array


def transitions(n=4, **over):
    m = dict(actor="a0", seq=3, sent=1.5, obs=np.zeros((n, 10), np.float32), action=np.zeros((n, 3), np.float32),
             reward=np.ones(n, np.float32), next_obs=np.zeros((n, 10), np.float32), terminated=np.zeros(n, bool),
             truncated=np.zeros(n, bool), human=np.array([True] + [False] * (n - 1)),
             policy_version=np.arange(n, dtype=np.int64))
    m.update(over)
    return m


def test_roundtrip_transitions():
    m = decode("transitions", encode("transitions", transitions()))
    assert m["actor"] == "a0" and m["seq"] == 3
    assert m["obs"].shape == (4, 10) and m["obs"].dtype == np.float32
    np.testing.assert_array_equal(m["human"], [True, False, False, False])
    np.testing.assert_array_equal(m["policy_version"], [0, 1, 2, 3])


def test_array_roundtrip_all_dtypes():
    for dt in ("float32", "float64", "int32", "int64", "uint8", "bool"):
        a = (np.arange(6).reshape(2, 3) % 2).astype(dt)
        b = unpack_array(pack_array(a))
        assert b.dtype == a.dtype and np.array_equal(a, b)
    with pytest.raises(ProtocolError):
        pack_array(np.zeros(2, np.complex64))


@pytest.mark.parametrize(
    "payload, match",
    [
        (b"\xc1\xc1", "not msgpack"),
        (msgpack.packb([1, 2]), "must be a map"),
        (msgpack.packb({"v": 99, "t": "cmd"}), "schema version"),
        (msgpack.packb({"v": 1, "t": "state"}), "type"),
        (msgpack.packb({"v": 1, "t": "cmd", "actor": "a"}), "missing field"),
        ("text", "payload must be bytes"),
    ],
)
def test_malformed_payloads_are_rejected(payload, match):
    with pytest.raises(ProtocolError, match=match):
        decode("cmd", payload)


def test_nan_wrong_shape_and_wrong_lengths_are_rejected():
    with pytest.raises(ProtocolError, match="NaN"):
        encode("cmd", dict(actor="a", station="s", epoch=1, seq=1, sent=0.0, action=np.array([np.nan, 0, 0], np.float32)))
    with pytest.raises(ProtocolError, match="dimension"):
        encode("cmd", dict(actor="a", station="s", epoch=1, seq=1, sent=0.0, action=np.zeros((1, 3), np.float32)))
    with pytest.raises(ProtocolError, match="rows"):
        encode("transitions", transitions(reward=np.ones(3, np.float32)))
    with pytest.raises(ProtocolError, match="unknown field"):
        encode("heartbeat", dict(actor="a", station="s", epoch=1, sent=0.0, extra=1))
    with pytest.raises(ProtocolError, match="mode"):
        encode("control", dict(actor="a", mode="fly", station="s", epoch=1, sent=0.0))
    bad = msgpack.packb({"v": 1, "t": "cmd", "actor": "a", "station": "s", "epoch": 1, "seq": 1, "sent": 0.0,
                         "action": {"dtype": "float32", "shape": [3], "data": b"\0" * 8}})
    with pytest.raises(ProtocolError, match="bytes of data"):
        decode("cmd", bad)


def test_weights_tensors_are_unpacked():
    m = decode("weights", encode("weights", dict(version=2, learner_steps=10, env_steps=20, sent=0.0, method="sac",
                                                  obs_dim=10, act_dim=3, hidden=[32, 32],
                                                  tensors={"w": np.ones((2, 2), np.float32)})))
    assert m["tensors"]["w"].shape == (2, 2) and m["hidden"] == [32, 32]


def test_keys():
    k = Keys("lab1")
    assert k.transitions("a0") == "lab1/actor/a0/transitions"
    assert k.metrics == "lab1/evaluator/metrics"
    assert Keys.actor_of("lab1/actor/a7/cmd") == "a7"
    with pytest.raises(ProtocolError):
        Keys.actor_of("lab1/learner/weights")


def test_every_schema_is_documented():
    doc = (Path(__file__).resolve().parents[2] / "docs" / "protocol.md").read_text()
    for kind in SCHEMAS:
        assert f"### {kind}" in doc, kind
