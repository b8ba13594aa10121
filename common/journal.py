"""An append-only journal of records on disk: group commits, a CRC per record, torn-tail recovery, rotation.

What it is for (docs/architecture.md, "Durability"): the learner journals every `transitions` batch
it ingests between two checkpoints, and an actor journals every batch it produces until the learner
acknowledges it, so that a process killed with SIGKILL (or a machine that loses power) comes back
with everything that was durable.

- **Records.** `append(payload) -> position` writes one record: a header (magic, length, CRC-32 of
  the position and the payload), the position (8 bytes, little-endian) and the payload (bytes,
  opaque here). Positions are 1, 2, 3, ... over the journal's whole life, across segments.
- **Group commits.** A record is written to the file at once but is *durable* only after the fsync
  that follows it. `sync_due(now)` says when the oldest unsynced record has waited `sync_ms`
  milliseconds or `sync_records` records wait; the caller then calls `sync()`. `durable` is the
  position of the last fsynced record.
- **Torn tail.** A process killed in the middle of a write leaves a partial or corrupt last record.
  Opening the journal reads every segment; in the last one, the first record whose header, length
  or CRC is wrong ends the journal: the file is truncated there, and the cut is counted
  (`torn_records`, `torn_bytes`) and logged. A bad record in an earlier segment (which was fsynced
  whole before the next one began) raises `JournalError`: that is corruption, not a crash.
- **Rotation.** `rotate()` starts a new segment file (named by its first position); `discard_through(p)`
  deletes the segments whose every record is at or below `p` (e.g. what a checkpoint now covers).
  Files are `<dir>/<first position, 20 digits>.journal`; the directory is fsynced after a file is
  created or deleted.

Not thread-safe: one thread appends and syncs.
"""
from __future__ import annotations

import logging
import os
import struct
import time
import zlib
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

log = logging.getLogger("proctor.journal")

MAGIC = b"PJ01"
#: magic, payload length, CRC-32 of (position bytes + payload)
_HEADER = struct.Struct("<4sII")
_POSITION = struct.Struct("<Q")
SUFFIX = ".journal"
#: a record's payload may not exceed this (a transitions message is bounded by the protocol's 64 MiB)
MAX_PAYLOAD = 64 * 1024 * 1024


class JournalError(RuntimeError):
    """A journal that cannot be read: corruption before its last segment's tail, or positions out of order."""


@dataclass(frozen=True)
class Record:
    """One record read back: its position and payload."""

    position: int
    payload: bytes


def fsync_dir(path: Path) -> None:
    """fsync a directory, so a file created, renamed or deleted in it survives a power loss."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def encode_record(position: int, payload: bytes) -> bytes:
    """The bytes of one record on disk."""
    pos = _POSITION.pack(position)
    crc = zlib.crc32(pos + payload) & 0xFFFFFFFF
    return _HEADER.pack(MAGIC, len(payload), crc) + pos + payload


def _segment_path(directory: Path, first: int) -> Path:
    return directory / f"{first:020d}{SUFFIX}"


def _segment_start(path: Path) -> int:
    return int(path.name[: -len(SUFFIX)])


def read_segment(data: bytes) -> tuple[list[Record], int]:
    """The whole records at the start of `data`, and the offset where the first bad or partial one begins."""
    records, offset = [], 0
    head = _HEADER.size + _POSITION.size
    while offset + head <= len(data):
        magic, length, crc = _HEADER.unpack_from(data, offset)
        if magic != MAGIC or length > MAX_PAYLOAD or offset + head + length > len(data):
            break
        body = data[offset + _HEADER.size: offset + head + length]
        if zlib.crc32(body) & 0xFFFFFFFF != crc:
            break
        records.append(Record(_POSITION.unpack_from(body)[0], bytes(body[_POSITION.size:])))
        offset += head + length
    return records, offset


class Journal:
    """An append-only, group-committed, CRC-checked journal in one directory (see the module docstring)."""

    def __init__(self, directory, sync_ms: float = 20.0, sync_records: int = 64, clock=time.monotonic):
        if not (sync_ms >= 0 and sync_records >= 1):
            raise ValueError(f"sync_ms must be >= 0 and sync_records >= 1, got {sync_ms}, {sync_records}")
        self.dir = Path(directory)
        self.dir.mkdir(parents=True, exist_ok=True)
        self.sync_ms, self.sync_records, self._clock = float(sync_ms), int(sync_records), clock
        self.torn_records = 0
        """bad or partial records cut from the tail when the journal was opened (0 or 1)"""
        self.torn_bytes = 0
        """bytes cut from the tail when the journal was opened"""
        self.syncs = 0
        self._records: list[Record] = []
        self._segments: list[tuple[int, int]] = []  # (first position, last position) of every segment
        self._recover()
        self.last = self._records[-1].position if self._records else self._start_after_empty()
        """position of the newest record written (0: none ever)"""
        self.durable = self.last
        """position of the newest fsynced record (what was on disk at opening counts as fsynced after `sync`)"""
        self._unsynced = 0
        self._oldest_unsynced: float | None = None
        self._file = None
        if self._segments:
            self._file = open(_segment_path(self.dir, self._segments[-1][0]), "ab")
        self._needs_sync = bool(self._records)  # what we read may sit in the page cache only

    # ------------------------------------------------------------------ opening

    def _recover(self) -> None:
        """Read every segment, cut a torn tail off the last one (counted, logged)."""
        paths = sorted(self.dir.glob(f"*{SUFFIX}"), key=_segment_start)
        expected = None
        for i, path in enumerate(paths):
            data = path.read_bytes()
            records, good = read_segment(data)
            if good < len(data):
                if i < len(paths) - 1:
                    raise JournalError(f"{path}: bad record at byte {good} of {len(data)} before the last segment")
                self._cut_tail(path, good, len(data))
            first = _segment_start(path)
            for r in records:
                if r.position != (expected if expected is not None else first):
                    raise JournalError(f"{path}: record at position {r.position}, expected {expected or first}")
                expected = r.position + 1
            if expected is None:
                expected = first
            self._segments.append((first, records[-1].position if records else first - 1))
            self._records.extend(records)

    def _cut_tail(self, path: Path, good: int, size: int) -> None:
        with open(path, "r+b") as f:
            f.truncate(good)
            f.flush()
            os.fsync(f.fileno())
        self.torn_records += 1
        self.torn_bytes += size - good
        log.warning("journal %s: cut a torn tail of %d bytes at byte %d (a write interrupted by a crash)",
                    path, size - good, good)

    def _start_after_empty(self) -> int:
        """Position before the first record when there are only empty segments (or none)."""
        return self._segments[-1][0] - 1 if self._segments else 0

    # ------------------------------------------------------------------ reading

    def records(self, after: int = 0) -> Iterator[Record]:
        """The records read at opening with a position above `after`, in order (not those appended since)."""
        for r in self._records:
            if r.position > after:
                yield r

    def forget_read_records(self) -> None:
        """Drop the records read at opening from memory (after they were replayed)."""
        self._records = []

    # ------------------------------------------------------------------ writing

    def append(self, payload: bytes) -> int:
        """Write one record (not yet durable: see `sync`); returns its position."""
        if len(payload) > MAX_PAYLOAD:
            raise ValueError(f"journal record of {len(payload)} bytes exceeds {MAX_PAYLOAD}")
        if self._file is None:
            self._open_segment(self.last + 1)
        position = self.last + 1
        self._file.write(encode_record(position, payload))
        self.last = position
        first, _ = self._segments[-1]
        self._segments[-1] = (first, position)
        self._unsynced += 1
        if self._oldest_unsynced is None:
            self._oldest_unsynced = self._clock()
        return position

    def sync_due(self, now: float | None = None) -> bool:
        """Whether the group commit is due: the oldest unsynced record waited `sync_ms`, or `sync_records` wait."""
        if self._needs_sync:
            return True
        if not self._unsynced:
            return False
        now = self._clock() if now is None else now
        return self._unsynced >= self.sync_records or (now - self._oldest_unsynced) * 1000.0 >= self.sync_ms

    def flush(self) -> None:
        """Hand what was appended to the OS (it survives the process being killed, not a power loss)."""
        if self._file is not None:
            self._file.flush()

    def sync(self) -> int:
        """Flush and fsync what was appended; returns `durable`, the newest durable position."""
        if self._file is not None and (self._unsynced or self._needs_sync):
            self._file.flush()
            os.fsync(self._file.fileno())
            self.syncs += 1
        self._unsynced, self._oldest_unsynced, self._needs_sync = 0, None, False
        self.durable = self.last
        return self.durable

    def continue_after(self, position: int) -> None:
        """Number the next record `position + 1` (a journal younger than the checkpoint that covers
        `position`, e.g. its directory was removed): a new segment starts there."""
        if position <= self.last:
            return
        self.sync()
        self._close_file()
        self.last = self.durable = position

    def rotate(self) -> None:
        """Sync, then start a new segment for the next record."""
        self.sync()
        self._close_file()
        self._open_segment(self.last + 1)

    def discard_through(self, position: int) -> int:
        """Delete the segments (not the current one) whose records are all at or below `position`; returns how many."""
        keep, gone = [], 0
        for i, (first, last) in enumerate(self._segments):
            if last <= position and i < len(self._segments) - 1:
                _segment_path(self.dir, first).unlink(missing_ok=True)
                gone += 1
            else:
                keep.append((first, last))
        self._segments = keep
        if gone:
            fsync_dir(self.dir)
        return gone

    @property
    def segments(self) -> int:
        return len(self._segments)

    def _open_segment(self, first: int) -> None:
        path = _segment_path(self.dir, first)
        self._file = open(path, "ab")
        self._segments.append((first, first - 1))
        fsync_dir(self.dir)

    def _close_file(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None

    def close(self) -> None:
        """Sync and close."""
        self.sync()
        self._close_file()

    def stats(self) -> dict:
        """Counters for a service's stats."""
        return {"last": self.last, "durable": self.durable, "segments": len(self._segments), "syncs": self.syncs,
                "torn_records": self.torn_records, "torn_bytes": self.torn_bytes}
