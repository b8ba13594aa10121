"""End-to-end sanity check of the learning core: SAC on gymnasium Pendulum-v1.

One environment step, one `ingest`, one `update` per step (after `learning_starts` uniform-random
steps), then the deterministic policy is evaluated over `eval_episodes` episodes. Pendulum's torque
box is [-2, 2]; the learner works in [-1, 1], so actions are scaled by 2 at the env boundary.

    .venv/bin/python -m proctor.pendulum_check --steps 15000 --seed 0
"""
from __future__ import annotations

import argparse
import json
import time

import gymnasium as gym
import numpy as np

from common.learner import Learner, LearnerConfig, Policy


def evaluate(policy: Policy, episodes: int = 10, seed: int = 10_000) -> list[float]:
    """Undiscounted returns of the deterministic policy over `episodes` seeded episodes."""
    env = gym.make("Pendulum-v1")
    scale = float(env.action_space.high[0])
    returns = []
    for ep in range(episodes):
        obs, _ = env.reset(seed=seed + ep)
        total, done = 0.0, False
        while not done:
            obs, r, term, trunc, _ = env.step(scale * policy.act(obs, deterministic=True))
            total += float(r)
            done = term or trunc
        returns.append(total)
    env.close()
    return returns


def run(steps: int = 15_000, seed: int = 0, learning_starts: int = 1000, eval_episodes: int = 10,
        eval_every: int | None = None, torch_threads: int = 1) -> dict:
    """Train SAC for `steps` env steps; returns the final evaluation (and a curve if eval_every)."""
    env = gym.make("Pendulum-v1")
    scale = float(env.action_space.high[0])
    obs_dim, act_dim = env.observation_space.shape[0], env.action_space.shape[0]
    cfg = LearnerConfig(method="sac", learning_starts=learning_starts, seed=seed, torch_threads=torch_threads,
                        buffer_capacity=max(steps, 1))
    learner = Learner(obs_dim, act_dim, cfg)
    rng = np.random.default_rng(seed)
    policy = Policy(obs_dim, act_dim, cfg.hidden, seed=seed)
    curve = []
    t0 = time.perf_counter()
    obs, _ = env.reset(seed=seed)
    for t in range(1, steps + 1):
        if t <= learning_starts:
            action = rng.uniform(-1.0, 1.0, size=act_dim).astype(np.float32)
        else:
            action = learner.act(obs)
        next_obs, reward, terminated, truncated, _ = env.step(scale * action)
        learner.ingest({
            "obs": obs[None], "action": action[None], "reward": np.array([reward], np.float32),
            "next_obs": next_obs[None], "terminated": np.array([terminated]),
            "truncated": np.array([truncated]), "human": np.array([False]),
            "policy_version": np.array([learner.policy_version]),
        })
        learner.update(1)
        obs = next_obs
        if terminated or truncated:
            obs, _ = env.reset()
        if eval_every and t % eval_every == 0:
            policy.load_weights(learner.weights())
            curve.append({"step": t, "mean_return": float(np.mean(evaluate(policy, 3)))})
    train_s = time.perf_counter() - t0
    policy.load_weights(learner.weights())
    returns = evaluate(policy, eval_episodes)
    m = learner.metrics()
    return {
        "steps": steps,
        "seed": seed,
        "learning_starts": learning_starts,
        "updates": m["updates"],
        "eval_episodes": eval_episodes,
        "mean_return": float(np.mean(returns)),
        "std_return": float(np.std(returns)),
        "returns": returns,
        "train_seconds": round(train_s, 1),
        "final_alpha": m["alpha"],
        "curve": curve,
    }


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--steps", type=int, default=15_000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--learning-starts", type=int, default=1000)
    p.add_argument("--eval-every", type=int, default=None, help="also evaluate (3 episodes) every N steps")
    args = p.parse_args(argv)
    print(json.dumps(run(args.steps, args.seed, args.learning_starts, eval_every=args.eval_every), indent=2))


if __name__ == "__main__":
    main()
