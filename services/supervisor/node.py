"""The supervisor's answer to one actor state: the step both topologies take per state.

`answer_state(sup, oracle, state, now)` counts the state for the budget (`Supervisor.on_state`),
ends expired leases, lets the oracle decide on that very state (take over, command, release) and
returns everything to publish, in publication order: controls first (an actor hears of a lease
before the command under it), then commands, then intervention events. `proctor train` calls it
for every state over the in-process bus; `proctor supervisor --sync` for every state it receives,
followed by a `sync` message naming the state answered. Transport-free.
"""
from __future__ import annotations

from dataclasses import dataclass, field


@dataclass
class Answer:
    """What the supervisor publishes in answer to one state."""

    controls: list = field(default_factory=list)
    cmds: list = field(default_factory=list)
    events: list = field(default_factory=list)

    def sync_message(self, state: dict, epoch: int, wall: float) -> dict:
        """The `sync` message of the supervisor for this answer."""
        return sync_message(state, epoch, self.cmds, wall)


def sync_message(state: dict, epoch: int, cmds: list, wall: float) -> dict:
    """The supervisor's `sync` answering `state`: the actor's epoch after it, and the seq of the
    newest of `cmds` for that actor (-1 if none). Lock-step answers and help answers alike."""
    mine = [c for c in cmds if c["actor"] == state["actor"]]
    return {"actor": state["actor"], "role": "supervisor", "seq": int(state["seq"]), "epoch": int(epoch),
            "cmd_seq": int(mine[-1]["seq"]) if mine else -1, "weights_version": -1, "sent": wall}


def answer_state(sup, oracle, state: dict, now: float) -> Answer:
    """Count, expire, and let the oracle act on `state`; see the module docstring."""
    out = Answer()
    out.controls += sup.on_state(state, now)
    out.controls += sup.expire(now)
    if oracle is not None and state["actor"] in sup.actors:
        decided = oracle.step(state, sup, now)
        out.controls += decided.controls
        out.cmds += decided.cmds
    out.events += sup.pop_events()
    return out
