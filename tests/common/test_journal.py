"""The append-only journal on real files: positions, group commits, torn-tail recovery, rotation."""
import os

import pytest

from common.journal import SUFFIX, Journal, JournalError


class Clock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


def payloads(j):
    return [(r.position, r.payload) for r in j.records()]


def test_records_come_back_in_order_with_their_positions(tmp_path):
    j = Journal(tmp_path)
    assert [j.append(f"r{i}".encode()) for i in range(5)] == [1, 2, 3, 4, 5]
    j.close()
    again = Journal(tmp_path)
    assert payloads(again) == [(i + 1, f"r{i}".encode()) for i in range(5)]
    assert [r.position for r in again.records(after=3)] == [4, 5]
    assert again.append(b"next") == 6 and again.torn_records == 0


def test_group_commit_is_due_after_sync_ms_or_sync_records(tmp_path):
    clock = Clock()
    j = Journal(tmp_path, sync_ms=20, sync_records=3, clock=clock)
    assert not j.sync_due()
    j.append(b"a")
    assert not j.sync_due() and j.durable == 0
    clock.t = 0.019
    assert not j.sync_due()
    clock.t = 0.021
    assert j.sync_due()
    assert j.sync() == 1 and j.durable == 1 and j.syncs == 1
    for p in (b"b", b"c"):
        j.append(p)
    assert not j.sync_due()
    j.append(b"d")
    assert j.sync_due()  # three records wait
    assert j.sync() == 4 and not j.sync_due()


@pytest.mark.parametrize("cut", [1, 5, 13, 20])
def test_a_torn_last_record_is_cut_counted_and_writing_goes_on(tmp_path, cut):
    j = Journal(tmp_path)
    for i in range(3):
        j.append(bytes([i]) * 10)
    j.close()
    (path,) = tmp_path.glob(f"*{SUFFIX}")
    size = path.stat().st_size
    with open(path, "r+b") as f:  # a write interrupted by SIGKILL: the last record only partly on disk
        f.truncate(size - cut)
    again = Journal(tmp_path)
    assert payloads(again) == [(1, bytes([0]) * 10), (2, bytes([1]) * 10)]
    assert again.torn_records == 1 and again.torn_bytes == 30 - cut  # a record: 12 + 8 + 10 bytes
    assert again.append(b"after") == 3
    again.close()
    assert [r.payload for r in Journal(tmp_path).records()] == [bytes([0]) * 10, bytes([1]) * 10, b"after"]


def test_a_flipped_byte_in_the_last_record_fails_its_crc(tmp_path):
    j = Journal(tmp_path)
    j.append(b"good")
    j.append(b"will be corrupted")
    j.close()
    (path,) = tmp_path.glob(f"*{SUFFIX}")
    data = bytearray(path.read_bytes())
    data[-3] ^= 0xFF
    path.write_bytes(bytes(data))
    again = Journal(tmp_path)
    assert payloads(again) == [(1, b"good")] and again.torn_records == 1
    assert again.stats()["torn_bytes"] == 8 + 4 + 8 + len(b"will be corrupted")


def test_corruption_before_the_last_segment_is_an_error_not_a_silent_cut(tmp_path):
    j = Journal(tmp_path)
    j.append(b"one")
    j.rotate()
    j.append(b"two")
    j.close()
    first = sorted(tmp_path.glob(f"*{SUFFIX}"))[0]
    data = bytearray(first.read_bytes())
    data[-1] ^= 0xFF
    first.write_bytes(bytes(data))
    with pytest.raises(JournalError, match="before the last segment"):
        Journal(tmp_path)


def test_rotation_and_discard_keep_positions_and_delete_covered_segments(tmp_path):
    j = Journal(tmp_path)
    for i in range(4):
        j.append(b"a%d" % i)
    j.rotate()  # e.g. a checkpoint now covers positions 1..4
    assert j.discard_through(4) == 1 and j.segments == 1
    assert j.append(b"b") == 5
    j.rotate()
    j.append(b"c")
    assert j.discard_through(5) == 1  # the segment of 5 goes, the current one stays
    j.close()
    again = Journal(tmp_path)
    assert payloads(again) == [(6, b"c")]
    assert again.append(b"d") == 7
    assert len(os.listdir(tmp_path)) == 1


def test_an_empty_new_segment_keeps_the_numbering(tmp_path):
    j = Journal(tmp_path)
    j.append(b"x")
    j.append(b"y")
    j.rotate()
    j.discard_through(2)
    j.close()
    again = Journal(tmp_path)
    assert list(again.records()) == [] and again.last == 2
    assert again.append(b"z") == 3
