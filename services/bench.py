"""`proctor bench transport --json` and `proctor bench stations --json`: the distributed system's
figures, measured over a real router (stations: see the section at the end).

Every part runs real services as separate processes on loopback (an embedded `proctor router`,
`proctor learner`, `proctor supervisor`, `proctor actor`) and measures from outside, as a user would:

- ingest: K actor sessions (processes) put pre-encoded `transitions` batches as fast as Zenoh takes
  them (reliable, BLOCK); the learner ingests them into its replay (no updates); the rate is
  transitions / (learner's last ingest seen on its flow stream − first put), and the learner's own
  counters must show no gap, duplicate or rejection, and every transition ingested;
- weights: a publisher puts a ~1 MB `weights` message; K subscriber processes decode it and load it
  into the actor's policy network (`Policy.load_weights`, what an actor does); latency = last
  process loaded − put (one host clock);
- takeover: a station (this process) asks the supervisor for an actor, waits until the actor shows
  the grant, sends its first command and waits for the actor's state saying it applied it; latency
  = first command applied (as seen by the station) − request sent;
- hold: after some commands the station goes silent; latency = the actor's state showing `hold` −
  the last command sent (the actor's deadline is part of it; its value is reported beside);
- hold under load (`--parts hold --load N`): the same stall, measured on the actor's own latch
  time and at the station, unloaded and with N CPU burners, interleaved (section below).
"""
from __future__ import annotations

import json
import multiprocessing
import os
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter
from contextlib import contextmanager, redirect_stdout
from pathlib import Path

import numpy as np


def _pct(xs, q) -> float:
    return float(np.percentile(np.asarray(xs, dtype=float), q)) if len(xs) else float("nan")


def _summary_ms(xs) -> dict:
    xs = [1e3 * x for x in xs]
    return {"n": len(xs), "p50_ms": _pct(xs, 50), "p99_ms": _pct(xs, 99), "max_ms": max(xs) if xs else None}


@contextmanager
def _processes(*argvs, env=None, log_dir: Path):
    """Start CLI services as subprocesses (logs to files); stop them all at the end."""
    procs = []
    try:
        for i, argv in enumerate(argvs):
            log = (log_dir / f"{i}-{argv[0]}.log").open("w")
            procs.append((subprocess.Popen([sys.executable, "-m", "services.run", *argv], stdout=log, stderr=subprocess.STDOUT,
                                           env={**os.environ, "OMP_NUM_THREADS": "1", **(env or {})},
                                           start_new_session=True), log))
        yield [p for p, _ in procs]
    finally:
        for p, _ in procs:
            if p.poll() is None:
                p.terminate()
        for p, log in procs:
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
            log.close()


def _wait_alive(session, key: str, timeout: float = 60.0) -> None:
    t_end = time.time() + timeout
    while time.time() < t_end:
        if list(session.liveliness().get(key, timeout=1.0)):
            return
        time.sleep(0.1)
    raise TimeoutError(f"no liveliness token {key} after {timeout} s")


# --------------------------------------------------------------------------- ingest


def _transition_payloads(actor: str, batches: int, batch: int, obs_dim: int = 10, act_dim: int = 3) -> list[bytes]:
    from common.protocol import encode, now

    rng = np.random.default_rng(0)
    obs = rng.normal(size=(batch, obs_dim)).astype(np.float32)
    base = dict(actor=actor, sent=now(), obs=obs, action=np.zeros((batch, act_dim), np.float32),
                reward=np.ones(batch, np.float32), next_obs=obs, terminated=np.zeros(batch, bool),
                truncated=np.zeros(batch, bool), human=np.zeros(batch, bool),
                policy_version=np.zeros(batch, np.int64))
    return [encode("transitions", {**base, "seq": s}) for s in range(batches)]


def _ingest_sender(endpoint: str, prefix: str, actor: str, batches: int, batch: int, go, out) -> None:
    import zenoh

    from common.protocol import Keys
    from common.transport import TransportConfig, open_session

    from common.protocol import decode

    payloads = _transition_payloads(actor, batches, batch)
    acked = threading.Event()

    def on_ack(sample) -> None:
        if decode("ack", sample.payload).get("acks", {}).get(actor, {}).get("seq", -1) >= batches - 1:
            acked.set()

    with open_session(TransportConfig(router=endpoint, prefix=prefix)) as s:
        s.declare_subscriber(Keys(prefix).ack, on_ack)
        pub = s.declare_publisher(Keys(prefix).transitions(actor), congestion_control=zenoh.CongestionControl.BLOCK,
                                  reliability=zenoh.Reliability.RELIABLE)
        out.put(("ready", actor, 0.0))
        go.wait()
        t0 = time.time()
        for p in payloads:
            pub.put(p)
        out.put(("sent", actor, t0))
        # a put returns once queued: closing the session before the learner has the last batch can
        # drop what is still queued (seen with 8 senders on one loaded host), so wait for its ack
        acked.wait(120.0)


def bench_ingest(endpoint: str, prefix: str, actors: int, batches: int, batch: int, log_dir: Path) -> dict:
    from common.protocol import Keys, decode
    from common.transport import TransportConfig, open_session

    total = actors * batches * batch
    K = Keys(prefix)
    run_dir = log_dir / "learner"
    argv = ("learner", "--steps", str(total), "--learning-starts", str(total + 1), "--run-dir", str(run_dir),
            "--router", endpoint, "--prefix", prefix, "--checkpoint-every", "1e9")
    ctx = multiprocessing.get_context("spawn")
    with _processes(argv, log_dir=log_dir) as (learner,), open_session(TransportConfig(router=endpoint, prefix=prefix)) as s:
        _wait_alive(s, K.alive("learner", "*"))
        flows = []
        sub = s.declare_subscriber(K.flow, lambda smp: flows.append((time.time(), decode("flow", smp.payload))))
        go, out = ctx.Event(), ctx.Queue()
        senders = [ctx.Process(target=_ingest_sender, args=(endpoint, prefix, f"bench-{i}", batches, batch, go, out))
                   for i in range(actors)]
        for p in senders:
            p.start()
        for _ in senders:
            out.get(timeout=120)
        go.set()
        starts = [out.get(timeout=600)[2] for _ in senders]
        t_end = time.time() + 300
        while time.time() < t_end and not (flows and flows[-1][1]["ingested_env_steps"] >= total):
            time.sleep(0.01)
        done = next((t for t, m in flows if m["ingested_env_steps"] >= total), None)
        for p in senders:
            p.join(timeout=30)
        sub.undeclare()
        learner.wait(timeout=60)
    log = (log_dir / "0-learner.log").read_text()
    stats = json.loads(log.split("[learner] stats ", 1)[1].splitlines()[0]) if "[learner] stats " in log else {}
    ingested = stats.get("env_steps", flows[-1][1]["ingested_env_steps"] if flows else 0)
    elapsed = (done - min(starts)) if done else float("nan")
    return {
        "actors": actors, "batch": batch, "transitions": total, "ingested": ingested,
        "transitions_per_s": total / elapsed if done else 0.0, "seconds": elapsed,
        "gaps": stats.get("gaps"), "duplicates": stats.get("duplicates"), "rejected": stats.get("rejected"),
        "zero_loss": bool(done) and ingested == total and stats.get("gaps") == 0 and stats.get("duplicates") == 0,
    }


# --------------------------------------------------------------------------- weights


def _weights_subscriber(endpoint: str, prefix: str, obs_dim: int, act_dim: int, hidden, out) -> None:
    from common.learner import Policy
    from common.protocol import Keys, decode
    from common.transport import TransportConfig, open_session

    import torch

    torch.set_num_threads(1)
    policy = Policy(obs_dim, act_dim, hidden)
    with open_session(TransportConfig(router=endpoint, prefix=prefix)) as s:
        def on_sample(smp):
            msg = decode("weights", smp.payload)
            policy.load_weights({k: np.array(v) for k, v in msg["tensors"].items()})
            out.put((os.getpid(), msg["version"], time.time()))

        sub = s.declare_subscriber(Keys(prefix).weights, on_sample)
        out.put((os.getpid(), -1, 0.0))
        while True:
            time.sleep(0.5)
            if os.getppid() == 1:
                break
        sub.undeclare()


def bench_weights(endpoint: str, prefix: str, actors: int, broadcasts: int, hidden=(512, 512)) -> dict:
    import zenoh

    from common.learner import Learner, LearnerConfig
    from common.protocol import Keys, encode, now
    from common.transport import TransportConfig, open_session

    obs_dim, act_dim = 10, 3
    learner = Learner(obs_dim, act_dim, LearnerConfig(method="sac", hidden=hidden, buffer_capacity=10))
    tensors = learner.weights()
    ctx = multiprocessing.get_context("spawn")
    out = ctx.Queue()
    subs = [ctx.Process(target=_weights_subscriber, args=(endpoint, prefix, obs_dim, act_dim, hidden, out), daemon=True)
            for _ in range(actors)]
    for p in subs:
        p.start()
    for _ in subs:
        out.get(timeout=120)
    latencies, size = [], 0
    with open_session(TransportConfig(router=endpoint, prefix=prefix)) as s:
        pub = s.declare_publisher(Keys(prefix).weights, congestion_control=zenoh.CongestionControl.BLOCK,
                                  reliability=zenoh.Reliability.RELIABLE)
        time.sleep(1.0)
        for v in range(1, broadcasts + 1):
            payload = encode("weights", dict(version=v, learner_steps=v, env_steps=v, sent=now(), method="sac",
                                             obs_dim=obs_dim, act_dim=act_dim, hidden=list(hidden), tensors=tensors))
            size = len(payload)
            t0 = time.time()
            pub.put(payload)
            loaded = []
            while len(loaded) < actors:
                pid, version, t = out.get(timeout=30)
                if version == v:
                    loaded.append(t)
            latencies.append(max(loaded) - t0)
            time.sleep(0.05)
    for p in subs:
        p.terminate()
    return {"actors": actors, "bytes": size, **_summary_ms(latencies)}


# --------------------------------------------------------------------------- takeover and hold


def bench_takeover(endpoint: str, prefix: str, trials: int, deadline: float, log_dir: Path) -> tuple[dict, dict]:
    import zenoh

    from common.protocol import Keys, decode, encode
    from common.transport import TransportConfig, open_session
    from services.teleop.station import StationCore

    K = Keys(prefix)
    actor = "bench-actor"
    sup_argv = ("supervisor", "--router", endpoint, "--prefix", prefix, "--no-oracle", "--ttl", "2",
                "--run-dir", str(log_dir / "supervisor"))
    actor_argv = ("actor", "--actor-id", actor, "--router", endpoint, "--prefix", prefix, "--deadline", str(deadline),
                  "--step-rate", "200")
    takeovers, holds = [], []
    with _processes(sup_argv, actor_argv, log_dir=log_dir), open_session(TransportConfig(router=endpoint, prefix=prefix)) as s:
        _wait_alive(s, K.alive("supervisor", "*"))
        _wait_alive(s, K.alive("actor", actor))
        states = []
        cond = threading.Condition()

        def on_state(smp):
            m = decode("state", smp.payload)
            with cond:
                states.append((time.time(), m))
                cond.notify_all()

        s.declare_subscriber(K.state(actor), on_state)
        cmd_pub = s.declare_publisher(K.cmd(actor), congestion_control=zenoh.CongestionControl.BLOCK,
                                      reliability=zenoh.Reliability.RELIABLE, express=True)

        def wait_state(pred, timeout=5.0):
            t_end = time.time() + timeout
            with cond:
                while time.time() < t_end:
                    for t, m in reversed(states):
                        if pred(m):
                            return t, m
                    cond.wait(0.01)
            raise TimeoutError("actor state never matched")

        failed = 0
        for trial in range(trials):
            st = StationCore("bench-station", actor)
            with cond:
                states.clear()
            t0 = time.time()
            replies = list(s.get(K.takeover, payload=encode("takeover", st.takeover_message()), timeout=2.0))
            reply = decode("lease_reply", replies[0].ok.payload)
            if not st.on_lease_reply(reply, time.monotonic()):
                raise RuntimeError(f"takeover refused: {reply['reason']}")
            epoch = st.epoch
            try:
                _, state = wait_state(lambda m: m["mode"] == "human" and m["epoch"] == epoch)
                msg = st.cmd_message(np.zeros(3, np.float32), state)
                cmd_pub.put(encode("cmd", msg))
                t1, _ = wait_state(lambda m: m["epoch"] == epoch and (m["info"].get("last_cmd_seq", -1) >= msg["seq"]
                                                                       or m["mode"] == "hold"))
                if states[-1][1]["mode"] == "hold" and states[-1][1]["info"].get("last_cmd_seq", -1) < msg["seq"]:
                    raise TimeoutError("the actor held before the first command arrived")
                takeovers.append(t1 - t0)
                # a few more commands, then silence: how soon does the actor hold?
                last_sent = time.time()
                for _ in range(5):
                    _, state = wait_state(lambda m: m["epoch"] == epoch and (
                        m["info"].get("last_cmd_seq", -1) >= st.seq - 1 or m["mode"] == "hold"))
                    if state["mode"] == "hold" or not st.ready(state):
                        break
                    cmd_pub.put(encode("cmd", st.cmd_message(np.zeros(3, np.float32), state)))
                    last_sent = time.time()
                t_hold, _ = wait_state(lambda m: m["mode"] == "hold" and m["epoch"] == epoch, timeout=5.0)
                holds.append(t_hold - last_sent)
            except TimeoutError:
                failed += 1
            s.get(K.release, payload=encode("release", st.release_message()), timeout=2.0)
            wait_state(lambda m: m["mode"] == "agent" and m["epoch"] > epoch)
    return ({"trials": trials, "failed_trials": failed, **_summary_ms(takeovers)},
            {"deadline_ms": 1e3 * deadline, **_summary_ms(holds)})


# --------------------------------------------------------------------------- hold under load
#
# `proctor bench transport --parts hold [--load N] --json`. A station stalls after a few commands;
# three figures per stall, all relative to the last command the station sent (`last_sent`, wall
# clock, this host) minus the actor's deadline, so 0 is "held exactly at the deadline":
# - `latched_ms`: the actor's own latch time (`state.info.hold.at`, its wall clock) − last_sent − deadline:
#   what the robot does (it stops stepping at the latch);
# - `observed_ms`: the station's receipt of the first `hold` state − last_sent − deadline: what the
#   station sees (adds the state's way back through the router);
# - `actor_late_ms`: the latch − when the actor's watchdog was due (`info.hold.late_ms`, the actor's
#   monotonic clock): the actor's own lateness, without the command's way in.
# With `load` > 0, `load` CPU-burning processes run during every other stall (SIGCONT) and are
# stopped (SIGSTOP) during the others: "unloaded" and "loaded" are measured side by side in one
# run, interleaved, under the same background.

BURNER = "while True:\n    pass\n"
#: seconds a bench station's lease lives without renewal (a trial takes well under it)
LEASE_TTL = 5.0


def _summary_percentiles(xs_ms) -> dict:
    xs = [float(x) for x in xs_ms]
    return {"n": len(xs), **{f"p{q}_ms": round(_pct(xs, q), 2) for q in (50, 90, 99)},
            "max_ms": round(max(xs), 2) if xs else None}


@contextmanager
def cpu_burners(n: int):
    """`n` processes spinning a core each (pure Python, normal priority), started stopped;
    yields a function `set_load(on)` that continues (SIGCONT) or stops (SIGSTOP) them all."""
    import signal

    procs = [subprocess.Popen([sys.executable, "-c", BURNER], start_new_session=True) for _ in range(n)]

    def set_load(on: bool) -> None:
        for p in procs:
            p.send_signal(signal.SIGCONT if on else signal.SIGSTOP)

    try:
        set_load(False)
        yield set_load
    finally:
        for p in procs:
            p.kill()
            p.wait(10)


class _StateLog:
    """The actor's states with their receipt wall time; `wait(pred)` returns the first new match."""

    def __init__(self, session, key: str):
        from common.protocol import decode

        self.items: list[tuple[float, dict]] = []
        self.cond = threading.Condition()
        self._decode = decode
        self.sub = session.declare_subscriber(key, self._on)

    def _on(self, sample) -> None:
        t = time.time()
        msg = self._decode("state", sample.payload.to_bytes())
        with self.cond:
            self.items.append((t, msg))
            self.cond.notify_all()

    def mark(self) -> int:
        with self.cond:
            return len(self.items)

    def wait(self, pred, since: int, timeout: float = 5.0) -> tuple[float, dict]:
        end = time.monotonic() + timeout
        with self.cond:
            while True:
                for t, m in self.items[since:]:
                    if pred(m):
                        return t, m
                left = end - time.monotonic()
                if left <= 0:
                    raise TimeoutError("the actor's state never matched")
                self.cond.wait(min(left, 0.05))


class TakeoverRefused(RuntimeError):
    """The supervisor refused (or did not answer) a bench station's takeover."""


def stall_trial(session, keys, states: _StateLog, cmd_pub, actor: str, station_id: str, commands: int = 5) -> dict:
    """Take `actor` over through the supervisor, send `commands` commands (each answering the state
    after the previous one was applied), stall, wait for the hold, release; returns the stall's
    figures (seconds; see the section comment)."""
    from common.protocol import decode, encode
    from services.teleop.station import StationCore

    st = StationCore(station_id, actor)
    mark = states.mark()
    replies = list(session.get(keys.takeover, payload=encode("takeover", st.takeover_message()), timeout=2.0))
    reply = decode("lease_reply", replies[0].ok.payload) if replies and replies[0].ok is not None else None
    if reply is None or not st.on_lease_reply(reply, time.monotonic()):
        raise TakeoverRefused(reply["reason"] if reply else "no reply")
    epoch = st.epoch
    try:
        _, state = states.wait(lambda m: m["mode"] == "human" and m["epoch"] == epoch, mark)
        last_sent = None
        for _ in range(commands):
            if not st.ready(state):
                break
            msg = st.cmd_message(np.zeros(3, np.float32), state)
            mark = states.mark()
            last_sent = time.time()
            cmd_pub.put(encode("cmd", msg))
            _, state = states.wait(lambda m: m["epoch"] == epoch and (
                m["info"].get("last_cmd_seq", -1) >= msg["seq"] or m["mode"] == "hold"), mark)
            if state["mode"] == "hold":
                raise TimeoutError("held while commands came")  # a stall before the stall: not measured
        t_seen, held = states.wait(lambda m: m["mode"] == "hold" and m["epoch"] == epoch, mark)
    finally:
        mark = states.mark()
        list(session.get(keys.release, payload=encode("release", st.release_message()), timeout=2.0))
    states.wait(lambda m: m["mode"] == "agent" and m["epoch"] > epoch, mark)
    hold = held["info"].get("hold") or {}
    return {"last_sent": last_sent, "seen": t_seen, "deadline": float(held["info"]["deadline"]),
            "at": hold.get("at"), "late_ms": hold.get("late_ms"), "by": hold.get("by")}


def _stall_figures(trials: list[dict]) -> dict:
    def rel(t, key):
        return 1e3 * (t[key] - t["last_sent"] - t["deadline"])

    with_latch = [t for t in trials if t["at"] is not None]
    return {
        "latched": _summary_percentiles([rel(t, "at") for t in with_latch]),
        "observed": _summary_percentiles([rel(t, "seen") for t in trials]),
        "actor_late": _summary_percentiles([t["late_ms"] for t in with_latch]),
        "by": dict(sorted(Counter(t["by"] for t in trials).items(), key=lambda kv: str(kv[0]))),
    }


def bench_hold(endpoint: str, prefix: str, trials: int, deadline: float, load: int, log_dir: Path,
               actor_args: tuple = ()) -> dict:
    """`trials` stalls per condition (unloaded; with `load` > 0 also loaded, interleaved) against a
    real supervisor (no oracle) and actor (its stream journaled in a run dir, as under proctor up;
    paced at the task's control period, or half the deadline if that is shorter)."""
    import zenoh

    from common.protocol import Keys
    from common.tasks import CONTROL_PERIOD
    from common.transport import TransportConfig, open_session

    control_period = min(CONTROL_PERIOD, deadline / 2)

    K = Keys(prefix)
    actor = "hold-actor"
    sup_argv = ("supervisor", "--router", endpoint, "--prefix", prefix, "--no-oracle", "--ttl", str(LEASE_TTL),
                "--run-dir", str(log_dir / "hold-supervisor"))
    actor_argv = ("actor", "--actor-id", actor, "--router", endpoint, "--prefix", prefix, "--deadline", str(deadline),
                  "--step-rate", "200", "--control-period", str(control_period), "--run-dir", str(log_dir / "hold-actor"),
                  *actor_args)
    conditions = ["unloaded", "loaded"] if load > 0 else ["unloaded"]
    results: dict[str, list[dict]] = {c: [] for c in conditions}
    failed: Counter = Counter()
    with _processes(sup_argv, actor_argv, log_dir=log_dir), cpu_burners(load) as set_load, \
            open_session(TransportConfig(router=endpoint, prefix=prefix)) as s:
        _wait_alive(s, K.alive("supervisor", "*"))
        _wait_alive(s, K.alive("actor", actor))
        states = _StateLog(s, K.state(actor))
        cmd_pub = s.declare_publisher(K.cmd(actor), congestion_control=zenoh.CongestionControl.BLOCK,
                                      reliability=zenoh.Reliability.RELIABLE, express=True)
        for i in range(trials * len(conditions)):
            condition = conditions[i % len(conditions)]
            set_load(condition == "loaded")
            try:
                results[condition].append(stall_trial(s, K, states, cmd_pub, actor, f"hold-station-{i}"))
            except TimeoutError:
                failed[condition] += 1
            except TakeoverRefused as exc:  # e.g. the last lease's release was lost: it ends with its TTL
                failed[f"{condition}_refused"] += 1
                print(f"[bench] hold trial {i}: takeover refused ({exc}); waiting for the lease to expire",
                      file=sys.stderr)
                time.sleep(LEASE_TTL + 0.5)
        set_load(False)
    return {"deadline_ms": 1e3 * deadline, "control_period_ms": 1e3 * control_period, "actor_args": list(actor_args),
            "trials": trials, "load_processes": load, "failed_trials": dict(failed),
            **{c: _stall_figures(ts) for c, ts in results.items()}}


def bench_transport(actors: int = 2, batches: int = 2000, batch: int = 64, weights_broadcasts: int = 30,
                    takeover_trials: int = 30, deadline: float = 0.1, parts=("ingest", "weights", "takeover"),
                    load: int = 0, actor_args: tuple = ()) -> dict:
    from common.transport import free_tcp_endpoint

    prefix = "bench"
    endpoint = free_tcp_endpoint()
    result = {"bench": "transport", "router": "embedded python router (loopback)", "cpus": os.cpu_count()}
    with tempfile.TemporaryDirectory(prefix="proctor-bench-") as tmp:
        log_dir = Path(tmp)
        with _processes(("router", "--listen", endpoint), log_dir=log_dir):
            time.sleep(0.5)
            if "ingest" in parts:
                result["ingest"] = bench_ingest(endpoint, prefix, actors, batches, batch, log_dir)
            if "weights" in parts:
                result["weights"] = bench_weights(endpoint, prefix, actors, weights_broadcasts)
            if "takeover" in parts:
                result["takeover"], result["hold"] = bench_takeover(endpoint, prefix, takeover_trials, deadline, log_dir)
            if "hold" in parts:
                result["hold_under_load"] = bench_hold(endpoint, prefix, takeover_trials, deadline, load, log_dir,
                                                       actor_args)
    return result


# --------------------------------------------------------------------------- stations (a person's devices)
#
# `proctor bench stations --json` and tests/services/teleop/test_e2e_devices.py run the same trial:
# a real `Station` (services/teleop/main.py) with a REAL device class, fed the way an operator's
# hardware feeds it (a FIFO of js_event records, a pty, CDR on the dVRK bridge keys), against a real
# supervisor and actor on a router. The operator engages, drives in one direction, lets go; the trial
# records what the actor did (its `state` and `transitions`, with the actor's own timestamps).

#: the commanded direction: ActiveTrack action component 0 positive (look left)
DRIVE_COMPONENT = 0


class _Log:
    """Decoded messages of one key with their receipt wall time; `wait(pred)` blocks on a condition."""

    def __init__(self, session, key: str, kind: str):
        from common.protocol import decode

        self.items: list[tuple[float, dict]] = []
        self.cond = threading.Condition()
        self._decode, self._kind = decode, kind
        self.sub = session.declare_subscriber(key, self._on)

    def _on(self, sample) -> None:
        msg = self._decode(self._kind, sample.payload.to_bytes())
        with self.cond:
            self.items.append((time.time(), msg))
            self.cond.notify_all()

    def wait(self, pred, timeout: float, what: str) -> dict:
        """The first message (from now on or already logged) satisfying `pred`."""
        end = time.monotonic() + timeout
        seen = 0
        with self.cond:
            while True:
                for _, msg in self.items[seen:]:
                    if pred(msg):
                        return msg
                seen = len(self.items)
                left = end - time.monotonic()
                if left <= 0:
                    last = {k: v for k, v in (self.items[-1][1] if self.items else {}).items() if k not in ("obs",)}
                    raise TimeoutError(f"timed out after {timeout:g} s waiting for {what}; last message {last}")
                self.cond.wait(min(left, 0.1))

    def messages(self) -> list[dict]:
        with self.cond:
            return [m for _, m in self.items]


class JoystickOperator:
    """A person's gamepad as js_event records written into a FIFO that `JoystickDevice` reads."""

    device = "joystick"

    def __init__(self, workdir: str, deflection: int = -20000):
        from services.teleop.joystick import Xbox

        self.path = os.path.join(workdir, "js0")
        os.mkfifo(self.path)
        self.deflection, self.axis, self.button = deflection, Xbox.LEFT_X, Xbox.RB  # stick left: a_x > 0
        self.fd: int | None = None

    def station_kwargs(self) -> dict:
        return {"device": "joystick", "options": {"js_path": self.path}}

    def connect(self, station, timeout: float = 30.0) -> None:
        """Open the FIFO for writing once the station's device reads it; send the INIT burst a
        kernel joystick sends on open (all at rest)."""
        from services.teleop.joystick import JS_EVENT_AXIS, JS_EVENT_BUTTON, JS_EVENT_INIT, pack_event

        end = time.monotonic() + timeout
        while self.fd is None:
            try:
                self.fd = os.open(self.path, os.O_WRONLY | os.O_NONBLOCK)
            except OSError:  # ENXIO: no reader yet
                if time.monotonic() > end:
                    raise TimeoutError(f"no joystick reader opened {self.path}") from None
                time.sleep(0.01)
        burst = b"".join(pack_event(0, JS_EVENT_AXIS | JS_EVENT_INIT, n) for n in range(8))
        burst += b"".join(pack_event(0, JS_EVENT_BUTTON | JS_EVENT_INIT, n) for n in range(11))
        os.write(self.fd, burst)
        time.sleep(0.1)  # the burst is read before the press (a press in the burst would count as INIT)

    def engage(self) -> float:
        """Stick deflected and deadman pressed; returns the wall time of the input."""
        from services.teleop.joystick import JS_EVENT_AXIS, JS_EVENT_BUTTON, pack_event

        t = time.time()
        os.write(self.fd, pack_event(self.deflection, JS_EVENT_AXIS, self.axis) + pack_event(1, JS_EVENT_BUTTON, self.button))
        return t

    def drive(self) -> None:
        """Nothing to repeat: joydev sends events on change only."""

    def release(self) -> float:
        from services.teleop.joystick import JS_EVENT_AXIS, JS_EVENT_BUTTON, pack_event

        t = time.time()
        os.write(self.fd, pack_event(0, JS_EVENT_BUTTON, self.button) + pack_event(0, JS_EVENT_AXIS, self.axis))
        return t

    def close(self) -> None:
        if self.fd is not None:
            os.close(self.fd)
            self.fd = None


class KeyboardOperator:
    """A person at a terminal: `KeyboardDevice` on the slave of a pty, keys written to the master
    (space engages, `a` held = autorepeat every `repeat` s: look left, a_x = +0.5, `x` disengages)."""

    device = "keyboard"

    def __init__(self, workdir: str | None = None, key: bytes = b"a", repeat: float = 0.03):
        self.master, self.slave = os.openpty()
        self.key, self.repeat = key, repeat
        self._holding = threading.Event()
        self._thread: threading.Thread | None = None

    def station_kwargs(self) -> dict:
        from services.teleop.keyboard import KeyboardDevice

        return {"device": "keyboard", "device_factory": lambda task: KeyboardDevice(task, self.slave, quiet=True)}

    def connect(self, station, timeout: float = 30.0) -> None:
        """The device puts the terminal in cbreak mode when built; nothing else to wait for."""

    def engage(self) -> float:
        os.write(self.master, b" ")
        t = time.time()
        os.write(self.master, self.key)  # engaged and a key held: the station asks for control
        self._holding.set()
        self._thread = threading.Thread(target=self._autorepeat, name="keyboard-operator", daemon=True)
        self._thread.start()
        return t

    def _autorepeat(self) -> None:
        time.sleep(0.3)  # the terminal's autorepeat delay
        while self._holding.is_set():
            os.write(self.master, self.key)
            time.sleep(self.repeat)

    def drive(self) -> None:
        """The autorepeat thread keeps the key held."""

    def release(self) -> float:
        self._holding.clear()
        if self._thread is not None:
            self._thread.join(2.0)
        t = time.time()
        os.write(self.master, b"x")  # disengage: one stop command, then nothing
        return t

    def close(self) -> None:
        self._holding.clear()
        for fd in (self.master, self.slave):
            try:
                os.close(fd)
            except OSError:
                pass


class MTMOperator:
    """A person at the dVRK console: `console/operator_present` (sensor_msgs/Joy) and
    `MTMR/measured_cp` (geometry_msgs/PoseStamped at `rate` Hz, the hand moving `speed` m/s to the
    operator's left, +x in the display frame: ActiveTrack a_x > 0) published as CDR on the
    zenoh-bridge-ros2dds keys by a session of the same router. `pose_cdr(stamp, xyz)` and
    `joy_cdr(stamp, button)` encode (default: services/teleop/mtm.py's encoders; tests pass rosbags')."""

    device = "mtm"

    def __init__(self, workdir: str | None = None, router: str | None = None, pose_cdr=None, joy_cdr=None,
                 speed: float = 0.025, rate: float = 100.0, stale: float = 0.25):
        from common.transport import TransportConfig, open_session
        from services.teleop import mtm

        self.router, self.speed, self.period, self.stale = router, speed, 1.0 / rate, stale
        self.pose_cdr = pose_cdr or (lambda stamp, xyz: mtm.encode_pose_stamped(stamp, xyz))
        self.joy_cdr = joy_cdr or (lambda stamp, button: mtm.encode_joy(stamp, [button]))
        self.keys = {role: mtm.ros_key(topic) for role, topic in mtm.mtm_topics().items()}
        self.session = open_session(TransportConfig(router=router))
        self.pos = np.array([0.0, 0.2, -0.3])
        self._moving = threading.Event()
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None

    def station_kwargs(self) -> dict:
        # stale: the device's bound on the age of the last pose; 0.25 s keeps a loaded 2-core test
        # machine's scheduling jitter of the 100 Hz publisher from reading as a stale MTM
        return {"device": "mtm", "options": {"mtm_router": self.router, "mtm_initial_query": 0, "mtm_stale": self.stale}}

    def _put(self, role: str, payload: bytes) -> None:
        import zenoh

        self.session.put(self.keys[role], payload, congestion_control=zenoh.CongestionControl.BLOCK)

    def connect(self, station, timeout: float = 30.0) -> None:
        """Stream poses (at rest) until the station's device has received one: its subscriptions are routed."""
        self._thread = threading.Thread(target=self._stream, name="mtm-operator", daemon=True)
        self._thread.start()
        end = time.monotonic() + timeout
        while not (station.device is not None and station.device.received["pose"] > 0):
            if time.monotonic() > end:
                raise TimeoutError("the station's MTM device received no pose")
            time.sleep(0.01)

    def _stream(self) -> None:
        next_at = time.monotonic()
        while not self._stop.is_set():
            if self._moving.is_set():
                self.pos = self.pos + (self.speed * self.period, 0.0, 0.0)
            self._put("pose", self.pose_cdr(time.time(), tuple(self.pos)))
            next_at += self.period
            self._stop.wait(max(0.0, next_at - time.monotonic()))

    def engage(self) -> float:
        t = time.time()
        self._moving.set()
        self._put("presence", self.joy_cdr(t, 1))
        return t

    def drive(self) -> None:
        """The stream thread keeps the hand moving."""

    def release(self) -> float:
        t = time.time()
        self._put("presence", self.joy_cdr(t, 0))
        self._moving.clear()
        return t

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)
        self.session.close()


OPERATORS = {"joystick": JoystickOperator, "keyboard": KeyboardOperator, "mtm": MTMOperator}


def _human_step_states(states: list[dict], station: str, epoch: int) -> list[dict]:
    """The state published right after each human step of `station`'s lease `epoch` (the actor
    publishes one per human step; republishes while it waits repeat the count and are skipped)."""
    out = []
    for m in states:
        if m["mode"] == "human" and m["station"] == station and m["epoch"] == epoch:
            if not out or m["info"]["human_steps"] > out[-1]["info"]["human_steps"]:
                out.append(m)
    return out


def station_trial(router: str, operator, actor: str, *, prefix: str = "proctor", station_id: str = "st-e2e",
                  steps: int = 60, timeout: float = 30.0) -> dict:
    """One takeover by a person's device through a real `Station` (see the section comment).

    `operator`: a JoystickOperator / KeyboardOperator / MTMOperator (closed here). The supervisor and
    the actor must be running on `router`. Returns what was measured (wall-clock seconds):
    takeover_to_first_step (station's takeover query -> the actor's state after the first human
    step), engage_to_first_step (the operator's engaging input -> same), human_steps, the human
    actions (from the actor's transitions), step_period (median spacing of human steps),
    hold_after_release (release input -> the actor's first `hold` state), hold_after_last_step (the
    last human step -> that state), back_to_agent_after_hold, the station's events and exit code."""
    from common.protocol import Keys
    from common.transport import TransportConfig, open_session
    from services.teleop.main import Station

    K = Keys(prefix)
    tc = TransportConfig(router=router, prefix=prefix)
    with open_session(tc) as session:
        states = _Log(session, K.state(actor), "state")
        batches = _Log(session, K.transitions(actor), "transitions")
        states.wait(lambda m: m["mode"] == "agent", timeout, "the actor in agent mode")
        station = Station(station_id, actor, tc=tc, reengage=0, steps=None, duration=None, wait=timeout, reply_timeout=3.0,
                          **operator.station_kwargs())
        result: dict = {}
        thread = threading.Thread(target=lambda: result.setdefault("exit", station.run()), name="station", daemon=True)
        thread.start()
        try:
            end = time.monotonic() + timeout
            while station.device is None:
                if time.monotonic() > end or not thread.is_alive():
                    raise TimeoutError("the station built no device")
                time.sleep(0.01)
            operator.connect(station, timeout)
            base = states.messages()[-1]["info"]["human_steps"]  # the actor's human steps so far
            t_engage = operator.engage()
            first = states.wait(lambda m: m["mode"] == "human" and m["station"] == station_id
                                and m["info"]["human_steps"] > base, timeout, "the first human step")
            epoch = first["epoch"]
            states.wait(lambda m: m["epoch"] == epoch and m["info"]["human_steps"] - base >= steps,
                        timeout + steps * 0.1, f"{steps} human steps")
            t_release = operator.release()
            hold = states.wait(lambda m: m["mode"] == "hold" and m["epoch"] == epoch, timeout, "hold after release")
            agent = states.wait(lambda m: m["mode"] == "agent" and m["epoch"] > epoch, timeout, "back to the agent")
            n_human = hold["info"]["human_steps"] - base
            rows = _wait_human_rows(batches, n_human, timeout)
        except TimeoutError as exc:
            raise TimeoutError(f"{exc}; station events {[what for _, what in station.events]}") from None
        finally:
            station.stop()
            thread.join(timeout)
            operator.close()
    steps_states = _human_step_states(states.messages(), station_id, epoch)
    sent = np.array([m["sent"] for m in steps_states])
    takeover_at = next(t for t, what in station.events if what == "takeover")
    return {
        "device": operator.device, "exit": result.get("exit"), "epoch": epoch,
        "events": [what for _, what in station.events],
        "takeover_to_first_step": first["sent"] - takeover_at,
        "engage_to_first_step": first["sent"] - t_engage,
        "human_steps": n_human, "actions": rows,
        "step_period": float(np.median(np.diff(sent))) if len(sent) > 2 else float("nan"),
        "deadline": float(hold["info"]["deadline"]),
        "hold_after_release": hold["sent"] - t_release,
        "hold_after_last_step": hold["sent"] - steps_states[-1]["sent"],
        "back_to_agent_after_hold": agent["sent"] - hold["sent"],
    }


def _wait_human_rows(batches: _Log, n: int, timeout: float) -> np.ndarray:
    """The actions of the first `n` human transitions (they may trail the state by a batch latency)."""
    end = time.monotonic() + timeout
    while True:
        msgs = batches.messages()
        rows = [m["action"][m["human"]] for m in msgs if m["human"].any()]
        actions = np.concatenate(rows) if rows else np.zeros((0, 3), np.float32)
        if len(actions) >= n or time.monotonic() > end:
            return actions[:n]
        time.sleep(0.05)


def bench_stations(devices=("joystick", "keyboard", "mtm"), repetitions: int = 3, deadline: float = 0.1,
                   steps: int = 60) -> dict:
    """Per device, `repetitions` trials against a router, supervisor (no oracle) and actor run as
    processes; medians (ms) of takeover -> first human step and of the hold latency."""
    from common.protocol import Keys
    from common.transport import TransportConfig, free_tcp_endpoint, open_session

    prefix, actor = "bench", "bench-actor"
    endpoint = free_tcp_endpoint()
    K = Keys(prefix)
    result = {"bench": "stations", "router": "embedded python router (loopback)", "cpus": os.cpu_count(),
              "task": "active_track", "deadline_ms": 1e3 * deadline, "repetitions": repetitions, "devices": {}}
    with tempfile.TemporaryDirectory(prefix="proctor-bench-") as tmp:
        log_dir = Path(tmp)
        sup_argv = ("supervisor", "--router", endpoint, "--prefix", prefix, "--no-oracle", "--run-dir",
                    str(log_dir / "supervisor"))
        actor_argv = ("actor", "--actor-id", actor, "--router", endpoint, "--prefix", prefix,
                      "--deadline", str(deadline))
        with _processes(("router", "--listen", endpoint), log_dir=log_dir):
            time.sleep(0.5)
            with _processes(sup_argv, actor_argv, log_dir=log_dir), open_session(
                    TransportConfig(router=endpoint, prefix=prefix)) as s:
                _wait_alive(s, K.alive("supervisor", "*"))
                _wait_alive(s, K.alive("actor", actor))
                for device in devices:
                    trials = []
                    for i in range(repetitions):
                        workdir = tempfile.mkdtemp(dir=tmp)
                        kw = {"router": endpoint} if device == "mtm" else {}
                        with redirect_stdout(sys.stderr):  # the station's own lines: stdout stays JSON
                            trials.append(station_trial(endpoint, OPERATORS[device](workdir, **kw), actor,
                                                        prefix=prefix, station_id=f"bench-{device}-{i}", steps=steps))
                    result["devices"][device] = _station_summary(trials)
    return result


def _station_summary(trials: list[dict]) -> dict:
    def med_ms(key):
        return round(1e3 * float(np.median([t[key] for t in trials])), 1)

    return {
        "takeover_to_first_human_step_ms": med_ms("takeover_to_first_step"),
        "engage_input_to_first_human_step_ms": med_ms("engage_to_first_step"),
        "hold_after_release_ms": med_ms("hold_after_release"),
        "hold_after_release_ms_each": [round(1e3 * t["hold_after_release"], 1) for t in trials],
        "hold_after_last_human_step_ms": med_ms("hold_after_last_step"),
        "back_to_agent_after_hold_ms": med_ms("back_to_agent_after_hold"),
        "human_step_period_ms": med_ms("step_period"),
        "human_steps": [int(t["human_steps"]) for t in trials],
        "steps_in_commanded_direction": [int((t["actions"][:, DRIVE_COMPONENT] > 0.05).sum()) for t in trials],
        "hold_reasons": [[e for e in t["events"] if e.startswith("hold")] for t in trials],
    }
