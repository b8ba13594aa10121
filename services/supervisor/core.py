"""The supervisor's lease table, free of transport (docs/architecture.md, "Control of an actor").

At most one lease per actor: `{actor, station, kind (human|oracle), epoch, expires}`. The actor's
`epoch` is incremented on every change of control (grant, preemption, release, expiry, budget end),
and every change yields a `control` message for the actor. Humans preempt the oracle; a human
request for an actor held by another human is refused; a repeat request by the holder renews.
Heartbeats renew only the current holder's current epoch. The intervention budget
(`InterventionSchedule` over the total env steps of all actors) limits only the oracle: human
stations are never refused for budget reasons, but their steps are counted like the oracle's.

Intervention events (docs/protocol.md): `start` (grant), `released` (by the holder), `preempted`
(a human took over from the oracle), `expired` (TTL), `end` (the oracle's lease ended because the
budget is spent); `steps` = intervention steps counted under the lease.

Every method takes `now` (monotonic seconds) so tests drive it deterministically; `sent` stamps
come from `wall()` (wall clock by default, comparable across processes). Not thread-safe: the
shell serialises calls with one lock.
"""
from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

from common.interventions import InterventionSchedule
from common.protocol import LEASE_KINDS
from common.transport import RejectCounter

#: Station id of the safety oracle (reserved: network requests may not use it).
ORACLE = "oracle"
#: The `station` of a control message when no station holds the actor (docs/protocol.md).
NO_STATION = "-"
#: Station ids a network request may not claim.
RESERVED_STATIONS = (ORACLE, NO_STATION)


@dataclass
class SupervisorConfig:
    """The supervisor of one deployment. Environment: PROCTOR_ROUTER, PROCTOR_PREFIX (transport)."""

    ttl: float = 1.0
    """lease duration in seconds; stations renew with heartbeats every ttl/4"""
    actors: tuple[str, ...] | None = None
    """expected actor ids (optional): known from the start; when set, other actors are refused"""
    budget: int = 500
    """intervention steps the oracle may spend (humans are never refused; their steps count too)"""
    total_steps: int = 10_000
    """env steps of the whole run (all actors), the horizon of the intervention schedule"""
    window: float = 0.5
    """fraction of total_steps within which the budget is spent (the schedule's window)"""
    stations: tuple[str, ...] | None = None
    """allow-list of station ids (optional); when set, unknown stations are refused"""
    run_dir: str | None = None
    """where interventions.jsonl and config.json go (optional)"""
    republish: float = 0.5
    """seconds between republishes of every actor's control and of the lease table"""

    def __post_init__(self):
        if not self.ttl > 0:
            raise ValueError(f"ttl must be positive, got {self.ttl}")
        if self.actors is not None:
            self.actors = tuple(self.actors)
        if self.stations is not None:
            self.stations = tuple(self.stations)
            bad = set(self.stations) & set(RESERVED_STATIONS)
            if bad:
                raise ValueError(f"station ids {sorted(bad)} are reserved")

    def schedule(self) -> InterventionSchedule:
        return InterventionSchedule(budget=self.budget, total_steps=self.total_steps, window=self.window)


@dataclass
class Lease:
    actor: str
    station: str
    kind: str
    epoch: int
    granted: float
    expires: float
    steps: int = 0
    """intervention steps taken under this lease (from the actor's state messages)"""


@dataclass
class ActorRecord:
    actor: str
    epoch: int = 0
    lease: Lease | None = None
    mode: str = "agent"
    reason: str = "start"
    env_steps: int = 0
    """cumulative env steps of this actor as seen by the supervisor (survives actor restarts)"""
    last_env_steps: int | None = None
    last_human_steps: int | None = None
    last_state: dict | None = field(default=None, repr=False)
    last_state_time: float | None = None


class Supervisor:
    """Lease table, control messages, intervention events and budget. See the module docstring."""

    def __init__(self, config: SupervisorConfig | None = None, wall=time.time):
        self.config = config or SupervisorConfig()
        self.schedule = self.config.schedule()
        self.wall = wall
        self.actors: dict[str, ActorRecord] = {}
        self.rejects = RejectCounter("supervisor")
        self.used = 0
        """intervention steps spent (humans and oracle)"""
        self.used_by_kind = {k: 0 for k in LEASE_KINDS}
        self.stale_heartbeats = 0
        self.events: list[dict] = []
        """intervention events not yet taken by `pop_events()` (the shell publishes them)"""
        self._log = None
        if self.config.run_dir:
            Path(self.config.run_dir).mkdir(parents=True, exist_ok=True)
            self._log = open(os.path.join(self.config.run_dir, "interventions.jsonl"), "a", buffering=1)
        for a in self.config.actors or ():
            self.actors[a] = ActorRecord(a)

    def close(self) -> None:
        if self._log is not None:
            self._log.close()
            self._log = None

    # ------------------------------------------------------------------ requests

    def takeover(self, req: dict, now: float) -> tuple[dict, list[dict]]:
        """A station (or the oracle) asks for control of `req["actor"]`: (lease_reply, controls)."""
        actor, station, kind = req["actor"], req["station"], req["kind"]
        controls = self.expire(now)

        def refuse(reason: str, counter: str):
            self.rejects.reject(counter, f"takeover {actor} by {station}: {reason}")
            epoch = self.actors[actor].epoch if actor in self.actors else 0
            return self._reply(False, actor, station, epoch, 0.0, reason), controls

        if kind not in LEASE_KINDS:
            return refuse(f"kind must be one of {LEASE_KINDS}", "bad_kind")
        if (station == ORACLE) != (kind == "oracle"):
            return refuse(f"kind oracle is reserved for station {ORACLE}", "reserved_station")
        if station == NO_STATION:
            return refuse(f"station id {NO_STATION!r} is reserved", "reserved_station")
        if self.config.stations is not None and kind == "human" and station not in self.config.stations:
            return refuse(f"unknown station {station}", "unknown_station")
        rec = self._record(actor)
        if rec is None:
            return refuse(f"unknown actor {actor}", "unknown_actor")
        ttl = self.config.ttl
        lease = rec.lease
        if lease is not None and lease.station == station:
            lease.expires = now + ttl
            return self._reply(True, actor, station, rec.epoch, ttl, "renewed"), controls
        if kind == "oracle" and not self.oracle_allowed():
            return refuse("intervention budget spent", "budget")
        if lease is not None:
            if lease.kind == "human":
                return refuse(f"held by {lease.station}", "held")
            if kind == "oracle":  # pragma: no cover - one oracle station; kept for clarity
                return refuse(f"held by {lease.station}", "held")
            # a human preempts the oracle
            controls += self._end(rec, "preempted", now, f"preempted by {station}")
        rec.epoch += 1
        rec.lease = Lease(actor, station, kind, rec.epoch, granted=now, expires=now + ttl)
        rec.mode, rec.reason = "human", f"granted to {station}"
        self._event(rec.lease, "start")
        controls.append(self._control(rec))
        reason = "granted" if lease is None else f"granted, preempted {lease.station}"
        return self._reply(True, actor, station, rec.epoch, ttl, reason), controls

    def heartbeat(self, msg: dict, now: float) -> bool:
        """Renew the lease if `msg` comes from its holder with its epoch and it has not expired."""
        rec = self.actors.get(msg["actor"])
        lease = rec.lease if rec else None
        if lease is None or lease.station != msg["station"] or lease.epoch != msg["epoch"] or now > lease.expires:
            self.stale_heartbeats += 1
            self.rejects.reject("stale_heartbeat", f"{msg['station']} for {msg['actor']} epoch {msg['epoch']}")
            return False
        lease.expires = now + self.config.ttl
        return True

    def release(self, req: dict, now: float) -> tuple[dict, list[dict]]:
        """The holder gives the actor back (epoch must be the lease's): (lease_reply, controls).

        The reply's epoch is the released lease's; the actor's new epoch is in the control message.
        """
        actor, station = req["actor"], req["station"]
        controls = self.expire(now)
        rec = self.actors.get(actor)
        lease = rec.lease if rec else None
        epoch = rec.epoch if rec else 0
        if lease is None or lease.station != station:
            reason = "not held" if lease is None else f"held by {lease.station}"
            self.rejects.reject("release_not_holder", f"{station} for {actor}: {reason}")
            return self._reply(False, actor, station, epoch, 0.0, reason), controls
        if lease.epoch != req["epoch"]:
            self.rejects.reject("release_stale_epoch", f"{station} for {actor}: epoch {req['epoch']} != {lease.epoch}")
            return self._reply(False, actor, station, epoch, 0.0, f"stale epoch {req['epoch']}"), controls
        controls += self._end(rec, "released", now, f"released by {station}")
        return self._reply(True, actor, station, lease.epoch, 0.0, "released"), controls

    # ------------------------------------------------------------------ time and state

    def expire(self, now: float) -> list[dict]:
        """End leases past their TTL (event `expired`) and oracle leases once the whole budget is
        spent (event `end`); each goes back to agent mode with a new epoch.

        The allowance curve paces only the *start* of oracle segments (`oracle_allowed`): a segment
        under way may run past it (by at most one segment; the next one waits until the curve has
        caught up), so the oracle does not flap between grant and end on every step at the curve.
        """
        controls = []
        spent = self.budget_spent()
        for rec in self.actors.values():
            lease = rec.lease
            if lease is None:
                continue
            if now > lease.expires:
                controls += self._end(rec, "expired", now, f"lease of {lease.station} expired")
            elif lease.kind == "oracle" and spent:
                controls += self._end(rec, "end", now, "intervention budget spent")
        return controls

    def on_state(self, msg: dict, now: float) -> list[dict]:
        """Track an actor's env steps and count intervention steps of the current lease.

        Steps count when the state is in human mode with the lease's station and epoch: the increase
        of the actor's `info["human_steps"]` counter since its previous state when the actor reports
        one (exact), else of `env_steps` (may count one agent step at the start of a lease). A
        state with an epoch above the supervisor's (e.g. after a supervisor restart) is a control
        the supervisor does not know: the actor is put back to agent mode with a higher epoch
        (returned control message).
        """
        actor = msg["actor"]
        rec = self._record(actor)
        if rec is None:
            self.rejects.reject("unknown_actor", f"state from {actor}")
            return []
        steps = int(msg["env_steps"])
        human = msg["info"].get("human_steps")
        human = human if isinstance(human, int) and not isinstance(human, bool) and human >= 0 else None
        if rec.last_env_steps is None:  # first state: the steps so far count for the run, not a lease
            rec.env_steps += steps
            delta = 0
        elif steps < rec.last_env_steps:  # the actor restarted and counts from 0 again
            rec.env_steps += steps
            delta = steps
        else:
            rec.env_steps += steps - rec.last_env_steps
            if human is not None and rec.last_human_steps is not None:
                delta = max(0, human - rec.last_human_steps)
            else:
                delta = steps - rec.last_env_steps
        rec.last_env_steps, rec.last_human_steps = steps, human
        rec.last_state, rec.last_state_time = msg, now
        lease = rec.lease
        if (lease is not None and msg["mode"] == "human" and msg["epoch"] == lease.epoch
                and msg["station"] == lease.station and delta > 0):
            lease.steps += delta
            self.used += delta
            self.used_by_kind[lease.kind] += delta
        if msg["epoch"] > rec.epoch:
            if rec.lease is not None:  # cannot happen with one supervisor; be safe
                return self._end(rec, "expired", now, f"actor reports unknown epoch {msg['epoch']}")
            rec.epoch = msg["epoch"] + 1
            rec.mode, rec.reason = "agent", f"actor reported unknown epoch {msg['epoch']}"
            return [self._control(rec)]
        return []

    # ------------------------------------------------------------------ views

    @property
    def total_env_steps(self) -> int:
        return sum(r.env_steps for r in self.actors.values())

    def allowance(self) -> float:
        return self.schedule.allowance(self.total_env_steps)

    def oracle_allowed(self) -> bool:
        """The oracle may start a segment: steps spent < min(budget, allowance(total env steps))."""
        return self.used < min(self.schedule.budget, self.allowance())

    def budget_spent(self) -> bool:
        """The whole budget is spent: the oracle's lease ends, whatever the allowance curve says."""
        return self.used >= self.schedule.budget

    def lease(self, actor: str) -> Lease | None:
        rec = self.actors.get(actor)
        return rec.lease if rec else None

    def epoch(self, actor: str) -> int:
        rec = self.actors.get(actor)
        return rec.epoch if rec else 0

    def control_messages(self, now: float) -> list[dict]:
        """The current control of every known actor (the periodic republish)."""
        return [self._control(rec) for rec in self.actors.values()]

    def budget(self) -> dict:
        return {"used": self.used, "budget": self.schedule.budget, "allowance": self.allowance(),
                "total_env_steps": self.total_env_steps, "human_steps": self.used_by_kind["human"],
                "oracle_steps": self.used_by_kind["oracle"], "oracle_allowed": self.oracle_allowed()}

    def leases_message(self, now: float) -> dict:
        """The `leases` message: every known actor's control and lease, and the budget."""
        rows = []
        for rec in self.actors.values():
            lease = rec.lease
            rows.append({
                "actor": rec.actor, "mode": rec.mode, "epoch": rec.epoch, "env_steps": rec.env_steps,
                "station": lease.station if lease else NO_STATION, "kind": lease.kind if lease else NO_STATION,
                "expires_in": max(0.0, lease.expires - now) if lease else 0.0,
                "steps": lease.steps if lease else 0,
            })
        return {"sent": self.wall(), "leases": rows, "budget": self.budget()}

    def pop_events(self) -> list[dict]:
        events, self.events = self.events, []
        return events

    def stats(self) -> dict:
        return {"rejects": self.rejects.snapshot(), "stale_heartbeats": self.stale_heartbeats,
                "budget": self.budget(), "actors": sorted(self.actors)}

    # ------------------------------------------------------------------ internals

    def _record(self, actor: str) -> ActorRecord | None:
        rec = self.actors.get(actor)
        if rec is None:
            if self.config.actors is not None:
                return None
            rec = self.actors[actor] = ActorRecord(actor)
        return rec

    def _end(self, rec: ActorRecord, event: str, now: float, reason: str) -> list[dict]:
        lease = rec.lease
        self._event(lease, event)
        rec.lease = None
        rec.epoch += 1
        rec.mode, rec.reason = "agent", reason
        return [self._control(rec)]

    def _control(self, rec: ActorRecord) -> dict:
        station = rec.lease.station if rec.lease else NO_STATION
        return {"actor": rec.actor, "mode": rec.mode, "station": station, "epoch": rec.epoch,
                "sent": self.wall(), "reason": rec.reason}

    def _event(self, lease: Lease, event: str) -> None:
        msg = {"actor": lease.actor, "station": lease.station, "kind": lease.kind, "event": event,
               "epoch": lease.epoch, "sent": self.wall(), "steps": lease.steps}
        self.events.append(msg)
        if self._log is not None:
            self._log.write(json.dumps(msg) + "\n")

    @staticmethod
    def _reply(granted: bool, actor: str, station: str, epoch: int, ttl: float, reason: str) -> dict:
        return {"granted": granted, "actor": actor, "station": station, "epoch": epoch, "ttl": ttl,
                "reason": reason}
