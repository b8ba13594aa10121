"""`proctor actor`: the Zenoh shell around `ActorCore` (docs/architecture.md).

One session, one thread of logic. Zenoh callbacks on `P/actor/{id}/control` and `P/actor/{id}/cmd`
(and the watch tokens and the frame publisher's matching listener) only copy what they got into a
thread-safe inbox (they never touch the core or call zenoh); the main loop drains the inbox into
the core in arrival order, polls the weights ring channel, ticks, and publishes:

- `P/actor/{id}/transitions`: reliable, congestion control BLOCK (every batch `drain` returns);
- `P/actor/{id}/state`: after every human step (the station answers each one with a command), on
  every change of mode/epoch, at most `state_rate_hz` while the agent steps, and every
  `STATE_IDLE_PERIOD` while waiting or holding; latest-value data, so congestion control DROP (a
  lost state costs at most one command, and then the actor holds: the safe failure);
- `P/actor/{id}/frame`: the publisher is always declared (unless `--frames off`); frames are
  rendered and put only while it has matching subscribers (a station's `--view`, a viewer), at most
  `--frame-rate` per second;
- liveliness token `P/alive/actor/{id}`.

Real time: a liveliness subscriber (with history) on `P/actor/{id}/watch/*` tells the core which
stations watch; while one does, or a person's station drives, the core paces env steps at
`--control-period` (0.05 s; 0: off). Unwatched actors and the oracle step as fast as before.

Hold (watchdog thread): a thread of its own waits for the core's watchdog deadline and latches hold
there (`ActorCore.check_watchdog`), holding the service's lock (the main loop holds it while it
uses the core's control state: inputs, `tick`, `state_message`), and publishes the hold state at
once, whatever the main loop is doing: an env step, the outbox's fsync (`drain` runs outside the
lock), a frame render, a weights load, or waiting to be scheduled. Where permitted it runs at
SCHED_FIFO priority `WATCHDOG_RT_PRIORITY` (else nice `WATCHDOG_NICE`, else normal; the outcome is
logged and in the summary), so CPU-bound neighbours do not delay its wake-up. Controls and commands
are stamped when Zenoh hands them over, and the core sees that time: a command that arrived within
the deadline counts as in time even if the main loop handles it later, and while one waits in the
inbox the watchdog thread leaves the decision to the main loop. `--watchdog-thread off` leaves
the deadline to the main loop alone (as before); lock-step mode never starts the thread.

Weights: a ring channel of 1 on `P/learner/weights` plus a background thread that queries the
learner's queryable until some weights are loaded (retrying with back-off); meanwhile the actor
acts (random actions by default), and it keeps acting when the learner goes away or restarts.
Malformed payloads are counted (`malformed_control`, `malformed_cmd`, `malformed_weights`; a cmd
whose action is NaN/inf counts as `bad_action`) and the actor goes on.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import math
import os
import queue
import sys
import threading
import time
from dataclasses import dataclass

from common.config import Option, add_options, option_values
from common.protocol import Keys, ProtocolError, decode, encode
from common.tasks import CONTROL_PERIOD
from common.transport import TransportConfig, open_session, stop_on_signals
from services.actor.core import ActorConfig, ActorCore

log = logging.getLogger("proctor.actor")

#: seconds between state messages while the actor does not step (waiting for a command, hold)
STATE_IDLE_PERIOD = 0.1
#: lock-step mode: seconds of the logical clock per env step (the task's control period, as in proctor train)
SYNC_PERIOD = CONTROL_PERIOD
#: longest sleep of the main loop (it also polls the weights channel)
MAX_WAIT = 0.05
#: a clean stop waits at most this many seconds for the acks of the batches it holds
ACK_LINGER = 5.0
#: the watchdog thread's SCHED_FIFO priority where permitted (1..99: above every normal thread)
WATCHDOG_RT_PRIORITY = 10
#: the watchdog thread's nice value where SCHED_FIFO is refused but a negative nice is permitted
WATCHDOG_NICE = -10
#: seconds the watchdog thread waits, at a due deadline, for the main loop to handle a queued input
WATCHDOG_DEFER = 0.001
#: the interpreter's GIL switch interval while the watchdog thread runs (Python's default, 5 ms, is
#: how long a woken thread may wait for a busy one to hand the GIL over)
WATCHDOG_SWITCH_INTERVAL = 0.001


@dataclass
class ActorServiceOptions:
    """What `proctor actor` needs beyond ActorConfig."""

    sync: bool = False
    """lock-step mode: one state per step, answered by the supervisor, one batch per step, answered by
    the learner, on a logical clock (reproduces proctor train)"""
    watchdog_thread: bool = True
    """latch hold from a thread of its own at the deadline (off: only the main loop checks it, between
    its other work)"""
    realtime: bool = True
    """raise the watchdog thread's scheduling priority (SCHED_FIFO, else a negative nice) where permitted"""


#: the `proctor actor` flags derived from ActorConfig (common/config.py)
ACTOR_OPTIONS = (
    Option("actor_id", env="PROCTOR_ACTOR_ID"), Option("task", env="PROCTOR_TASK"), Option("seed", env="PROCTOR_SEED"),
    Option("deadline"), Option("batch_size"), Option("max_batch_latency"), Option("max_env_steps"),
    Option("step_rate_hz", flag="--step-rate"), Option("episode_steps"),
    Option("control_period", env="PROCTOR_CONTROL_PERIOD"), Option("publish_frames", flag="--frames", env="PROCTOR_FRAMES"),
    Option("frame_rate_hz", flag="--frame-rate", env="PROCTOR_FRAME_RATE"), Option("frame_every"),
    Option("state_rate_hz", flag="--state-rate"), Option("flow_control"),
    Option("run_dir", env="PROCTOR_ACTOR_RUN_DIR"), Option("resend_interval"),
)
SERVICE_OPTIONS = (Option("sync", env="PROCTOR_SYNC"), Option("watchdog_thread"), Option("realtime"))


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--router", default=None, help="Zenoh router endpoint (env PROCTOR_ROUTER; tcp/127.0.0.1:7447)")
    parser.add_argument("--prefix", default=None, help="key prefix (env PROCTOR_PREFIX; proctor)")
    add_options(parser, ActorConfig, ACTOR_OPTIONS)
    add_options(parser, ActorServiceOptions, SERVICE_OPTIONS)
    parser.add_argument("--policy-before-weights", dest="random_until_weights", action="store_false",
                        help="act with the untrained network until weights arrive (default: random actions)")


def config_from_args(args) -> tuple[ActorConfig, TransportConfig]:
    cfg = ActorConfig(**option_values(args, ACTOR_OPTIONS), random_until_weights=args.random_until_weights)
    return cfg, TransportConfig.from_env(router=args.router, prefix=args.prefix)


def run(args) -> int:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    try:
        cfg, tc = config_from_args(args)
    except ValueError as exc:
        print(f"[actor] bad configuration: {exc}", file=sys.stderr)
        return 2
    print("[actor] config " + json.dumps({"actor": dataclasses.asdict(cfg),
                                          "transport": {"router": tc.router, "prefix": tc.prefix}}), flush=True)
    service = ActorService(cfg, tc, sync=args.sync, watchdog_thread=args.watchdog_thread, realtime=args.realtime)
    with stop_on_signals(service.stop):
        return service.run()



def raise_thread_priority(what: str, realtime: bool = True) -> str:
    """Raise the calling thread's scheduling priority: SCHED_FIFO at WATCHDOG_RT_PRIORITY if permitted,
    else nice WATCHDOG_NICE if permitted, else none. Returns what it got (`fifo:10`, `nice:-10`,
    `normal`, `normal (not asked)`) and logs it; a refusal is no error."""
    if not realtime:
        return "normal (not asked)"
    tid = threading.get_native_id()
    try:
        os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(WATCHDOG_RT_PRIORITY))
        got = f"fifo:{WATCHDOG_RT_PRIORITY}"
    except (OSError, AttributeError) as fifo_exc:  # EPERM without CAP_SYS_NICE / RLIMIT_RTPRIO; not Linux
        try:
            os.setpriority(os.PRIO_PROCESS, tid, WATCHDOG_NICE)  # Linux: per thread
            got = f"nice:{WATCHDOG_NICE}"
        except (OSError, AttributeError) as nice_exc:
            log.info("%s: normal priority (SCHED_FIFO refused: %s; nice %d refused: %s)", what, fifo_exc,
                     WATCHDOG_NICE, nice_exc)
            return "normal"
        log.info("%s: nice %d (SCHED_FIFO refused: %s)", what, WATCHDOG_NICE, fifo_exc)
        return got
    log.info("%s: SCHED_FIFO priority %d", what, WATCHDOG_RT_PRIORITY)
    return got


class ActorService:
    """The Zenoh shell of one actor; `run()` blocks until stopped or `max_env_steps`, returns 0."""

    def __init__(self, cfg: ActorConfig, tc: TransportConfig, sync: bool = False, watchdog_thread: bool = True,
                 realtime: bool = True):
        if sync:  # lock-step: the answers pace the actor, not flow credit or the wall clock
            cfg = dataclasses.replace(cfg, flow_control=False, control_period=0.0, step_rate_hz=None)
        self.cfg, self.tc, self.sync = cfg, tc, sync
        self._syncs: dict[str, dict] = {}  # role -> the newest sync message (lock-step mode)
        self._early_cmds: list[dict] = []  # lock-step mode: commands whose control has not arrived yet
        self._asked: tuple[int, int] | None = None  # (env step, state seq) of the latest help request
        self._clock = time.monotonic  # lock-step mode: the logical clock
        self.keys = Keys(tc.prefix)
        self.core: ActorCore | None = None
        self.summary: dict = {}
        self._stop = threading.Event()
        self._inbox: queue.SimpleQueue = queue.SimpleQueue()
        self._have_weights = threading.Event()
        self._frame_pub = None
        self.ready = threading.Event()
        """set once the session and every declaration are up (tests wait on it)"""
        self.watchdog_thread = watchdog_thread and not sync
        self.realtime = realtime
        self.watchdog_priority: str | None = None
        """what the watchdog thread's priority request got (`raise_thread_priority`), once it runs"""
        self._lock = threading.RLock()
        """guards the core's control state: the main loop's inputs, ticks and states, the watchdog's latch"""
        self._rearm = threading.Event()  # the watchdog's reference may have moved: the thread recomputes
        self._inputs_lock = threading.Lock()
        self._inputs_queued = 0  # controls and commands queued by Zenoh callbacks ...
        self._inputs_handled = 0  # ... and handled by the main loop

    def stop(self) -> None:
        """Ask the loop to finish (thread- and signal-safe)."""
        self._stop.set()
        self._inbox.put(("wake", b""))

    # ------------------------------------------------------------------ run

    def run(self) -> int:
        import zenoh

        cfg, k = self.cfg, self.keys
        self.core = core = ActorCore(cfg)
        try:
            import torch

            torch.set_num_threads(1)  # several actors share the host's cores
        except ImportError:  # pragma: no cover - torch is a dependency
            pass
        try:
            session = open_session(self.tc)
        except Exception as exc:  # zenoh.ZError: router unreachable
            print(f"[actor] {exc}", file=sys.stderr)
            core.close()
            return 1
        me = cfg.actor_id
        with session:
            session.declare_subscriber(k.control(me), lambda s: self._queue_input("control", s.payload.to_bytes()))
            session.declare_subscriber(k.cmd(me), lambda s: self._queue_input("cmd", s.payload.to_bytes()))
            # the supervisor's answers: to every state in lock-step mode, to help requests otherwise
            session.declare_subscriber(k.sync(me), lambda s: self._inbox.put(("sync", s.payload.to_bytes())))
            weights_sub = session.declare_subscriber(k.weights, zenoh.handlers.RingChannel(1))
            if cfg.flow_control:
                session.declare_subscriber(k.flow, lambda s: self._inbox.put(("flow", s.payload.to_bytes())))
            session.declare_subscriber(k.ack, lambda s: self._inbox.put(("ack", s.payload.to_bytes())))
            session.liveliness().declare_subscriber(k.alive("learner", "*"), self._on_learner_token, history=True)
            pubs = {
                "transitions": session.declare_publisher(
                    k.transitions(me), congestion_control=zenoh.CongestionControl.BLOCK,
                    reliability=zenoh.Reliability.RELIABLE, priority=zenoh.Priority.DATA),
                "state": session.declare_publisher(  # lock-step: a lost state would wait forever
                    k.state(me), congestion_control=zenoh.CongestionControl.BLOCK if self.sync
                    else zenoh.CongestionControl.DROP, priority=zenoh.Priority.INTERACTIVE_HIGH, express=True),
            }
            session.liveliness().declare_subscriber(k.watch(me), self._on_watch_token, history=True)
            if cfg.publish_frames:
                pubs["frame"] = self._frame_pub = session.declare_publisher(
                    k.frame(me), congestion_control=zenoh.CongestionControl.DROP, priority=zenoh.Priority.DATA_LOW)
                self._frame_pub.declare_matching_listener(lambda _status: self._inbox.put(("frame_audience", b"")))
                self._inbox.put(("frame_audience", b""))  # the status at declaration
            token = session.liveliness().declare_token(k.alive("actor", me))
            fetcher = threading.Thread(target=self._fetch_weights, args=(session,), name=f"{me}-weights", daemon=True)
            fetcher.start()
            watchdog = None
            if self.watchdog_thread:
                sys.setswitchinterval(min(sys.getswitchinterval(), WATCHDOG_SWITCH_INTERVAL))
                watchdog = threading.Thread(target=self._watchdog, args=(core, pubs["state"]), name=f"{me}-watchdog",
                                            daemon=True)
                watchdog.start()
            self.ready.set()
            try:
                (self._sync_loop if self.sync else self._loop)(core, weights_sub, pubs)
            finally:
                self._stop.set()
                self._rearm.set()
                if watchdog is not None:
                    watchdog.join(timeout=3.0)
                now = time.monotonic()
                try:  # flush: the learner gets every transition of a clean stop
                    for msg in core.drain(now, force=True):
                        pubs["transitions"].put(encode("transitions", msg))
                    self._linger_until_acked(core, pubs)
                    pubs["state"].put(encode("state", core.state_message(now)))
                    token.undeclare()
                except Exception as exc:  # the session may be broken; still close it
                    log.warning("actor %s: final publish failed: %s", me, exc)
                fetcher.join(timeout=3.0)
        self.summary = {
            "actor": me, "env_steps": core.env_steps, "human_steps": core.human_steps, "episodes": core.episode,
            "batches": core.batch_seq, "policy_version": core.policy_version,
            "transitions_produced": core.outbox.transitions_produced, "human_produced": core.outbox.human_produced,
            "unacked_batches": core.unacked_batches, "incarnation": core.incarnation,
            "rejects": core.rejects.snapshot(), "stats": dict(core.stats),
            "watchdog_priority": self.watchdog_priority,
        }
        print("[actor] done " + json.dumps(self.summary), flush=True)
        core.close()
        return 0

    def _loop(self, core: ActorCore, weights_sub, pubs) -> None:
        state_period = 1.0 / self.cfg.state_rate_hz
        last_state, last_key = -math.inf, None
        while not self._stop.is_set():
            self._drain_inbox(core)
            self._poll_weights(core, weights_sub)
            if core.finished:
                break
            with self._lock:
                now = time.monotonic()
                self._take_help_answer(core)
                stepped = core.tick(now)  # False before the next step slot, or while asking for help
                if stepped and core.control_mode == "human":
                    self._rearm.set()  # the pending command was consumed: the watchdog counts from it now
            for msg in core.drain(now):  # outside the lock: its fsync must not delay a hold
                pubs["transitions"].put(encode("transitions", msg))
            with self._lock:
                key = (core.mode, core.epoch, core.station)
                human_step = stepped and core.last_human
                asking = core.waiting_for_help and (self._asked is None or self._asked[0] != core.env_steps)
                if (key != last_key or human_step or asking or (stepped and now - last_state >= state_period)
                        or now - last_state >= STATE_IDLE_PERIOD):
                    state = core.state_message(time.monotonic())
                    pubs["state"].put(encode("state", state))
                    last_state, last_key = now, (core.mode, core.epoch, core.station)
                    if asking:  # a help request (idle states repeat it until an answer comes)
                        self._asked = (core.env_steps, state["seq"])
            if "frame" in pubs and core.frame_due(now):
                pubs["frame"].put(encode("frame", core.frame_message(now)))
            if not stepped:
                self._wait(core, self._idle_time(core, now, last_state))

    def _linger_until_acked(self, core: ActorCore, pubs) -> None:
        """A clean stop: while a learner acknowledges, wait up to ACK_LINGER s for the held batches'
        acks (resending as due), so nothing waits on disk for the next start; without a run dir
        that is the batches' last chance."""
        start = time.monotonic()
        deadline, last_ack = start + ACK_LINGER, start
        while core.unacked_batches and core.acks_heard and time.monotonic() < deadline:
            if time.monotonic() - last_ack > 1.0:
                break  # no ack for a second (they come every 0.5 s): no learner is listening
            try:
                item = self._inbox.get(timeout=MAX_WAIT)
            except queue.Empty:
                item = (None,)
            kind = item[0]
            if kind in ("ack", "learner_alive"):
                self._handle(core, *item)
                last_ack = time.monotonic() if kind == "ack" else last_ack
            for msg in core.drain(time.monotonic(), force=True):
                pubs["transitions"].put(encode("transitions", msg))
        if core.unacked_batches:
            log.info("actor %s: stopping with %d batches unacknowledged%s", self.cfg.actor_id, core.unacked_batches,
                     " (on disk: resent at the next start)" if self.cfg.run_dir else "")

    def _sync_loop(self, core: ActorCore, weights_sub, pubs) -> None:
        """Lock-step mode (docs/protocol.md): the serial topology's order, enforced by waiting."""
        period = SYNC_PERIOD
        self._clock = lambda: core.env_steps * period
        # nothing may be lost in lock-step: start once the supervisor (state) and the learner
        # (transitions) subscribe, or a first message would go to nobody and the run would wait forever
        while not self._stop.is_set() and not all(p.matching_status.matching for p in
                                                  (pubs["state"], pubs["transitions"])):
            self._wait(core, MAX_WAIT)
        while not self._stop.is_set() and not core.finished:
            now = self._clock()
            state = core.state_message(now)
            pubs["state"].put(encode("state", state))
            if not self._await_sync(core, weights_sub, "supervisor", state["seq"], lambda a: core.epoch >= a["epoch"]
                                    and (a["cmd_seq"] < 0 or (core.last_seq is not None and core.last_seq >= a["cmd_seq"]))):
                return
            core.on_answer(state["env_steps"])
            while not core.tick(now):  # e.g. a person's station holds the lease and has not answered yet
                if self._stop.is_set():
                    return
                self._wait(core, MAX_WAIT)
                self._poll_weights(core, weights_sub)
            batches = core.drain(now, force=True)
            for msg in batches:
                pubs["transitions"].put(encode("transitions", msg))
            last = batches[-1]["seq"]
            if not self._await_sync(core, weights_sub, "learner", last,
                                    lambda a: core.policy_version >= a["weights_version"]):
                return
            if "frame" in pubs and core.frame_due(time.monotonic()):
                pubs["frame"].put(encode("frame", core.frame_message(time.monotonic())))

    def _await_sync(self, core: ActorCore, weights_sub, role: str, seq: int, ready) -> bool:
        """Handle inputs until `role`'s sync names `seq` and `ready(sync)` holds; False if stopped."""
        while not self._stop.is_set():
            self._poll_weights(core, weights_sub)
            answer = self._syncs.get(role)
            if answer is not None and answer["seq"] >= seq and ready(answer):
                return True
            self._wait(core, MAX_WAIT)
        return False

    def _take_help_answer(self, core: ActorCore) -> None:
        """The supervisor answered our help request (a `sync` naming its state or a later one): go on
        from this observation, under the oracle if it took over (its control and command), else as
        the agent. Until then the actor holds: it never steps on unwatched."""
        answer = self._syncs.get("supervisor")
        if self._asked is None or answer is None or not core.waiting_for_help:
            return
        step, seq = self._asked
        if (step == core.env_steps and answer["seq"] >= seq and core.epoch >= answer["epoch"]
                and (answer["cmd_seq"] < 0 or (core.last_seq is not None and core.last_seq >= answer["cmd_seq"]))):
            core.on_answer(step)

    def _idle_time(self, core: ActorCore, now: float, last_state: float) -> float:
        """Seconds the loop may sleep: until the next step slot, watchdog, batch, frame or state is due."""
        waits = [MAX_WAIT, last_state + STATE_IDLE_PERIOD - now]
        if core.mode == "agent" or core.pending_action is not None:
            waits.append(core.step_wait(now))  # the next step slot
        if not self.watchdog_thread:  # else the watchdog thread wakes at the deadline, not this loop
            waits.append(core.watchdog_remaining(now))
        waits += [core.batch_wait(now), core.frame_wait(now)]
        return max(0.0, min(w for w in waits if w is not None))

    # ------------------------------------------------------------------ watchdog

    def _watchdog(self, core: ActorCore, state_pub) -> None:
        """The watchdog thread: sleep until the core's deadline (or a rearm), latch hold there."""
        self.watchdog_priority = raise_thread_priority(f"actor {self.cfg.actor_id} watchdog", self.realtime)
        while not self._stop.is_set():
            self._rearm.clear()
            with self._lock:
                remaining = core.watchdog_remaining(time.monotonic())
            if remaining is not None and remaining <= 0 and not self._latch_if_due(core, state_pub):
                remaining = WATCHDOG_DEFER  # an input waits for the main loop, or the deadline is only just due
            self._rearm.wait(MAX_WAIT if remaining is None else max(remaining, 0.0))

    def _latch_if_due(self, core: ActorCore, state_pub) -> bool:
        """Latch hold if the deadline has passed and no control or command waits in the inbox (the
        main loop decides on those: one may be in time), and publish the hold state; True if latched."""
        with self._lock:
            now = time.monotonic()  # before the count: an input queued after it arrived after `now`
            with self._inputs_lock:
                waiting = self._inputs_queued != self._inputs_handled
            if waiting or not core.check_watchdog(now):
                return False
            core.stats["watchdog_thread_holds"] += 1
            try:
                state_pub.put(encode("state", core.state_message(time.monotonic())))
            except Exception as exc:  # the session may be closing; the main loop publishes the hold too
                log.warning("actor %s: hold state not published: %s", self.cfg.actor_id, exc)
        return True

    # ------------------------------------------------------------------ inputs

    def _queue_input(self, kind: str, payload: bytes) -> None:
        """Zenoh callback for a control or command: counted, stamped with its arrival time, queued."""
        with self._inputs_lock:
            self._inputs_queued += 1
        self._inbox.put((kind, payload, time.monotonic()))

    def _on_watch_token(self, sample) -> None:
        """Liveliness callback on P/actor/{id}/watch/*: only queues (station, present)."""
        import zenoh

        station = str(sample.key_expr).rsplit("/", 1)[-1]
        self._inbox.put(("watch", (station, sample.kind == zenoh.SampleKind.PUT)))

    def _on_learner_token(self, sample) -> None:
        """Liveliness callback on P/alive/learner/*: a learner (back) up: only queues."""
        import zenoh

        if sample.kind == zenoh.SampleKind.PUT:
            self._inbox.put(("learner_alive", b""))

    def _wait(self, core: ActorCore, timeout: float) -> None:
        """Sleep up to `timeout`, waking for the first control/cmd (handled at once)."""
        try:
            item = self._inbox.get(timeout=timeout) if timeout > 0 else self._inbox.get_nowait()
        except queue.Empty:
            return
        self._handle(core, *item)

    def _drain_inbox(self, core: ActorCore) -> None:
        while True:
            try:
                item = self._inbox.get_nowait()
            except queue.Empty:
                return
            self._handle(core, *item)

    def _handle(self, core: ActorCore, kind: str, payload, arrived: float | None = None) -> None:
        """One inbox item; a control or command (stamped `arrived`) under the lock, then the watchdog rearmed."""
        if kind == "weights":  # a reply of the start-up query: the policy only, not the control state
            self._load_weights(core, payload)
            return
        with self._lock:
            try:
                self._handle_locked(core, kind, payload, arrived)
            finally:
                if arrived is not None:
                    self._inputs_handled += 1
                    self._rearm.set()

    def _handle_locked(self, core: ActorCore, kind: str, payload, arrived: float | None) -> None:
        # the core sees a control or command at its arrival (lock-step mode: the logical clock)
        now = arrived if arrived is not None and not self.sync else self._clock()
        if kind == "control":
            try:
                core.on_control(decode("control", payload), now)
            except ProtocolError as exc:
                core.rejects.reject("malformed_control", str(exc))
            if self._early_cmds:  # lock-step: commands that overtook this control
                due = [m for m in self._early_cmds if int(m["epoch"]) <= core.epoch]
                self._early_cmds = [m for m in self._early_cmds if int(m["epoch"]) > core.epoch]
                for m in due:
                    core.on_cmd(m, now)
        elif kind == "cmd":
            try:
                msg = decode("cmd", payload)
            except ProtocolError as exc:
                reason = "bad_action" if str(exc).startswith("cmd.action") else "malformed_cmd"
                core.rejects.reject(reason, str(exc))
                return
            if msg["actor"] == self.cfg.actor_id and int(msg["epoch"]) > core.epoch:
                # its control is on its way (a message on another key may overtake it): keep the newest few
                self._early_cmds = [*self._early_cmds[-7:], msg]
                return
            core.on_cmd(msg, now)
        elif kind == "flow":
            try:
                core.on_flow(decode("flow", payload), now)
            except ProtocolError as exc:
                core.rejects.reject("malformed_flow", str(exc))
        elif kind == "ack":
            try:
                core.on_ack(decode("ack", payload), now)
            except ProtocolError as exc:
                core.rejects.reject("malformed_ack", str(exc))
        elif kind == "learner_alive":
            core.request_resend()
        elif kind == "sync":
            try:
                msg = decode("sync", payload)
            except ProtocolError as exc:
                core.rejects.reject("malformed_sync", str(exc))
                return
            if msg["actor"] == self.cfg.actor_id:
                self._syncs[msg["role"]] = msg
        elif kind == "watch":
            station, present = payload
            core.on_watch(station, present)
            log.info("actor %s: station %s %s watching (%d watch)", self.cfg.actor_id, station,
                     "is" if present else "stopped", len(core.watchers))
        elif kind == "frame_audience":  # the matching status changed: read it here, not in the callback
            core.set_frame_audience(self._frame_pub.matching_status.matching)

    def _poll_weights(self, core: ActorCore, weights_sub) -> None:
        sample = weights_sub.try_recv()
        if sample is not None:
            self._load_weights(core, sample.payload.to_bytes())

    def _load_weights(self, core: ActorCore, payload: bytes) -> None:
        try:
            msg = decode("weights", payload)
        except ProtocolError as exc:
            core.rejects.reject("malformed_weights", str(exc))
            return
        if core.on_weights(msg):
            self._have_weights.set()
            # weights arrive with every update: the first load and every 1,000th are worth a line
            loaded = core.stats["weights_loaded"]
            (log.info if loaded == 1 or loaded % 1000 == 0 else log.debug)(
                "actor %s loaded weights v%d (%d loads)", self.cfg.actor_id, core.policy_version, loaded)

    def _fetch_weights(self, session) -> None:
        """Query the learner's latest weights until some are loaded (the learner may be absent)."""
        delay = 0.5
        while not self._stop.is_set() and not self._have_weights.is_set():
            try:
                for reply in session.get(self.keys.weights, timeout=2.0):
                    if reply.ok is not None:
                        self._inbox.put(("weights", reply.ok.payload.to_bytes()))
            except Exception as exc:  # session closing, router gone: try again later
                log.debug("weights query failed: %s", exc)
            if self._stop.wait(delay):
                return
            delay = min(2 * delay, 5.0)
