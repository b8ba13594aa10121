"""`proctor evaluator`: the Zenoh shell around `EvaluatorCore` (services/evaluator/core.py).

Subscribes to `P/learner/weights` and `P/supervisor/leases` with ring channels of one (the newest
wins; nothing ever waits on us), asks the learner's queryable for the current weights at start,
evaluates each new version it gets, and publishes a `metrics` message on `P/evaluator/metrics`
(reliable, BLOCK) per evaluation. Exits 0 on SIGINT/SIGTERM (an evaluation in progress is
abandoned between episodes), or with `--until-env-steps N` once it has evaluated a version trained
on at least N env steps (the learner's `trained_env_steps`), after waiting up to `--exit-wait` s for
the learner's liveliness token to go, so a finished run's learner always exits first.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import os
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from common.config import Option, add_options, option_values
from common.tasks import TASK_NAMES
from services.evaluator.core import EvaluatorConfig, EvaluatorCore

log = logging.getLogger("proctor.evaluator")


@dataclass
class EvaluatorServiceOptions:
    """What `proctor evaluator` needs beyond EvaluatorConfig: the shell's waits."""

    query_timeout: float = 3.0
    """seconds to wait for the learner's current weights at start"""
    exit_wait: float = 30.0
    """after the last evaluation, wait up to this long for the learner's liveliness token to go (so
    the learner finishes first)"""
    exit_grace: float = 3.0
    """then this many more seconds (the learner process still tears down torch after its token goes;
    `proctor up` expects the learner to exit first)"""


#: the `proctor evaluator` flags derived from EvaluatorConfig (common/config.py)
EVALUATOR_OPTIONS = (
    Option("task", env="PROCTOR_TASK", choices=TASK_NAMES), Option("episodes"), Option("every_env_steps"),
    Option("episode_steps"), Option("seed_base"), Option("min_interval"),
    Option("until_env_steps", env="PROCTOR_STEPS"), Option("run_dir", env="PROCTOR_EVALUATOR_RUN_DIR"), Option("id"),
)
SERVICE_OPTIONS = (Option("query_timeout"), Option("exit_wait"), Option("exit_grace"))


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_options(parser, EvaluatorConfig, EVALUATOR_OPTIONS)
    add_options(parser, EvaluatorServiceOptions, SERVICE_OPTIONS)
    parser.add_argument("--router", help="Zenoh router endpoint (default $PROCTOR_ROUTER or tcp/127.0.0.1:7447)")
    parser.add_argument("--prefix", help="key prefix (default $PROCTOR_PREFIX or proctor)")


def config_from_args(args) -> EvaluatorConfig:
    return EvaluatorConfig(**option_values(args, EVALUATOR_OPTIONS)).resolved()


def run(args, stop: threading.Event | None = None) -> int:
    """Run the evaluator until a signal or --until-env-steps (0); 2 on a bad configuration."""
    import zenoh

    from common.protocol import Keys, ProtocolError, decode, encode
    from common.transport import TransportConfig, install_stop_handlers, open_session

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    try:
        cfg = config_from_args(args)
        core = EvaluatorCore(cfg)
    except ValueError as exc:
        print(f"[evaluator] {exc}", file=sys.stderr)
        return 2
    tc = TransportConfig.from_env(router=args.router, prefix=args.prefix)
    resolved = {"evaluator": dataclasses.asdict(cfg), "transport": {"router": tc.router, "prefix": tc.prefix}}
    print("[evaluator] config " + json.dumps(resolved), flush=True)
    if core.rows:
        print(f"[evaluator] resumed from {core.metrics_path}: {len(core.rows)} rows, last version "
              f"v{core.evaluated_version}" + (f" (cut a torn last line of {core.torn_bytes} bytes)"
                                             if core.torn_bytes else ""), flush=True)
    (Path(cfg.run_dir) / "evaluator_config.json").write_text(json.dumps(resolved, indent=2) + "\n")
    K = Keys(tc.prefix)

    stop = stop or threading.Event()
    restore_signals = install_stop_handlers(stop.set)

    def take(kind: str, payload):
        try:
            return decode(kind, payload)
        except ProtocolError as exc:
            core.reject("protocol", str(exc))
            return None

    try:
        session = open_session(tc)
    except Exception as exc:  # zenoh.ZError: router unreachable
        print(f"[evaluator] {exc}", file=sys.stderr)
        return 1
    from common.tblog import open_log

    tb = open_log(cfg.run_dir)  # TensorBoard event files: one point per evaluation
    code = 0
    with session:
        weights_sub = session.declare_subscriber(K.weights, zenoh.handlers.RingChannel(1))
        leases_sub = session.declare_subscriber(K.leases, zenoh.handlers.RingChannel(1))
        metrics_pub = session.declare_publisher(K.metrics, congestion_control=zenoh.CongestionControl.BLOCK,
                                                reliability=zenoh.Reliability.RELIABLE)
        token = session.liveliness().declare_token(K.alive("evaluator", cfg.id))
        try:
            for reply in session.get(K.weights, timeout=args.query_timeout):  # late joiner: the current weights
                if reply.ok is not None and (msg := take("weights", reply.ok.payload)) is not None:
                    core.on_weights(msg)
            if core.reached():  # restarted after its last evaluation: only the learner's exit is left
                print(f"[evaluator] a version with env_steps >= {cfg.until_env_steps} is evaluated already; "
                      "exiting", flush=True)
                if _wait_for_learner_exit(session, K, args.exit_wait, stop):
                    stop.wait(args.exit_grace)
            while not stop.is_set() and not core.reached():
                while (sample := weights_sub.try_recv()) is not None:
                    if (msg := take("weights", sample.payload)) is not None:
                        core.on_weights(msg)
                while (sample := leases_sub.try_recv()) is not None:
                    if (msg := take("leases", sample.payload)) is not None:
                        core.on_leases(msg)
                row = core.evaluate_latest(time.monotonic(), abort=stop.is_set)
                if row is None:
                    stop.wait(0.05)
                    continue
                metrics_pub.put(encode("metrics", core.metrics_message(row)))
                if tb is not None:
                    tb.evaluation(row)
                print(evaluation_line(row), flush=True)
                if core.reached():
                    print(f"[evaluator] evaluated a version with env_steps >= {cfg.until_env_steps}; exiting",
                          flush=True)
                    if _wait_for_learner_exit(session, K, args.exit_wait, stop):
                        stop.wait(args.exit_grace)
                    break
        finally:
            token.undeclare()
            weights_sub.undeclare()
            leases_sub.undeclare()
            restore_signals()
            if tb is not None:
                tb.close()
    print("[evaluator] stats " + json.dumps(core.stats()), flush=True)
    return code


def evaluation_line(row: dict) -> str:
    """The one line printed per evaluation (`proctor up` shows these on its stdout)."""
    return (f"[evaluator] v{row['policy_version']} env_steps {row['env_steps']} return "
            f"{row['return_mean']:.2f} ± {row['return_std']:.2f} lost {row['camera_losses']} "
            f"success {row['success_rate']:.2f} interventions {row['interventions']} ({row['eval_s']:.1f} s)")


def _wait_for_learner_exit(session, K, timeout: float, stop: threading.Event) -> bool:
    """Wait (bounded) until no learner liveliness token is left; True if there was one to wait for."""
    deadline, waited = time.monotonic() + timeout, False
    while time.monotonic() < deadline and not stop.is_set():
        replies = session.liveliness().get(K.alive("learner", "*"), timeout=1.0)
        if not any(r.ok is not None for r in replies):
            return waited
        waited = True
        stop.wait(0.2)
    return waited


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="proctor evaluator", description=__doc__.splitlines()[0])
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
