"""LearnerService durability on real files: checkpoint + journal replay, torn tail, acks, ordered streams."""
import os

import numpy as np
import pytest

from common.journal import SUFFIX
from common.protocol import decode, encode
from services.learner.core import LearnerService, LearnerServiceConfig

from learner_test_helpers import ACT_DIM, OBS_DIM, SMALL, make_batch

pytestmark = pytest.mark.timeout(90)


def service(**kw) -> LearnerService:
    base = dict(task="active_track", method="hi_sac", steps=10_000, learning_starts=10_000, learner=dict(SMALL))
    base.update(kw)
    return LearnerService(LearnerServiceConfig(**base), OBS_DIM, ACT_DIM)


def ordered(actor, seq, incarnation="inc-1", oldest=None, **kw):
    """A batch of an actor that holds its batches until acknowledged (new scheme)."""
    return {**make_batch(actor, seq, **kw), "incarnation": incarnation,
            "oldest_unacked": seq if oldest is None else oldest}


def replay_rows(s: LearnerService):
    r = s.learner.replay
    return {name: (buf.data["seq"][: len(buf)].tolist(), buf.data["obs"][: len(buf)].copy())
            for name, buf in (("agent", r.agent), ("human", r.human))}


def stream_table(s: LearnerService):
    return {a: {k: v for k, v in vars(st).items() if k != "start_sent"} for a, st in s.actors.items()}


def test_checkpoint_plus_journal_brings_back_replay_and_stream_table_exactly(tmp_path):
    live = service()
    live.open_journal(tmp_path / "journal")
    for seq in range(6):
        live.on_transitions(ordered("a", seq, human=seq % 2 == 0))
        live.on_transitions(ordered("b", seq))
    live.checkpoint(tmp_path / "learner.pt")  # covers 12 records
    for seq in range(6, 10):
        live.on_transitions(ordered("a", seq, human=True))
    live.on_transitions(ordered("a", 9))  # a duplicate: journaled, counted again on replay
    live.on_transitions(ordered("b", 8, oldest=6))  # out of order: 6 and 7 still to come
    live.sync_journal(force=True)
    # the process dies here (no checkpoint, no close)
    back = service()
    back.restore(tmp_path / "learner.pt")
    assert back.env_steps == 12 * 8
    assert back.open_journal(tmp_path / "journal") == 6
    assert back.env_steps == live.env_steps == 16 * 8
    assert back.learner.replay.digest == live.learner.replay.digest
    assert replay_rows(back)["human"][0] == replay_rows(live)["human"][0]
    np.testing.assert_array_equal(replay_rows(back)["agent"][1], replay_rows(live)["agent"][1])
    assert stream_table(back) == stream_table(live)
    assert (back.duplicates, back.out_of_order) == (1, 1)
    assert back.ack_message()["acks"] == {"a": {"incarnation": "inc-1", "seq": 9},
                                          "b": {"incarnation": "inc-1", "seq": 5}}
    # it goes on numbering after what it replayed; a second restart replays nothing twice
    back.on_transitions(ordered("b", 6))
    back.sync_journal(force=True)
    again = service()
    again.restore(tmp_path / "learner.pt")
    assert again.open_journal(tmp_path / "journal") == 7
    assert again.env_steps == 17 * 8 and stream_table(again) == stream_table(back)


def test_a_checkpoint_deletes_the_segments_it_covers(tmp_path):
    s = service()
    s.open_journal(tmp_path / "j")
    for seq in range(3):
        s.on_transitions(ordered("a", seq))
    s.checkpoint(tmp_path / "learner.pt")
    s.on_transitions(ordered("a", 3))
    s.checkpoint(tmp_path / "learner.pt")
    assert len(list((tmp_path / "j").glob(f"*{SUFFIX}"))) == 1  # only the new, empty segment
    fresh = service()
    fresh.restore(tmp_path / "learner.pt")
    assert fresh.open_journal(tmp_path / "j") == 0 and fresh.env_steps == 32


def test_a_torn_journal_tail_is_cut_and_only_that_batch_is_missing(tmp_path):
    s = service()
    s.open_journal(tmp_path / "j")
    for seq in range(4):
        s.on_transitions(ordered("a", seq))
    s.sync_journal(force=True)
    (seg,) = (tmp_path / "j").glob(f"*{SUFFIX}")
    with open(seg, "r+b") as f:  # killed in the middle of writing the last record
        f.truncate(seg.stat().st_size - 100)
    back = service()  # no checkpoint yet: the whole journal is replayed
    assert back.open_journal(tmp_path / "j") == 3
    assert back.journal.torn_records == 1 and back.stats()["journal"]["torn_bytes"] > 0
    assert back.env_steps == 24 and back.actors["a"].last_seq == 2
    # the actor still holds seq 3 (never acknowledged: it was not durable) and resends it
    assert back.ack_message()["acks"]["a"]["seq"] == 2
    assert back.on_transitions(ordered("a", 3)) == 8


def test_acks_name_only_what_is_fsynced(tmp_path):
    s = service(journal_sync_ms=1e9, journal_sync_records=3)
    s.open_journal(tmp_path / "j")
    s.on_transitions(ordered("a", 0))
    s.on_transitions(ordered("a", 1))
    assert not s.sync_journal()  # neither 3 records nor the time: no commit yet
    assert s.ack_message()["acks"] == {}
    s.on_transitions(ordered("a", 2))
    assert s.sync_journal()  # three wait: the group commit is due
    ack = decode("ack", encode("ack", s.ack_message()))
    assert ack["acks"] == {"a": {"incarnation": "inc-1", "seq": 2}} and ack["run"] == s.run_id
    assert ack["boot"] != service().boot_id


def test_ordered_streams_wait_for_missing_batches_and_restart_on_a_new_incarnation():
    s = service()
    assert s.on_transitions(ordered("a", 5, oldest=3)) == 0  # 3 and 4 come first (a resend)
    assert s.on_transitions(ordered("a", 3, oldest=3)) == 8
    assert s.on_transitions(ordered("a", 5, oldest=4)) == 0  # 4 is still held by the actor
    assert s.on_transitions(ordered("a", 4, oldest=4)) == 8
    assert s.on_transitions(ordered("a", 5, oldest=4)) == 8
    assert s.on_transitions(ordered("a", 4, oldest=4)) == 0  # duplicate of a resend
    assert (s.out_of_order, s.duplicates, s.gaps) == (2, 1, 0)
    # acknowledged elsewhere (a learner that lost its run dir): no longer held, so a gap, not a wait
    assert s.on_transitions(ordered("a", 9, oldest=9)) == 8 and s.gaps == 3
    # the actor lost its run dir: a new incarnation starts a new stream
    assert s.on_transitions(ordered("a", 0, incarnation="inc-2")) == 8
    assert s.restarts == 1 and s.actors["a"].incarnation == "inc-2" and s.actors["a"].last_seq == 0


def test_a_journal_younger_than_the_checkpoint_numbers_past_it(tmp_path):
    s = service()
    s.open_journal(tmp_path / "j")
    for seq in range(3):
        s.on_transitions(ordered("a", seq))
    s.checkpoint(tmp_path / "learner.pt")
    s.close_journal()
    for f in (tmp_path / "j").iterdir():
        os.remove(f)  # the journal directory was lost, the checkpoint kept
    back = service()
    back.restore(tmp_path / "learner.pt")
    back.open_journal(tmp_path / "j")
    back.on_transitions(ordered("a", 3))
    back.sync_journal(force=True)
    again = service()
    again.restore(tmp_path / "learner.pt")
    assert again.open_journal(tmp_path / "j") == 1 and again.env_steps == 32
