"""The actor's outbox on real files: held until acked, resends, a restart continues the stream."""
import numpy as np
import pytest

from common.journal import SUFFIX
from common.protocol import decode, encode
from services.actor import outbox as outbox_mod
from services.actor.core import ActorConfig, ActorCore
from services.actor.outbox import Outbox, read_counters

pytestmark = pytest.mark.timeout(60)


def core(tmp_path=None, **kw):
    cfg = dict(actor_id="a1", task="active_track", seed=3, publish_frames=False, batch_size=4, resend_interval=2.0)
    if tmp_path is not None:
        cfg["run_dir"] = str(tmp_path / "a1")
    cfg.update(kw)
    return ActorCore(ActorConfig(**cfg))


def ack(c, seq, run="r1", boot="b1", incarnation=None):
    return decode("ack", encode("ack", {"sent": 0.0, "learner": "0", "run": run, "boot": boot, "acks": {
        "a1": {"incarnation": incarnation or c.incarnation, "seq": seq}}}))


def step_and_drain(c, n, now):
    out = []
    for _ in range(n):
        assert c.tick(now)
        out += c.drain(now)
    return out


def test_batches_are_held_until_acked_and_name_their_stream(tmp_path):
    c = core()
    sent = step_and_drain(c, 12, 0.0)
    assert [m["seq"] for m in sent] == [0, 1, 2]
    assert {m["incarnation"] for m in sent} == {c.incarnation}
    assert [m["oldest_unacked"] for m in sent] == [0, 0, 0]
    assert c.unacked_batches == 3 and c.outbox.transitions_produced == 12
    assert c.on_ack(ack(c, 1), now=0.1) == 2 and c.unacked_batches == 1
    assert c.on_ack(ack(c, 1, incarnation="someone-else"), now=0.1) == 0
    (m,) = step_and_drain(c, 4, 0.2)
    assert (m["seq"], m["oldest_unacked"]) == (3, 2)
    for msg in sent:  # what goes on the wire is valid
        decode("transitions", encode("transitions", msg))


def test_a_new_learner_process_gets_every_held_batch_again_in_order():
    c = core()
    step_and_drain(c, 12, 0.0)
    c.on_ack(ack(c, 0), now=0.0)
    assert c.drain(0.1) == []  # the same learner: nothing to resend yet
    c.on_ack(ack(c, 0, boot="b2"), now=0.2)  # restarted (same run: it resumed), has seq 0
    resent = c.drain(0.2)
    assert [m["seq"] for m in resent] == [1, 2] and [m["oldest_unacked"] for m in resent] == [1, 1]
    assert c.stats["resent_batches"] == 2 and c.stats["learner_restarts_seen"] == 1
    more = step_and_drain(c, 4, 0.3)
    assert [m["seq"] for m in more] == [3]  # once only


def test_no_ack_progress_for_the_resend_interval_resends():
    c = core(resend_interval=1.0)
    step_and_drain(c, 8, 0.0)
    assert c.drain(5.0) == []  # no learner ever acknowledged: nobody to resend to
    c.on_ack(ack(c, -1), now=5.0)  # a learner that has none of them (they went out before it came)
    assert [m["seq"] for m in c.drain(5.0)] == [0, 1]
    assert c.drain(5.9) == []
    assert [m["seq"] for m in c.drain(6.1)] == [0, 1]  # still no progress: again after the interval
    c.on_ack(ack(c, 0), now=6.2)
    assert c.drain(7.1) == []  # progress at 6.2
    c.request_resend()  # the learner's liveliness token came back
    assert [m["seq"] for m in c.drain(7.2)] == [1]


def test_a_human_step_is_its_own_batch_at_once():
    c = core(batch_size=64)
    assert c.tick(0.0) and c.drain(0.0) == []  # an agent step waits for its batch
    c.on_control({"actor": "a1", "mode": "human", "station": "s1", "epoch": 1, "sent": 0.0}, 0.0)
    c.on_cmd({"actor": "a1", "station": "s1", "epoch": 1, "seq": 0, "sent": 0.0,
              "action": np.zeros(3, np.float32)}, 0.001)
    assert c.tick(0.002)
    (m,) = c.drain(0.002)
    assert m["human"].tolist() == [False, True] and c.outbox.human_produced == 1


def test_a_restarted_actor_continues_its_sequence_and_resends_what_is_unacked(tmp_path):
    c = core(tmp_path)
    step_and_drain(c, 20, 0.0)
    c.on_ack(ack(c, 2), now=0.0)
    incarnation, produced = c.incarnation, c.outbox.transitions_produced
    # killed: nothing closed, nothing flushed beyond what produce() fsynced
    again = core(tmp_path)
    assert again.incarnation == incarnation and again.batch_seq == 5
    assert again.outbox.transitions_produced == produced == 20
    resent = again.drain(0.0)
    assert [m["seq"] for m in resent] == [3, 4]  # the held ones first, in order
    np.testing.assert_array_equal(resent[0]["obs"], c.outbox.held[3]["obs"])
    nxt = step_and_drain(again, 4, 0.1)
    assert [m["seq"] for m in nxt] == [5]
    expected = {"incarnation": incarnation, "next_seq": 6, "transitions_produced": 24, "human_produced": 0,
                "unacked": 3}
    counters = read_counters(tmp_path / "a1")
    assert {k: counters[k] for k in expected} == expected
    c.close()
    again.close()


def test_a_fresh_run_dir_is_a_new_stream_and_no_run_dir_writes_nothing(tmp_path):
    a, b = core(tmp_path / "x"), core(tmp_path / "y")
    assert a.incarnation != b.incarnation and a.batch_seq == b.batch_seq == 0
    c = core()
    step_and_drain(c, 8, 0.0)
    assert not (tmp_path / "a1").exists() and c.outbox.journal is None
    serial = core(keep_until_acked=False)
    sent = step_and_drain(serial, 8, 0.0)
    assert serial.unacked_batches == 0 and [m["oldest_unacked"] for m in sent] == [0, 1]


def test_the_outbox_journal_is_compacted_and_keeps_what_is_held(tmp_path, monkeypatch):
    monkeypatch.setattr(outbox_mod, "COMPACT_EVERY", 5)
    box = Outbox(str(tmp_path))
    c = core()  # only to make well-formed batches
    for _ in range(8):
        c.tick(0.0)
        for m in c.drain(0.0, force=True):
            box.produce([{**m, "seq": box.take_seq()}])
    box.ack(5)  # 9 records since the start: compacted, 6 and 7 re-written
    assert len(list((tmp_path / "outbox").glob(f"*{SUFFIX}"))) == 1
    box.journal.close()
    again = Outbox(str(tmp_path))
    assert sorted(again.held) == [6, 7] and again.next_seq == 8 and again.transitions_produced == 8


def test_the_run_dir_may_name_the_actor_as_compose_does(tmp_path):
    c = core(run_dir=str(tmp_path / "actors" / "{actor_id}"))
    assert c.cfg.run_dir == str(tmp_path / "actors" / "a1") and (tmp_path / "actors" / "a1" / "outbox").is_dir()
    c.close()
