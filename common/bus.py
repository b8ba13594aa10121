"""The bus the cores talk over, and its in-process implementation (the serial topology).

Three verbs, the same messages as on Zenoh (`common.protocol` kinds and keys):

- `publish(key, kind, msg)`: a message of protocol kind `kind` on `key`;
- `subscribe(pattern, kind, handler)`: `handler(key, msg)` for each message on a key matching
  `pattern` (Zenoh key-expression wildcards: `*` one chunk, `**` any number of chunks);
- `query(key, kind, msg, reply_kind)` -> the replies (decoded messages) of the queryables declared
  on a matching key with `serve(pattern, kind, reply_kind, handler)`, `handler(key, msg) -> reply`.

`InProcessBus` is deterministic: published messages wait in one FIFO queue and are delivered in
publication order by `deliver()` (to subscribers in subscription order), so a scheduler that calls
it at fixed points of its loop fixes the order of every event. Queries are answered at once (a
query is a call). Every message is encoded and decoded with the protocol on the way (as on the
wire), so a schema drift shows in the serial topology too; `check=False` skips that, and kinds in
`trust` are checked on their first message only (e.g. `weights`: large, and made by one function).
"""
from __future__ import annotations

from collections import deque
from typing import Callable

from common.protocol import ProtocolError, decode, encode


def key_matches(pattern: str, key: str) -> bool:
    """Whether the concrete `key` is matched by `pattern` (`*` = one chunk, `**` = zero or more)."""
    return _match(pattern.split("/"), key.split("/"))


def _match(pat: list[str], key: list[str]) -> bool:
    if not pat:
        return not key
    head = pat[0]
    if head == "**":
        return any(_match(pat[1:], key[i:]) for i in range(len(key) + 1))
    if not key:
        return False
    return (head == "*" or head == key[0]) and _match(pat[1:], key[1:])


class InProcessBus:
    """A deterministic in-process bus (see the module docstring)."""

    def __init__(self, check: bool = True, trust: tuple[str, ...] = ()):
        self.check = check
        self.trust = frozenset(trust)
        self._trusted: set[str] = set()
        self._subs: list[tuple[str, str, Callable]] = []
        self._queryables: list[tuple[str, str, str, Callable]] = []
        self._queue: deque = deque()
        self.published = 0
        self.delivered = 0
        self.rejected = 0

    # ------------------------------------------------------------------ the three verbs

    def publish(self, key: str, kind: str, msg: dict) -> None:
        """Queue `msg` for delivery by `deliver()`; an invalid message raises ProtocolError here."""
        self._queue.append((key, kind, self._wire(kind, msg)))
        self.published += 1

    def subscribe(self, pattern: str, kind: str, handler: Callable[[str, dict], None]) -> None:
        self._subs.append((pattern, kind, handler))

    def serve(self, pattern: str, kind: str, reply_kind: str, handler: Callable[[str, dict], dict | None]) -> None:
        """Declare a queryable: `handler(key, msg)` returns the reply message (or None: no reply)."""
        self._queryables.append((pattern, kind, reply_kind, handler))

    def query(self, key: str, kind: str, msg: dict) -> list[dict]:
        """The replies of every matching queryable, in declaration order (none: an empty list)."""
        request = self._wire(kind, msg)
        replies = []
        for pattern, q_kind, reply_kind, handler in list(self._queryables):
            if q_kind == kind and key_matches(pattern, key):
                reply = handler(key, request)
                if reply is not None:
                    replies.append(self._wire(reply_kind, reply))
        return replies

    # ------------------------------------------------------------------ scheduling

    @property
    def pending(self) -> int:
        return len(self._queue)

    def deliver(self, limit: int | None = None) -> int:
        """Deliver queued messages in order, including those published by the handlers meanwhile,
        until the queue is empty (or `limit` messages); returns how many were delivered."""
        n = 0
        while self._queue and (limit is None or n < limit):
            key, kind, msg = self._queue.popleft()
            for pattern, s_kind, handler in list(self._subs):
                if s_kind == kind and key_matches(pattern, key):
                    handler(key, msg)
            n += 1
        self.delivered += n
        return n

    def _wire(self, kind: str, msg: dict) -> dict:
        if not self.check or kind in self._trusted:
            return msg
        try:
            out = decode(kind, encode(kind, msg))
            if kind in self.trust:
                self._trusted.add(kind)
            return out
        except ProtocolError:
            self.rejected += 1
            raise
