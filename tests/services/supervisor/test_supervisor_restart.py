"""The supervisor killed with SIGKILL and started again (real processes: supervisor, actor, router):
no epoch is reused, the used steps go on from where they were (never back to 0), the actor holds
while no supervisor answers (no human step without a lease, no agent step on a state that needed
help), and the oracle intervenes again after the restart."""
import signal
import threading
import time
from pathlib import Path

import pytest

from common.protocol import Keys, decode
from common.tasks import task_spec
from tests.services.processes import spawn, wait_for

ROOT = Path(__file__).resolve().parents[3]
K = Keys()
#: seconds after the kill by which a step already commanded must have reached us (deadline 0.1 s + batching)
IN_FLIGHT_S = 0.5


class Observer:
    """What a test session sees: controls, leases budgets and first-seen transition batches, stamped."""

    def __init__(self, session):
        self.lock = threading.Lock()
        self.controls: list[tuple[float, dict]] = []
        self.budgets: list[tuple[float, dict]] = []
        self.batches: dict[tuple[str, int], tuple[float, dict]] = {}
        session.declare_subscriber(K.control("*"), lambda s: self._add(self.controls, decode("control", s.payload)))
        session.declare_subscriber(K.leases, lambda s: self._add(self.budgets, decode("leases", s.payload)["budget"]))
        session.declare_subscriber(K.transitions("*"), lambda s: self._batch(decode("transitions", s.payload)))

    def _add(self, into: list, msg: dict) -> None:
        with self.lock:
            into.append((time.time(), msg))

    def _batch(self, msg: dict) -> None:
        with self.lock:  # a resent batch (same actor and seq) counts once, at its first arrival
            self.batches.setdefault((msg["actor"], msg["seq"]), (time.time(), msg))

    def used(self) -> int:
        with self.lock:
            return self.budgets[-1][1]["used"] if self.budgets else -1

    def controls_since(self, t: float) -> list[dict]:
        with self.lock:
            return [m for at, m in self.controls if at >= t]

    def batches_between(self, t0: float, t1: float) -> list[dict]:
        with self.lock:
            return [m for at, m in self.batches.values() if t0 <= m["sent"] < t1]


@pytest.mark.slow  # a process kill and restart
@pytest.mark.timeout(300)
def test_supervisor_sigkill_and_restart_keeps_epochs_budget_and_the_actor_holds(router, session, tmp_path):
    seen = Observer(session)
    sup_argv = ("supervisor", "--router", router, "--run-dir", str(tmp_path / "supervisor"), "--task", "active_track",
                "--method", "gail_sac", "--budget", "100000", "--total-steps", "100000")
    logs = [(tmp_path / f"{n}.log").open("w") for n in ("supervisor1", "actor", "supervisor2")]
    supervisor = spawn(*sup_argv, log=logs[0])
    actor = spawn("actor", "--router", router, "--actor-id", "a0", "--step-rate", "100", "--seed", "3", log=logs[1])
    trigger = task_spec("active_track").make_trigger()
    try:
        wait_for(lambda: seen.used() >= 60, "the oracle to spend 60 steps", 180)
        wait_for(lambda: (c := seen.controls_since(time.time() - 1.0)) and c[-1]["help"], "a control with help open")
        supervisor.send_signal(signal.SIGKILL)
        assert supervisor.wait(30) == -signal.SIGKILL
        t_kill = time.time()
        used_before = seen.used()
        epoch_before = max(m["epoch"] for _, m in seen.controls)
        # while no supervisor answers: wait until the actor has met states that need help (and held)
        wait_for(lambda: time.time() > t_kill + 3.0, "3 s without a supervisor", 10)
        t_restart = time.time()
        downtime = seen.batches_between(t_kill + IN_FLIGHT_S, t_restart)
        supervisor = spawn(*sup_argv, log=logs[2])
        first = wait_for(lambda: seen.controls_since(t_restart), "a control from the restarted supervisor", 120)
        print(f"supervisor restart: first control {first[0]['sent'] - t_restart:.2f} s after the start")
        wait_for(lambda: seen.used() > used_before + 20, "the oracle to intervene again after the restart", 120)
        assert actor.poll() is None
    finally:
        for p in (supervisor, actor):
            if p.poll() is None:
                p.terminate()
                p.wait(30)
        for f in logs:
            f.close()
    # no epoch reused: every control of the restarted supervisor is above anything granted before
    after = seen.controls_since(t_restart)
    assert after and min(m["epoch"] for m in after) > epoch_before, (epoch_before, after[:3])
    # used steps continue: no budget after the restart below the last one before it
    budgets_after = [b["used"] for at, b in seen.budgets if at >= t_restart]
    assert budgets_after and min(budgets_after) >= used_before, (used_before, budgets_after[:5])
    # the actor held while no supervisor answered
    steps = [(obs, human) for m in downtime for obs, human in zip(m["obs"], m["human"])]
    assert not any(human for _, human in steps), "a human step without a supervisor"
    assert not [obs for obs, _ in steps if trigger.needs_help(obs, 0)], "an agent step on a state that needed help"
    restarted_log = (tmp_path / "supervisor2.log").read_text()
    assert "Traceback" not in restarted_log, restarted_log[-3000:]
