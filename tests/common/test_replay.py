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
