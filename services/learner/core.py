"""The learner service's core, free of transport (docs/architecture.md, "Data and weights").

`LearnerService` wraps a `common.learner.Learner` with what a distributed learner needs on top:

- **Streams.** Actors send `transitions` batches numbered per actor (`seq` from 0). The core keeps
  one record per actor id: a `seq` that jumps counts the skipped batches as *gaps* (lost in
  transit, or sent while this learner was down); a `seq` at or below the last one is a *duplicate*
  and is dropped; `seq` 0 from a known actor is a *restart* (a new incarnation: its sequence starts
  again), unless its `sent` stamp equals the current incarnation's first batch (then it is the
  duplicate of that batch). A new actor whose first batch has `seq` > 0 joined before this learner
  did; that is recorded (`first_seq`), not counted as a gap.
- **Validation.** Every batch goes through `Learner.ingest`, which stores all of it or nothing; a
  `ValueError` is a counted rejection (`invalid_batch`, or `human_for_sac` when a plain-SAC learner
  receives human-flagged steps). A rejected batch still advances its actor's `seq` (it arrived:
  rejects and gaps stay separate counts). Rejections by the shell (`protocol`, `actor_mismatch`)
  go through `reject()` into the same counter.
- **Update-to-data ratio.** `updates_due()` is how many gradient steps the learner owes:
  floor(utd · (ingested − learning_starts + 1)) − updates done, once the replay is ready; with
  utd = 1 that is one update per env step from learning_starts on, as in `proctor train`. The
  formula only uses counters in the checkpoint, so a resumed learner owes exactly what it owed.
  With `max_update_debt` set, a debt beyond it is forgiven (counted as `skipped_updates`) so a
  learner slower than its actors stays close to the newest data instead of falling behind.
- **Weights, stats, checkpoints.** `weights_message()` is the `weights` message (version = policy
  version = gradient steps; `env_steps` = `trained_env_steps`, the env steps whose owed updates are
  done, which is what `proctor train` would be at with as many updates); `stats_message(now)` the `learner_stats` message; `checkpoint(path)`
  / `restore(path)` save and load the learner with the stream table and every counter, atomically.
- **End.** `done` once the ingested env steps reach `steps`; `finished` once, in addition, no update
  is owed. Batches arriving after `done` are dropped (`after_done`).

Every method that needs the time takes `now` (monotonic seconds); `sent` stamps use the wall clock.
Not thread-safe: the shell calls it from one thread (rejections via `reject()` are thread-safe).
"""
from __future__ import annotations

import dataclasses
import math
import os
import secrets
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from common.protocol import now as wall_clock
from common.transport import RejectCounter

CHECKPOINT_FORMAT = 1
CHECKPOINT_NAME = "learner.pt"
_BATCH_FIELDS = ("obs", "action", "reward", "next_obs", "terminated", "truncated", "human", "policy_version")


@dataclass
class LearnerServiceConfig:
    """The learner service of one deployment. Transport: PROCTOR_ROUTER, PROCTOR_PREFIX."""

    task: str = "active_track"
    """active_track or gauze_retrieve (gives the observation and action sizes)"""
    method: str = "gail_sac"
    """sac, hi_sac, ia_sac or gail_sac"""
    seed: int = 0
    """seeds network init and replay sampling"""
    steps: int | None = None
    """total env steps (all actors) after which the learner finishes; default the task's (10,000 / 40,000)"""
    utd: float = 1.0
    """update-to-data ratio: gradient updates per ingested transition (from learning_starts on)"""
    weights_every: int = 1
    """broadcast weights every this many updates (and once when training starts); 1: actors always
    act with the newest network, as in Algorithm 1 of the paper and in `proctor train`"""
    checkpoint_every: float = 60.0
    """seconds between checkpoints (one is also written at exit)"""
    learning_starts: int | None = None
    """no updates (and no weights) before the replay holds this many transitions; default the task's"""
    flow_slack: int = 256
    """env steps all actors together may run ahead of what the learner has trained on (flow control)"""
    max_update_debt: int | None = None
    """forgive owed updates beyond this many (None: never, every owed update is done)"""
    stats_every: float = 1.0
    """seconds between learner_stats messages"""
    run_dir: str | None = None
    """where learner.pt and learner_config.json go; default runs/up-{task}-{method}-s{seed}/learner"""
    id: str = "0"
    """this learner's id in its liveliness token P/alive/learner/{id}"""
    learner: dict = field(default_factory=dict)
    """overrides of LearnerConfig fields (batch_size, hidden, lr, omega, buffer_capacity, ...)"""

    def resolved(self) -> "LearnerServiceConfig":
        """A copy with the task defaults filled in; raises ValueError on a bad value."""
        from common.tasks import task_spec

        spec = task_spec(self.task)
        cfg = dataclasses.replace(self, task=spec.name, learner=dict(self.learner))
        if cfg.steps is None:
            cfg.steps = spec.steps
        if cfg.learning_starts is None:
            cfg.learning_starts = spec.learning_starts
        if cfg.run_dir is None:
            cfg.run_dir = str(Path("runs") / f"up-{cfg.task}-{cfg.method}-s{cfg.seed}" / "learner")
        if "hidden" in cfg.learner:
            cfg.learner["hidden"] = tuple(int(h) for h in cfg.learner["hidden"])
        problems = []
        if cfg.steps < 1:
            problems.append(f"steps must be >= 1, got {cfg.steps}")
        if not (cfg.utd >= 0 and math.isfinite(cfg.utd)):
            problems.append(f"utd must be a finite number >= 0, got {cfg.utd}")
        if cfg.weights_every < 1:
            problems.append(f"weights_every must be >= 1, got {cfg.weights_every}")
        if not cfg.checkpoint_every > 0 or not cfg.stats_every > 0:
            problems.append("checkpoint_every and stats_every must be positive")
        if cfg.max_update_debt is not None and cfg.max_update_debt < 0:
            problems.append(f"max_update_debt must be >= 0, got {cfg.max_update_debt}")
        clash = {"method", "seed", "learning_starts"} & set(cfg.learner)
        if clash:
            problems.append(f"set {sorted(clash)} with their own options, not as learner overrides")
        if problems:
            raise ValueError("invalid LearnerServiceConfig: " + "; ".join(problems))
        return cfg

    def learner_config(self):
        from common.learner import LearnerConfig

        return LearnerConfig(**{"method": self.method, "seed": self.seed, "learning_starts": self.learning_starts,
                                **self.learner})


def task_dims(task: str) -> tuple[int, int]:
    """Observation and action sizes of a task (builds the environment once)."""
    from common.envs import make

    env = make(task)
    try:
        return int(env.observation_space.shape[0]), int(env.action_space.shape[0])
    finally:
        env.close()


@dataclass
class ActorStream:
    """What the learner knows about one actor's stream of batches."""

    index: int
    """small integer stored as the replay's actor_id"""
    last_seq: int = -1
    first_seq: int = -1
    """seq of the first batch seen from this actor (> 0: it started before this learner)"""
    start_sent: float | None = None
    """`sent` of seq 0 of the current incarnation (tells a restart from a duplicate of seq 0)"""
    batches: int = 0
    transitions: int = 0
    human: int = 0
    gaps: int = 0
    duplicates: int = 0
    restarts: int = 0
    rejected: int = 0
    policy_version: int = -1
    """policy version of the newest transition ingested from this actor"""


class LearnerService:
    """Sequence tracking, validation, UTD pacing, weights, stats and checkpoints around a Learner."""

    def __init__(self, config: LearnerServiceConfig, obs_dim: int | None = None, act_dim: int | None = None):
        from common.learner import Learner

        self.config = cfg = config.resolved()
        if obs_dim is None or act_dim is None:
            obs_dim, act_dim = task_dims(cfg.task)
        self.learner = Learner(obs_dim, act_dim, cfg.learner_config())
        self.rejects = RejectCounter("learner")
        self.actors: dict[str, ActorStream] = {}
        self.gaps = 0
        self.duplicates = 0
        self.restarts = 0
        self.after_done = 0
        self.skipped_updates = 0
        self.lag_sum = 0
        self.lag_count = 0
        self.weights_sent = 0
        self.last_weights_version = -1
        self.last_human_env_step = 0
        """the ingested-transition count (the run's env step) at the newest human transition"""
        # this learner's incarnation: kept across checkpoint restores, new for a fresh learner, so
        # actors accept a fresh learner's (lower) weight versions instead of ignoring them for good
        self.run_id = secrets.token_hex(8)
        self._rate_mark: tuple[float, int] | None = None
        self._rate = 0.0

    # ------------------------------------------------------------------ data in

    def reject(self, reason: str, detail: str = "") -> None:
        """Count a rejection decided outside the core (bad encoding, spoofed actor id); thread-safe."""
        self.rejects.reject(reason, detail)

    def on_transitions(self, msg: dict) -> int:
        """Take one decoded `transitions` message; returns the number of transitions ingested."""
        if self.done:
            self.after_done += 1
            return 0
        actor, seq = str(msg["actor"]), int(msg["seq"])
        s = self.actors.get(actor)
        if s is None:
            s = self.actors[actor] = ActorStream(index=len(self.actors), first_seq=seq)
        elif seq == 0 and s.last_seq >= 0 and msg.get("sent") != s.start_sent:
            s.restarts += 1
            self.restarts += 1
            s.last_seq = -1
        elif seq <= s.last_seq:
            s.duplicates += 1
            self.duplicates += 1
            return 0
        if s.last_seq >= 0 and seq > s.last_seq + 1:
            s.gaps += seq - s.last_seq - 1
            self.gaps += seq - s.last_seq - 1
        s.last_seq = seq
        if seq == 0:
            s.start_sent = msg.get("sent")

        try:
            batch = {k: msg[k] for k in _BATCH_FIELDS}
        except KeyError as exc:
            s.rejected += 1
            self.rejects.reject("invalid_batch", f"{actor} seq {seq}: missing {exc}")
            return 0
        n = len(batch["reward"])
        batch["actor_id"] = np.full(n, s.index, np.int64)
        batch["seq"] = np.full(n, seq, np.int64)
        version = self.learner.policy_version
        try:
            n = self.learner.ingest(batch)
        except ValueError as exc:
            s.rejected += 1
            human = np.asarray(batch["human"])
            reason = "human_for_sac" if self.learner.method == "sac" and human.dtype.kind == "b" and human.any() \
                else "invalid_batch"
            self.rejects.reject(reason, f"{actor} seq {seq}: {exc}")
            return 0
        versions = np.asarray(batch["policy_version"], np.int64)
        n_human = int(np.count_nonzero(batch["human"]))
        if n_human:
            self.last_human_env_step = self.learner.ingested - n + int(np.flatnonzero(batch["human"])[-1]) + 1
        s.batches += 1
        s.transitions += n
        s.human += n_human
        s.policy_version = int(versions.max())
        acted = versions[versions >= 0]  # -1: random action before the actor had any weights
        self.lag_sum += int(version * len(acted) - acted.sum())
        self.lag_count += len(acted)
        self._forgive()
        return n

    def _forgive(self) -> None:
        limit = self.config.max_update_debt
        if limit is not None:
            owed = self.updates_due()
            if owed > limit:
                self.skipped_updates += owed - limit

    # ------------------------------------------------------------------ training

    @property
    def env_steps(self) -> int:
        """Transitions ingested so far (all actors, human and agent), restored with the checkpoint."""
        return self.learner.ingested

    @property
    def done(self) -> bool:
        return self.env_steps >= self.config.steps

    @property
    def finished(self) -> bool:
        """Done and no update owed: time for the final broadcast and checkpoint."""
        return self.done and self.updates_due() == 0

    def updates_due(self) -> int:
        """Gradient updates owed at the UTD ratio (0 before the replay holds learning_starts)."""
        if not self.learner.ready or self.config.utd <= 0:
            return 0
        eligible = self.learner.ingested - max(1, self.learner.config.learning_starts) + 1
        target = math.floor(self.config.utd * eligible + 1e-9)
        return max(0, target - self.learner.updates - self.skipped_updates)

    @property
    def trained_env_steps(self) -> int:
        """Env steps the network has been trained on at the UTD ratio: ingested steps whose updates are done.

        With utd 1 that is learning_starts − 1 + updates (capped at the ingested steps), the env step
        at which `proctor train` has the same number of updates, so evaluation curves over it line up
        with single-process ones even when the learner lags behind fast actors. It is the `env_steps`
        of the weights message; when no update is owed it equals the ingested steps.
        """
        ingested = self.learner.ingested
        if self.updates_due() == 0:  # caught up (or not training yet, or utd 0)
            return ingested
        paid = math.floor((self.learner.updates + self.skipped_updates) / self.config.utd + 1e-9)
        return min(ingested, max(1, self.learner.config.learning_starts) - 1 + paid)

    def flow_message(self, now: float | None = None) -> dict:
        """Flow control for actors: how far ahead of the trained steps they may run (`flow_slack`)."""
        trained = self.trained_env_steps
        allowed = min(self.config.steps, trained + self.config.flow_slack)
        return {"sent": wall_clock(), "learner": self.config.id, "allowed_env_steps": int(allowed),
                "ingested_env_steps": int(self.env_steps), "trained_env_steps": int(trained), "done": bool(self.done)}

    def step(self, n: int, now: float | None = None) -> int:
        """Take up to n gradient updates (none before the replay is ready); returns how many."""
        before = self.learner.updates
        if n > 0:
            self.learner.update(int(n))
        done = self.learner.updates - before
        self._mark_rate(time.monotonic() if now is None else now)
        return done

    def train(self, now: float | None = None, max_updates: int | None = None) -> bool:
        """Do owed updates up to the next weights boundary (every `weights_every` updates) and at
        most `max_updates`; True when a weights broadcast is due: a boundary was reached, or the
        replay has just become ready and no weights were sent yet (actors then leave random actions).

        Both topologies call this after ingesting, so weights go out at the same updates in each.
        """
        owed = self.updates_due()
        if owed:
            every = self.config.weights_every
            n = min(owed, every - self.learner.updates % every)
            if max_updates is not None:
                n = min(n, max_updates)
            if self.step(n, now) and self.learner.updates % every == 0:
                return True
        return self.learner.ready and self.last_weights_version < 0

    def learn(self, msg: dict, now: float | None = None) -> list[dict]:
        """Ingest one `transitions` message and do every update it makes owed; returns the `weights`
        messages due on the way, in order. The step of both topologies' learner (serial, and
        `--sync`): after it the learner is exactly where `proctor train` would be."""
        self.on_transitions(msg)
        out = []
        while True:
            if self.train(now):
                out.append(self.weights_message())
            if self.updates_due() == 0:
                return out

    def summary_fields(self) -> dict:
        """What the learner contributes to a run's summary.json: counts and digests."""
        from common.learner import weights_sha256

        m = self.learner.metrics()
        return {"env_steps": self.env_steps, "human_transitions": int(m["replay/human"]),
                "last_human_env_step": self.last_human_env_step, "policy_version": self.learner.policy_version,
                "learner_steps": self.learner.updates, "replay_sha256": self.learner.replay.digest.hex(),
                "weights_sha256": weights_sha256(self.learner.weights())}

    def _mark_rate(self, now: float) -> None:
        if self._rate_mark is None:
            self._rate_mark = (now, self.learner.updates)
            return
        t0, u0 = self._rate_mark
        if now - t0 >= 1.0:
            self._rate = (self.learner.updates - u0) / (now - t0)
            self._rate_mark = (now, self.learner.updates)

    # ------------------------------------------------------------------ messages

    def weights_message(self) -> dict:
        """Fields of the `weights` message for the current actor network."""
        self.last_weights_version = self.learner.policy_version
        self.weights_sent += 1
        return {
            "version": self.learner.policy_version, "learner_steps": self.learner.updates,
            "env_steps": self.trained_env_steps, "sent": wall_clock(), "method": self.learner.method,
            "obs_dim": self.learner.obs_dim, "act_dim": self.learner.act_dim,
            "hidden": [int(h) for h in self.learner.config.hidden], "tensors": self.learner.weights(),
            "run": self.run_id,
        }

    def stats(self, now: float | None = None, **extra) -> dict:
        """Counters, rates and sizes (the `stats` map of `learner_stats`; also printed at exit), plus `extra`."""
        self._mark_rate(time.monotonic() if now is None else now)
        m = self.learner.metrics()
        stats = {
            "env_steps": self.env_steps, "trained_env_steps": self.trained_env_steps, "steps": self.config.steps,
            "done": self.done,
            "learner_steps": self.learner.updates, "policy_version": self.learner.policy_version,
            "updates_due": self.updates_due(), "skipped_updates": self.skipped_updates,
            "updates_per_s": round(self._rate, 3), "utd": self.config.utd,
            "weights_sent": self.weights_sent, "weights_version": self.last_weights_version,
            "gaps": self.gaps, "duplicates": self.duplicates, "restarts": self.restarts, "after_done": self.after_done,
            "rejects": self.rejects.snapshot(), "rejected": self.rejects.total,
            "human": int(m["replay/human"]), "agent": int(m["replay/agent"]),
            "buffer": {"human": int(m["replay/human"]), "agent": int(m["replay/agent"]), "total": int(m["replay/total"])},
            "policy_lag": (self.lag_sum / self.lag_count) if self.lag_count else 0.0,
            "actors": {a: dataclasses.asdict(s) for a, s in self.actors.items()},
            "losses": {k: float(v) for k, v in m.items() if k.startswith(("loss/", "disc/", "q/", "policy/")) or k == "alpha"},
        }
        for s in stats["actors"].values():
            s.pop("start_sent", None)
        stats.update(extra)
        return stats

    def stats_message(self, now: float | None = None, **extra) -> dict:
        """Fields of the `learner_stats` message."""
        return {"sent": wall_clock(), "stats": self.stats(now, **extra)}

    # ------------------------------------------------------------------ checkpoints

    def state_dict(self) -> dict:
        return {
            "format": CHECKPOINT_FORMAT,
            "task": self.config.task,
            "config": dataclasses.asdict(self.config),
            "learner": self.learner.state_dict(),
            "actors": {a: dataclasses.asdict(s) for a, s in self.actors.items()},
            "counters": {"gaps": self.gaps, "duplicates": self.duplicates, "restarts": self.restarts,
                         "after_done": self.after_done, "skipped_updates": self.skipped_updates,
                         "lag_sum": self.lag_sum, "lag_count": self.lag_count, "weights_sent": self.weights_sent,
                         "last_weights_version": self.last_weights_version, "run_id": self.run_id,
                         "last_human_env_step": self.last_human_env_step},
            "rejects": self.rejects.snapshot(),
        }

    def load_state_dict(self, state: dict) -> None:
        if state.get("format") != CHECKPOINT_FORMAT:
            raise ValueError(f"unsupported learner service checkpoint format {state.get('format')!r}")
        if state.get("task") != self.config.task:
            raise ValueError(f"checkpoint is of task {state.get('task')!r}, this learner's is {self.config.task!r}")
        self.learner.load_state_dict(state["learner"])  # raises ValueError on another method/seed/size
        self.actors = {a: ActorStream(**s) for a, s in state["actors"].items()}
        for name, value in state["counters"].items():
            setattr(self, name, value)
        for reason, count in state.get("rejects", {}).items():
            self.rejects.counts[reason] += int(count)

    def checkpoint(self, path) -> Path:
        """Write the state to `path` atomically (a temporary file, then os.replace)."""
        import torch

        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".tmp")
        torch.save(self.state_dict(), tmp)
        os.replace(tmp, path)
        return path

    def restore(self, path) -> None:
        """Load a `checkpoint()`; raises ValueError if it belongs to another task, method, seed or size."""
        import torch

        state = torch.load(Path(path), map_location="cpu", weights_only=True)
        self.load_state_dict(state)
