"""The actor's outbox: every batch it produced, held until the learner acknowledges it as durable.

docs/architecture.md, "Durability". `Outbox` keeps the actor's stream state: its `incarnation`
(the stream's name, random when the stream begins), the next batch `seq`, the produced-transition
counters (`transitions_produced`, `human_produced`; what a chaos run counts as produced) and the
batches not yet acknowledged, in seq order.

With a run directory it keeps all of that durably in an append-only journal
(`<run_dir>/outbox/`, common/journal.py): `produce(batches)` appends one record per batch and
fsyncs before the batches count as produced (and before the actor sends them), so a restarted
actor reloads its state, resends what is unacknowledged and continues its sequence. Every record
carries the stream state after it, so the last record is the state. An acknowledgement appends a
state record handed to the OS without an fsync (if it is lost, an acknowledged batch is resent
once after a restart and the learner drops it as a duplicate); every `COMPACT_EVERY` records the
journal is compacted: a new segment starts with a
state record and the batches still held, then the older segments are deleted.

Without a run directory nothing touches the disk: the state lives as long as the process (a new
incarnation at every start, seq from 0). With `keep=False` (the serial topology, where nobody
acknowledges) nothing is held at all.
"""
from __future__ import annotations

import logging
import secrets
from pathlib import Path

import msgpack

log = logging.getLogger("proctor.actor.outbox")

#: records after which the outbox journal is compacted
COMPACT_EVERY = 512
OUTBOX_DIR = "outbox"


class Outbox:
    """Batches sent and not yet acknowledged, plus the actor's stream state (see the module docstring)."""

    def __init__(self, run_dir: str | None = None, keep: bool = True):
        self.keep = keep
        self.incarnation = secrets.token_hex(8)
        self.next_seq = 0
        self.transitions_produced = 0
        self.human_produced = 0
        self.acked = -1
        """the newest seq the learner acknowledged (of this incarnation)"""
        self.held: dict[int, dict] = {}
        """seq -> the batch (a `transitions` message's fields), in seq order"""
        self.journal = None
        self._records_since_compaction = 0
        if run_dir is not None:
            self._open(Path(run_dir) / OUTBOX_DIR)

    # ------------------------------------------------------------------ durable state

    def _open(self, directory: Path) -> None:
        from common.journal import Journal
        from common.protocol import decode

        self.journal = Journal(directory, sync_ms=0.0, sync_records=1)
        state, batches = None, {}
        for record in self.journal.records():
            body = msgpack.unpackb(record.payload, raw=False)
            state = body["state"]
            if body.get("batch") is not None:
                msg = decode("transitions", body["batch"])
                batches[int(msg["seq"])] = msg
            self._records_since_compaction += 1
        self.journal.forget_read_records()
        if state is None:
            self._append_state()  # a fresh stream: its incarnation is on disk before its first batch
            self.journal.sync()
            return
        self.incarnation, self.next_seq = str(state["incarnation"]), int(state["next_seq"])
        self.transitions_produced, self.human_produced = int(state["produced"]), int(state["human"])
        self.acked = int(state["acked"])
        self.held = {seq: m for seq, m in sorted(batches.items()) if seq > self.acked} if self.keep else {}
        log.info("outbox %s: incarnation %s continues at seq %d (%d produced, %d human, %d batches unacknowledged,"
                 " torn tail cut: %d bytes)", directory, self.incarnation, self.next_seq, self.transitions_produced,
                 self.human_produced, len(self.held), self.journal.torn_bytes)

    def _state(self) -> dict:
        return {"incarnation": self.incarnation, "next_seq": self.next_seq, "produced": self.transitions_produced,
                "human": self.human_produced, "acked": self.acked}

    def _append_state(self, batch: bytes | None = None) -> None:
        self.journal.append(msgpack.packb({"state": self._state(), "batch": batch}, use_bin_type=True))
        self._records_since_compaction += 1

    # ------------------------------------------------------------------ producing and acknowledging

    def take_seq(self) -> int:
        """The seq of the next batch."""
        seq = self.next_seq
        self.next_seq += 1
        return seq

    @property
    def oldest_unacked(self) -> int:
        """The lowest seq still held (the next seq when nothing is)."""
        return next(iter(self.held), self.next_seq)

    def produce(self, batches: list[dict]) -> None:
        """Record new batches (with a run dir: journaled and fsynced) and count them as produced."""
        if not batches:
            return
        from common.protocol import encode

        for msg in batches:
            self.transitions_produced += len(msg["reward"])
            self.human_produced += int(msg["human"].sum())
            if self.journal is not None:
                self._append_state(encode("transitions", msg))
            if self.keep:
                self.held[int(msg["seq"])] = msg
        if self.journal is not None:
            self.journal.sync()

    def ack(self, seq: int) -> int:
        """The learner has `seq` and everything before it durably: drop them; returns how many went."""
        if seq <= self.acked:
            return 0
        self.acked = seq
        gone = [s for s in self.held if s <= seq]
        for s in gone:
            del self.held[s]
        if self.journal is not None:
            self._append_state()
            self.journal.flush()
            if self._records_since_compaction >= COMPACT_EVERY:
                self.compact()
        return len(gone)

    def compact(self) -> None:
        """Start a new journal segment with the state and the held batches, then delete the older ones."""
        from common.protocol import encode

        before = self.journal.last
        self.journal.rotate()
        self._records_since_compaction = 0
        self._append_state()
        for msg in self.held.values():
            self._append_state(encode("transitions", msg))
        self.journal.sync()
        self.journal.discard_through(before)

    def close(self) -> None:
        if self.journal is not None:
            self.journal.close()
            self.journal = None


def read_counters(run_dir) -> dict:
    """An actor's durable counters from its run directory (for reports): incarnation, next_seq,
    transitions_produced, human_produced, unacked batches. Reads the journal (cutting no tail)."""
    from common.journal import read_segment

    from common.protocol import decode

    state, held = None, {}
    for path in sorted((Path(run_dir) / OUTBOX_DIR).glob("*.journal")):
        records, _ = read_segment(path.read_bytes())
        for r in records:
            body = msgpack.unpackb(r.payload, raw=False)
            state = body["state"]
            if body.get("batch") is not None:
                msg = decode("transitions", body["batch"])
                held[int(msg["seq"])] = (len(msg["reward"]), int(msg["human"].sum()))
    if state is None:
        return {}
    unacked = {s: v for s, v in held.items() if s > state["acked"]}
    return {"incarnation": state["incarnation"], "next_seq": state["next_seq"],
            "transitions_produced": state["produced"], "human_produced": state["human"],
            "unacked": len(unacked), "unacked_transitions": sum(n for n, _ in unacked.values()),
            "unacked_human": sum(h for _, h in unacked.values()),
            "unacked_batches": {s: list(v) for s, v in sorted(unacked.items())}}
