"""`proctor bench transport --json`: the distributed system's figures, measured over a real router.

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
  the last command sent (the actor's deadline is part of it; its value is reported beside).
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
from contextlib import contextmanager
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
            procs.append((subprocess.Popen([sys.executable, "-m", "common.cli", *argv], stdout=log, stderr=subprocess.STDOUT,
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

    payloads = _transition_payloads(actor, batches, batch)
    with open_session(TransportConfig(router=endpoint, prefix=prefix)) as s:
        pub = s.declare_publisher(Keys(prefix).transitions(actor), congestion_control=zenoh.CongestionControl.BLOCK,
                                  reliability=zenoh.Reliability.RELIABLE)
        out.put(("ready", actor, 0.0))
        go.wait()
        t0 = time.time()
        for p in payloads:
            pub.put(p)
        out.put(("sent", actor, t0))
        time.sleep(1.0)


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


def bench_transport(actors: int = 2, batches: int = 2000, batch: int = 64, weights_broadcasts: int = 30,
                    takeover_trials: int = 30, deadline: float = 0.1, parts=("ingest", "weights", "takeover")) -> dict:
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
    return result
