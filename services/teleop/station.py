"""The station's core: lease state, command stamping and loss detection, free of transport.

A station drives one actor (docs/architecture.md, "Control of an actor"):

1. `takeover_message()` is the payload of a query on `P/supervisor/takeover`; `on_lease_reply()`
   takes the `lease_reply` (granted: epoch, ttl; refused: reason).
2. Per actor state update, `ready(state)` says whether to command now: only while the lease is
   held and not lost, only once the actor shows it (`mode: human`, this station, the lease's epoch:
   the grant's control and the first command race to the actor, which drops commands of an epoch it
   has not seen), and at most once per actor step (one command = one step, so a state republished
   while the actor waits does not produce a second command). Then `cmd_message(action, state)`
   stamps the action with station, epoch and seq (from 0 per lease).
3. `heartbeat_due(now)` / `heartbeat_message(now)` every ttl/4 renew the lease.
4. `release_message()` ends it.

Loss of control: a control or state showing a higher epoch, or this epoch with another station or
another mode, means the lease is gone (preempted, expired, released elsewhere): `lost` is set with a
reason and the station stops commanding. A state in `hold` under this epoch means the actor's
watchdog fired (our commands were late or missing): `held` is set and commanding stops; only a new
lease (release, then takeover) can resume, since the supervisor renews rather than re-grants a
takeover by the current holder.
"""
from __future__ import annotations

import math
import time

import numpy as np

from common.transport import RejectCounter


class StationCore:
    """Lease and command state of one station driving one actor (see the module docstring)."""

    def __init__(self, station_id: str, actor_id: str, kind: str = "human", wall_clock=time.time):
        if not station_id or "/" in station_id or "*" in station_id:
            raise ValueError(f"station id must be a non-empty key chunk without / or *, got {station_id!r}")
        self.station_id, self.actor_id, self.kind = station_id, actor_id, kind
        self._wall = wall_clock
        self.granted = False
        self.epoch: int | None = None
        self.ttl = 1.0
        self.reason = ""
        """the supervisor's reason of the last reply"""
        self.granted_at: float | None = None
        self.last_heartbeat = -math.inf
        self.seq = 0  # next cmd seq of this lease
        self.lost = False
        self.lost_reason = ""
        self.held = False
        self._commanded_step: tuple | None = None  # (epoch, episode, env_steps) of the last command
        self.cmds_sent = 0
        self.leases = 0
        self.rejects = RejectCounter(f"station.{station_id}")

    @property
    def active(self) -> bool:
        """Holding a lease that is neither lost nor held by the actor's watchdog."""
        return self.granted and not self.lost and not self.held

    # ------------------------------------------------------------------ lease

    def takeover_message(self) -> dict:
        return {"actor": self.actor_id, "station": self.station_id, "kind": self.kind, "sent": self._wall()}

    def on_lease_reply(self, reply: dict, now: float) -> bool:
        """Apply the reply to a takeover; True if granted."""
        if reply["actor"] != self.actor_id or reply["station"] != self.station_id:
            self.rejects.reject("foreign_reply", f"reply for {reply['station']}/{reply['actor']}")
            self.reason = f"reply for {reply['station']} on {reply['actor']}"
            return False
        self.reason = reply["reason"]
        if not reply["granted"]:
            return False
        if self.granted and reply["epoch"] == self.epoch:
            # a renewal of the lease we hold (the supervisor renews a holder's takeover)
            self.ttl = float(reply["ttl"])
            self.last_heartbeat = now
            return True
        self.granted, self.epoch, self.ttl = True, int(reply["epoch"]), float(reply["ttl"])
        self.granted_at, self.last_heartbeat = now, now
        self.seq = 0
        self.lost, self.lost_reason, self.held = False, "", False
        self._commanded_step = None
        self.leases += 1
        return True

    def heartbeat_due(self, now: float) -> bool:
        return self.granted and not self.lost and now - self.last_heartbeat >= self.ttl / 4

    def heartbeat_message(self, now: float) -> dict:
        self.last_heartbeat = now
        return {"actor": self.actor_id, "station": self.station_id, "epoch": self.epoch, "sent": self._wall()}

    def release_message(self) -> dict:
        return {"actor": self.actor_id, "station": self.station_id, "epoch": self.epoch, "sent": self._wall()}

    def on_release_reply(self, reply: dict) -> bool:
        """The lease ends whatever the reply says (refused: it had already ended); True if released."""
        self.granted = False
        self.reason = reply.get("reason", "")
        return bool(reply.get("granted", False))

    def _lose(self, reason: str) -> None:
        if not self.lost:
            self.lost, self.lost_reason = True, reason

    # ------------------------------------------------------------------ incoming

    def on_control(self, msg: dict, now: float) -> None:
        """A control of our actor: detect a lost lease."""
        if msg["actor"] != self.actor_id or not self.granted:
            return
        epoch = int(msg["epoch"])
        if epoch < self.epoch:
            return  # an old republish
        if epoch > self.epoch:
            self._lose(f"control epoch {epoch} ({msg['mode']}, {msg['station']}) replaced ours ({self.epoch})"
                       + (f": {msg['reason']}" if msg.get("reason") else ""))
        elif msg["station"] != self.station_id or msg["mode"] != "human":
            self._lose(f"control of epoch {epoch} says {msg['mode']} / {msg['station']}")

    def ready(self, state: dict) -> bool:
        """Whether to send a command for this actor state (see the module docstring)."""
        if state["actor"] != self.actor_id or not self.granted or self.lost:
            return False
        epoch = int(state["epoch"])
        if epoch < self.epoch:
            return False  # the actor has not seen our grant yet
        if epoch > self.epoch:
            self._lose(f"actor is at epoch {epoch}, our lease is {self.epoch}")
            return False
        if state["mode"] == "hold":
            self.held = True
            return False
        if state["mode"] != "human" or state["station"] != self.station_id:
            self._lose(f"actor state of epoch {epoch} says {state['mode']} / {state['station']}")
            return False
        if self.held:
            return False
        return (epoch, state["episode"], state["env_steps"]) != self._commanded_step

    def cmd_message(self, action, state: dict, last: bool = False) -> dict:
        """The `cmd` for `action` in answer to `state` (call only when `ready(state)`); `last`: the
        operator let go and this is the stop command (the actor holds right after it)."""
        a = np.asarray(action, dtype=np.float32)
        if a.ndim != 1 or a.size == 0 or not np.all(np.isfinite(a)):
            raise ValueError(f"device action must be a finite 1-D vector, got {a!r:.80}")
        msg = {"actor": self.actor_id, "station": self.station_id, "epoch": self.epoch, "seq": self.seq,
               "sent": self._wall(), "action": a, "env_step": int(state["env_steps"]), "last": bool(last)}
        self.seq += 1
        self.cmds_sent += 1
        self._commanded_step = (int(state["epoch"]), state["episode"], state["env_steps"])
        return msg

    def acknowledged(self, state: dict) -> bool:
        """Whether `state` shows the actor past the step of our last command (or it no longer
        matters: no command yet, another epoch, not in human mode)."""
        if self._commanded_step is None or state["actor"] != self.actor_id:
            return self._commanded_step is None
        epoch, episode, env_steps = self._commanded_step
        if int(state["epoch"]) != epoch or state["mode"] != "human":
            return True
        return (state["episode"], state["env_steps"]) != (episode, env_steps)
