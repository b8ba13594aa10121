"""Replay: ring semantics, R_A/R_E routing, uniform sampling over the union, state round-trip."""
import numpy as np
import pytest

from common.replay import DualReplay, ReplayBuffer


def make_batch(n, obs_dim=2, act_dim=1, human=None, start=0):
    """Transitions whose reward is a unique marker start..start+n-1."""
    idx = np.arange(start, start + n)
    return {
        "obs": np.repeat(idx[:, None], obs_dim, 1).astype(np.float32),
        "action": np.zeros((n, act_dim), np.float32),
        "reward": idx.astype(np.float32),
        "next_obs": np.repeat(idx[:, None] + 1, obs_dim, 1).astype(np.float32),
        "terminated": idx % 3 == 0,
        "truncated": idx % 5 == 0,
        "human": np.zeros(n, bool) if human is None else np.asarray(human, bool),
        "policy_version": idx.astype(np.int64),
    }


def test_ring_buffer_wraps_and_keeps_newest():
    buf = ReplayBuffer(5, 2, 1)
    buf.add(make_batch(3))
    buf.add(make_batch(4, start=3))
    assert len(buf) == 5 and buf.pos == 2
    assert sorted(buf.data["reward"].tolist()) == [2, 3, 4, 5, 6]
    assert buf.data["reward"][:2].tolist() == [5, 6]  # overwrote the two oldest slots
    assert buf.data["actor_id"].tolist() == [-1] * 5  # optional field defaulted


def test_ring_buffer_batch_larger_than_capacity():
    buf = ReplayBuffer(4, 2, 1)
    buf.add(make_batch(10))
    assert len(buf) == 4
    assert sorted(buf.data["reward"].tolist()) == [6, 7, 8, 9]


def test_dual_replay_routes_by_human_flag():
    rep = DualReplay(100, 2, 1)
    human = np.array([1, 0, 0, 1, 1, 0, 0, 0], bool)
    rep.add(make_batch(8, human=human))
    h, a = rep.human, rep.agent
    assert sorted(h.data["reward"][: len(h)].tolist()) == [0, 3, 4]
    assert sorted(a.data["reward"][: len(a)].tolist()) == [1, 2, 5, 6, 7]
    assert h.data["human"][: len(h)].all() and not a.data["human"][: len(a)].any()
    assert len(rep) == 8


def test_sample_sources_and_uniform_union():
    rep = DualReplay(100, 2, 1)
    rep.add(make_batch(30))  # markers 0..29 agent
    rep.add(make_batch(10, human=np.ones(10), start=100))  # markers 100..109 human
    rng = np.random.default_rng(0)
    assert (rep.sample(500, rng, "human")["reward"] >= 100).all()
    assert (rep.sample(500, rng, "agent")["reward"] < 100).all()
    r = rep.sample(40_000, rng, "all")["reward"]
    assert abs((r >= 100).mean() - 0.25) < 0.01  # 10 of 40 transitions are human
    counts = np.unique(r, return_counts=True)[1]
    assert len(counts) == 40 and counts.min() > 800 and counts.max() < 1200  # ~1000 each
    # Rows stay aligned across fields.
    s = rep.sample(64, rng, "all")
    np.testing.assert_array_equal(s["obs"][:, 0], s["reward"])
    np.testing.assert_array_equal(s["next_obs"][:, 0], s["reward"] + 1)


def test_sample_into_preallocated_out():
    rep = DualReplay(10, 2, 1)
    rep.add(make_batch(6, human=[1, 0, 1, 0, 1, 0]))
    out = {"reward": np.empty(8, np.float32), "obs": np.empty((8, 2), np.float32)}
    s = rep.sample(8, np.random.default_rng(1), "all", keys=("reward", "obs"), out=out)
    assert s["reward"] is out["reward"]
    np.testing.assert_array_equal(out["obs"][:, 0], out["reward"])


def test_sample_empty_raises():
    rep = DualReplay(10, 2, 1)
    rep.add(make_batch(3))
    with pytest.raises(ValueError, match="empty"):
        rep.sample(4, np.random.default_rng(0), "human")
    with pytest.raises(ValueError, match="source"):
        rep.sample(4, np.random.default_rng(0), "both")


def test_state_dict_round_trip():
    rep = DualReplay(6, 2, 1)
    rep.add(make_batch(9, human=np.arange(9) % 4 == 0))
    state = rep.state_dict()
    other = DualReplay(6, 2, 1)
    other.load_state_dict(state)
    for name in ("agent", "human"):
        a, b = getattr(rep, name), getattr(other, name)
        assert (a.pos, a.size) == (b.pos, b.size)
        for k in a.data:
            np.testing.assert_array_equal(a.data[k], b.data[k])
    with pytest.raises(ValueError, match="capacity"):
        DualReplay(7, 2, 1).load_state_dict(state)


def _transitions(n, obs_dim=3, act_dim=2, seed=0, human_every=3):
    rng = np.random.default_rng(seed)
    return {
        "obs": rng.normal(size=(n, obs_dim)).astype(np.float32),
        "action": rng.uniform(-1, 1, (n, act_dim)).astype(np.float32),
        "reward": rng.normal(size=n).astype(np.float32),
        "next_obs": rng.normal(size=(n, obs_dim)).astype(np.float32),
        "terminated": rng.random(n) < 0.1, "truncated": rng.random(n) < 0.1,
        "human": np.arange(n) % human_every == 0,
        "policy_version": np.arange(n, dtype=np.int64),
    }


def _slice(batch, a, b):
    return {k: v[a:b] for k, v in batch.items()}


def test_replay_digest_ignores_batch_boundaries_and_sender():
    data = _transitions(50)
    whole = DualReplay(100, 3, 2)
    whole.add(data)
    pieces = DualReplay(100, 3, 2)
    for a, b in ((0, 1), (1, 17), (17, 49), (49, 50)):
        pieces.add({**_slice(data, a, b), "actor_id": np.full(b - a, 7), "seq": np.arange(a, b)})
    assert whole.digest == pieces.digest != bytes(32)


def test_replay_digest_sees_order_content_and_flags():
    data = _transitions(20)
    ref = DualReplay(100, 3, 2)
    ref.add(data)
    swapped = DualReplay(100, 3, 2)
    swapped.add(_slice(data, 10, 20))
    swapped.add(_slice(data, 0, 10))
    assert swapped.digest != ref.digest
    flipped = DualReplay(100, 3, 2)
    flipped.add({**data, "human": ~data["human"]})
    assert flipped.digest != ref.digest
    nudged = DualReplay(100, 3, 2)
    obs = data["obs"].copy()
    obs[5, 1] = np.nextafter(obs[5, 1], np.float32(np.inf))
    nudged.add({**data, "obs": obs})
    assert nudged.digest != ref.digest


def test_replay_digest_survives_a_checkpoint():
    data = _transitions(30)
    first = DualReplay(100, 3, 2)
    first.add(_slice(data, 0, 12))
    resumed = DualReplay(100, 3, 2)
    resumed.load_state_dict(first.state_dict())
    resumed.add(_slice(data, 12, 30))
    straight = DualReplay(100, 3, 2)
    straight.add(data)
    assert resumed.digest == straight.digest


def test_weights_sha256_covers_names_shapes_and_values():
    from common.learner import weights_sha256

    w = {"a": np.arange(6, dtype=np.float32).reshape(2, 3), "b": np.ones(3, np.float32)}
    assert weights_sha256(w) == weights_sha256({"b": w["b"].astype(np.float64), "a": w["a"]})
    assert weights_sha256(w) != weights_sha256({**w, "a": w["a"].reshape(3, 2)})
    assert weights_sha256(w) != weights_sha256({**w, "b": w["b"] * 2})
    assert weights_sha256(w) != weights_sha256({"c": w["a"], "b": w["b"]})
