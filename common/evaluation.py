"""Policy evaluation shared by `proctor train` (common/train.py) and the evaluator service.

One definition of the paper's evaluation metrics: a deterministic policy runs `episodes` episodes
of the task on fixed seeds (`EVAL_SEED_BASE + i`, the same at every evaluation, so successive
versions are compared on the same start states), and the result is the mean and standard deviation
of the episode returns, the number of episodes that ended with the camera losing the target
(`info["camera_lost"]`, ActiveTrack) and the fraction that ended in success (`info["is_success"]`,
GauzeRetrieve).
"""
from __future__ import annotations

from collections.abc import Callable, Sequence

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
