"""LearnerService without transport: streams, rejections, UTD pacing, weights, checkpoints."""
import numpy as np
import pytest

from common.learner import Policy
from common.protocol import decode, encode
from services.learner.core import LearnerService, LearnerServiceConfig

from learner_test_helpers import ACT_DIM, OBS_DIM, SMALL, make_batch

pytestmark = pytest.mark.timeout(90)


def service(**kw) -> LearnerService:
    base = dict(task="active_track", method="hi_sac", steps=10_000, learning_starts=40, learner=dict(SMALL))
    base.update(kw)
    return LearnerService(LearnerServiceConfig(**base), OBS_DIM, ACT_DIM)


def test_config_resolves_task_defaults_and_rejects_nonsense(tmp_path):
    cfg = LearnerServiceConfig(task="gauze_retrieve").resolved()
    assert cfg.steps == 40_000 and cfg.learning_starts == 1_000 and cfg.run_dir.endswith("learner")
    for bad in (dict(utd=-1.0), dict(weights_every=0), dict(steps=0), dict(learner={"method": "sac"}),
                dict(task="nope")):
        with pytest.raises(ValueError):
            LearnerServiceConfig(**bad).resolved()


def test_sequences_count_gaps_drop_duplicates_and_reset_on_restart():
    s = service()
    assert s.on_transitions(make_batch("a", 0)) == 8
    assert s.on_transitions(make_batch("a", 1)) == 8
    assert s.on_transitions(make_batch("a", 1)) == 0  # duplicate: dropped
    assert s.on_transitions(make_batch("a", 0)) == 0  # duplicate of seq 0 (same `sent`): dropped
    assert s.on_transitions(make_batch("a", 4)) == 8  # 2 and 3 lost
    assert s.on_transitions(make_batch("a", 3)) == 0  # late, already past: a duplicate
    assert (s.gaps, s.duplicates, s.restarts) == (2, 3, 0)
    # the actor restarts: a new incarnation numbers from 0 again, with a later `sent`
    assert s.on_transitions(make_batch("a", 0, sent=100.0)) == 8
    assert s.on_transitions(make_batch("a", 1, sent=100.1)) == 8
    assert (s.gaps, s.duplicates, s.restarts) == (2, 3, 1)
    # another actor joining at seq 7 (it started before us): recorded, not a gap
    assert s.on_transitions(make_batch("b", 7)) == 8
    st = s.stats()
    assert st["actors"]["b"]["first_seq"] == 7 and st["gaps"] == 2
    assert st["actors"]["a"] == {**st["actors"]["a"], "batches": 5, "transitions": 40, "gaps": 2, "duplicates": 3,
                                 "restarts": 1, "last_seq": 1}
    assert s.env_steps == 48 == len(s.learner.replay)
    # the replay records which actor and batch each transition came from
    ids = s.learner.replay.agent.data["actor_id"][:48]
    assert sorted(set(ids.tolist())) == [0, 1]


def test_invalid_batch_is_rejected_whole_and_counted():
    s = service()
    s.on_transitions(make_batch("a", 0))
    bad = make_batch("a", 1)
    bad["action"][3] = 5.0  # outside [-1, 1]: the whole batch goes
    assert s.on_transitions(bad) == 0
    wrong_dims = make_batch("a", 2, obs_dim=OBS_DIM + 1)
    assert s.on_transitions(wrong_dims) == 0
    assert s.env_steps == 8 and len(s.learner.replay) == 8
    assert s.rejects.snapshot() == {"invalid_batch": 2}
    assert s.on_transitions(make_batch("a", 3)) == 8
    assert s.gaps == 0  # rejected batches arrived: not gaps
    s.reject("protocol", "not msgpack")
    st = s.stats()
    assert st["rejected"] == 3 and st["rejects"]["protocol"] == 1 and st["actors"]["a"]["rejected"] == 2


def test_plain_sac_rejects_human_steps():
    s = service(method="sac")
    assert s.on_transitions(make_batch("a", 0, human=True)) == 0
    assert s.rejects.snapshot() == {"human_for_sac": 1} and s.env_steps == 0
    assert s.on_transitions(make_batch("a", 1, human=False)) == 8


def test_human_and_agent_counts_and_policy_lag():
    s = service()
    s.on_transitions(make_batch("a", 0, n=6, human=[True, True, False, False, False, False]))
    st = s.stats()
    assert (st["human"], st["agent"]) == (2, 4)
    for i in range(1, 6):
        s.on_transitions(make_batch("a", i))
    s.step(s.updates_due())
    v = s.learner.policy_version
    assert v > 0
    s.on_transitions(make_batch("a", 6, n=4, version=v - 3))
    s.on_transitions(make_batch("a", 7, n=5, version=-1))  # random actions before any weights: no lag
    lag = s.stats()["policy_lag"]
    # 46 transitions at lag 0 (ingested when the learner was at version 0), 4 at lag 3
    assert lag == pytest.approx(4 * 3 / 50)


@pytest.mark.parametrize("utd", [1.0, 0.5, 2.0])
def test_updates_due_follows_the_utd_ratio(utd):
    s = service(utd=utd)
    s.on_transitions(make_batch("a", 0, n=39))
    assert s.updates_due() == 0 and not s.learner.ready
    s.on_transitions(make_batch("a", 1, n=1))  # 40 = learning_starts: the first update is owed (train.py)
    assert s.updates_due() == int(utd * 1)
    s.on_transitions(make_batch("a", 2, n=20))  # 60 ingested: 21 steps eligible
    due = s.updates_due()
    assert due == int(np.floor(utd * 21))
    assert s.step(due) == due and s.updates_due() == 0
    s.on_transitions(make_batch("a", 3, n=10))
    assert s.updates_due() == int(np.floor(utd * 31)) - due


def test_update_debt_cap_forgives_the_excess():
    s = service(max_update_debt=5)
    s.on_transitions(make_batch("a", 0, n=100))
    assert s.updates_due() == 5 and s.skipped_updates == 56
    s.step(5)
    s.on_transitions(make_batch("a", 1, n=3))
    assert s.updates_due() == 3


def test_weights_message_versions_and_policy():
    s = service()
    w0 = s.weights_message()
    assert w0["version"] == 0 and w0["obs_dim"] == OBS_DIM and w0["act_dim"] == ACT_DIM and w0["hidden"] == [32, 32]
    s.on_transitions(make_batch("a", 0, n=50))
    s.step(s.updates_due())
    w = decode("weights", encode("weights", s.weights_message()))
    assert w["version"] == s.learner.policy_version == w["learner_steps"] == 11
    assert w["env_steps"] == 50 and w["method"] == "hi_sac"
    policy = Policy(w["obs_dim"], w["act_dim"], w["hidden"])
    policy.load_weights({k: np.array(v) for k, v in w["tensors"].items()})  # decoded arrays are read-only
    obs = np.zeros(OBS_DIM, np.float32)
    np.testing.assert_allclose(policy.act(obs, deterministic=True), s.learner.act(obs, deterministic=True), atol=1e-6)
    assert s.stats()["weights_version"] == 11


def test_done_after_steps_and_later_batches_dropped():
    s = service(steps=20)
    s.on_transitions(make_batch("a", 0, n=16))
    assert not s.done
    s.on_transitions(make_batch("a", 1, n=8))  # crosses steps: the whole batch is kept
    assert s.done and s.env_steps == 24 and s.finished  # not ready (learning_starts 40): nothing owed
    assert s.on_transitions(make_batch("a", 2)) == 0 and s.after_done == 1


def test_checkpoint_restore_continues_the_same_counters(tmp_path):
    a = service()
    a.on_transitions(make_batch("a", 0, n=30, human=True))
    a.on_transitions(make_batch("a", 1, n=30))
    a.on_transitions(make_batch("a", 3, n=10))  # one gap
    a.on_transitions(make_batch("a", 3, n=10))  # one duplicate
    a.on_transitions(make_batch("b", 0, n=10))
    bad = make_batch("b", 1)
    bad["reward"] = bad["reward"][:3]  # wrong row count
    a.on_transitions(bad)
    a.step(a.updates_due())
    path = a.checkpoint(tmp_path / "learner.pt")
    assert path.exists() and not (tmp_path / "learner.pt.tmp").exists()

    b = service()
    b.restore(path)
    assert b.stats() == {**a.stats(), "updates_per_s": b.stats()["updates_per_s"]}
    assert b.learner.policy_version == a.learner.policy_version and b.env_steps == a.env_steps == 80
    # both continue identically: the next batch of `a` continues its sequence, an old one is a duplicate
    for s in (a, b):
        assert s.on_transitions(make_batch("a", 3)) == 0
        assert s.on_transitions(make_batch("a", 5, n=20)) == 20
        s.step(s.updates_due())
    assert a.stats()["gaps"] == b.stats()["gaps"] == 2
    wa, wb = a.learner.weights(), b.learner.weights()
    for k in wa:
        np.testing.assert_array_equal(wa[k], wb[k])


def test_restore_refuses_another_method(tmp_path):
    a = service()
    a.on_transitions(make_batch("a", 0))
    path = a.checkpoint(tmp_path / "learner.pt")
    with pytest.raises(ValueError, match="method"):
        service(method="ia_sac").restore(path)


@pytest.mark.parametrize("utd", [1.0, 2.0, 0.5])
def test_trained_env_steps_is_where_proctor_train_would_be(utd):
    s = service(utd=utd)
    s.on_transitions(make_batch("a", 0, n=30))
    assert s.trained_env_steps == 30  # not training yet: everything ingested counts
    s.on_transitions(make_batch("a", 1, n=70))  # 100 ingested, learning_starts 40
    assert s.trained_env_steps == 39  # owes updates for steps 40..100
    s.step(4)
    assert s.trained_env_steps == 39 + int(4 / utd)
    s.step(s.updates_due())
    assert s.trained_env_steps == 100 == s.weights_message()["env_steps"]
    assert s.stats()["trained_env_steps"] == 100


def test_learner_stats_carry_the_count_of_targets_the_bound_cut_through_the_wire_and_a_restore(tmp_path):
    """`proctor up`'s path of q/targets_clipped: the `losses` map of `learner_stats` holds the learner's
    count (one target per batch row and update), it survives encode/decode and a checkpoint restore,
    and it is 0 without a bound."""
    cut_all = dict(SMALL, q_target_max=-1e9)  # below every target: each update cuts batch_size of them
    a = service(learner=cut_all)
    a.on_transitions(make_batch("a", 0, n=60))
    updates = a.step(a.updates_due())
    assert updates > 0
    sent = decode("learner_stats", encode("learner_stats", a.stats_message()))
    assert sent["stats"]["losses"]["q/targets_clipped"] == updates * SMALL["batch_size"]
    b = service(learner=cut_all)
    b.restore(a.checkpoint(tmp_path / "learner.pt"))
    assert b.stats()["losses"]["q/targets_clipped"] == updates * SMALL["batch_size"]
    plain = service()
    plain.on_transitions(make_batch("a", 0, n=60))
    plain.step(plain.updates_due())
    assert plain.stats()["losses"]["q/targets_clipped"] == 0
