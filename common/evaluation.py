"""Policy evaluation shared by both topologies (the evaluator core), and its metrics files.

One definition of the paper's evaluation metrics: a deterministic policy runs `episodes` episodes
of the task on fixed seeds (`EVAL_SEED_BASE + i`, the same at every evaluation, so successive
versions are compared on the same start states), and the result is the mean and standard deviation
of the episode returns, the number of episodes that ended with the camera losing the target
(`info["camera_lost"]`, ActiveTrack) and the fraction that ended in success (`info["is_success"]`,
GauzeRetrieve).
"""
from __future__ import annotations

import json
import os
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

#: first evaluation seed; episode i of every evaluation is reset with seed EVAL_SEED_BASE + i
EVAL_SEED_BASE = 1_000_000


def eval_seeds(episodes: int, base: int = EVAL_SEED_BASE) -> list[int]:
    """The fixed reset seeds of an evaluation of `episodes` episodes."""
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    return [base + i for i in range(episodes)]


def evaluate_policy(env, act: Callable[[np.ndarray], np.ndarray], seeds: Sequence[int],
                    episode_steps: int | None = None, abort: Callable[[], bool] | None = None) -> dict | None:
    """Run `act` (obs -> action, deterministic) for one episode per seed on `env` (unwrapped).

    episode_steps: passed to `reset(options={"episode_steps": ...})` when given (ActiveTrack's
    evaluation episodes are shorter than its training episodes); None keeps the task's own length.
    abort: checked before each episode; when it returns True the evaluation stops and returns None
    (a service shutting down does not finish a long evaluation).
    Returns return_mean, return_std (population std over episodes), episodes, camera_losses and
    success_rate.
    """
    if not len(seeds):
        raise ValueError("at least one evaluation seed is needed")
    returns, lost, success = [], 0, 0
    options = {"episode_steps": episode_steps} if episode_steps else None
    for seed in seeds:
        if abort is not None and abort():
            return None
        obs, _ = env.reset(seed=int(seed), options=options)
        total = 0.0
        while True:
            obs, reward, terminated, truncated, info = env.step(act(obs))
            total += reward
            if terminated or truncated:
                break
        returns.append(total)
        lost += bool(info.get("camera_lost", False))
        success += bool(info.get("is_success", False))
    return {
        "return_mean": float(np.mean(returns)),
        "return_std": float(np.std(returns)),
        "episodes": len(returns),
        "camera_losses": lost,
        "success_rate": success / len(returns),
    }


def read_metrics(path) -> list[dict]:
    """The rows of a metrics JSONL file (a torn last line from a crash ends the list)."""
    path = Path(path)
    if not path.exists():
        return []
    rows = []
    for line in path.read_text().splitlines():
        if line.strip():
            try:
                rows.append(json.loads(line))
            except json.JSONDecodeError:
                break
    return rows


def write_metrics(path, rows: list[dict]) -> None:
    """Rewrite a metrics JSONL file atomically."""
    tmp = Path(path).with_suffix(".tmp")
    tmp.write_text("".join(json.dumps(r) + "\n" for r in rows))
    os.replace(tmp, path)


def run_summary(learner: dict, budget: dict, rows: list[dict]) -> dict:
    """The figures of a run's summary.json that both topologies write, from the learner's
    `summary_fields()`, the supervisor's `budget()` and the evaluator's rows.

    human_steps are the budgeted human steps (the human transitions less the demonstration)."""
    demo = int(budget.get("demo_steps", 0))
    return {
        "env_steps": int(learner["env_steps"]),
        "human_steps": int(learner["human_transitions"]) - demo,
        "demo_steps": demo,
        "last_human_env_step": int(learner["last_human_env_step"]),
        "budget": int(budget["budget"]),
        "final_return": rows[-1]["return_mean"] if rows else None,
        "replay_sha256": learner["replay_sha256"],
        "weights_sha256": learner["weights_sha256"],
        "policy_version": int(learner["policy_version"]),
    }
