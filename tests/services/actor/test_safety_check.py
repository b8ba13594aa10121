"""The safety check sees every step (one loop): an actor running at full speed evaluates the task's
trigger on every agent step and, while the supervisor's help is open, holds until it answers; so no
trigger state goes by unhandled, and every human transition stores the observation the oracle's
action was computed from. Real router, real supervisor with its oracle, real actor."""
import threading
import time

import numpy as np
import pytest

from common.interventions import ActiveTrackTrigger
from common.protocol import Keys, decode
from services.supervisor.core import SupervisorConfig

pytestmark = pytest.mark.timeout(180)
K = Keys()


def collect_transitions(session, actor, fields):
    """Every transition of `actor` as a tuple of `fields`, appended by a subscriber; (rows, lock, sub)."""
    rows, lock = [], threading.Lock()

    def on_batch(sample):
        m = decode("transitions", sample.payload.to_bytes())
        with lock:
            rows.extend(zip(*(m[f] for f in fields)))

    return rows, lock, session.declare_subscriber(K.transitions(actor), on_batch)


def wait_until(lock, done, timeout=90.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        with lock:
            if done():
                return
        time.sleep(0.05)


#: a budget that never runs out within these runs: every trigger state must reach the oracle
ENDLESS = dict(budget=1_000_000, total_steps=1_000_000)


def test_no_trigger_state_goes_by_unhandled_at_full_speed(session, supervisor_factory, actor_factory):
    rows, lock, sub = collect_transitions(session, "a1", ("obs", "human"))
    with supervisor_factory(SupervisorConfig(**ENDLESS), task="active_track", seed=0) as svc:
        with actor_factory(actor_id="a1", batch_size=32) as actor:
            t0 = time.monotonic()
            wait_until(lock, lambda: len(rows) >= 3_000 and sum(bool(h) for _, h in rows) >= 100)
            elapsed = time.monotonic() - t0
            core = actor.core
            assert core.help_open, "the supervisor's controls never invited the actor to ask"
    sub.undeclare()
    with lock:
        obs = np.array([o for o, _ in rows])
        human = np.array([bool(h) for _, h in rows])
    trigger = ActiveTrackTrigger()
    fired = np.array([trigger.needs_help(o, 1) for o in obs])
    agent_on_trigger = int(np.sum(fired & ~human))
    print(f"{len(obs)} transitions in {elapsed:.1f} s ({len(obs) / elapsed:.0f} steps/s), "
          f"{int(human.sum())} human, {int(fired.sum())} trigger states, {agent_on_trigger} taken by the agent")
    assert len(obs) >= 3_000 and human.sum() >= 100
    assert core.step_period == 0.0  # at full speed, not paced (the rate above is printed, not asserted)
    assert agent_on_trigger == 0  # every trigger state was handed to the oracle before a step
    assert svc.oracle.takeovers > 0
    # commands re-sent for a state the actor has left are refused, never applied to a later one
    print(f"stale commands refused: {core.rejects.snapshot().get('stale_state', 0)}")


def test_human_transitions_store_the_observation_the_action_was_computed_from(session, supervisor_factory,
                                                                             actor_factory):
    from common.operators import make_operator

    rows, lock, sub = collect_transitions(session, "a1", ("obs", "action", "human"))
    with supervisor_factory(SupervisorConfig(**ENDLESS), task="active_track", seed=0):
        with actor_factory(actor_id="a1", batch_size=16):
            wait_until(lock, lambda: sum(bool(h) for _, _, h in rows) >= 60)
    sub.undeclare()
    # the oracle's operator (noise 0, delay 0) is a function of the observation it saw, reset at each
    # takeover; its first command of a lease depends only on that observation: recompute it
    operator = make_operator("active_track")
    firsts = [(o, a) for i, (o, a, h) in enumerate(rows) if h and (i == 0 or not rows[i - 1][2])]
    assert len(firsts) >= 3
    for o, a in firsts:
        operator.reset()
        np.testing.assert_allclose(operator.act(np.asarray(o, np.float64)), a, atol=1e-5)
