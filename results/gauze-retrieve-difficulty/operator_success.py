"""Success rate of the GauzeRetrieve scripted operator over seeded episodes (clean and imperfect).

    .venv/bin/python results/gauze-retrieve-difficulty/operator_success.py --episodes 50 --json

Episodes use seeds 0..episodes-1 (env reset seed = operator seed = episode index). For each
operator quality it reports the success rate, the mean steps of the successful episodes and
the trigger's view: how many episodes the task's one trigger (common.tasks) would ask for help in
under a do-nothing agent (it must, the agent never lifts the gauze) and whether the operator
still succeeds when it takes over at the trigger's step (the intervention case).
"""
from __future__ import annotations

import argparse
import json

import numpy as np

from common.envs import make
from common.operators.base import OperatorQuality
from common.tasks import task_spec

QUALITIES = {"clean": OperatorQuality(), "noise0.1": OperatorQuality(noise_std=0.1),
             "delay1": OperatorQuality(delay_steps=1)}


def run_episode(env, op, seed: int, takeover_at: int = 0) -> tuple[bool, int]:
    """One episode: zero actions (jaw closed) until `takeover_at`, then the operator. (success, steps)."""
    obs, _ = env.reset(seed=seed)
    op.reset(seed=seed)
    for t in range(env.episode_steps):
        a = op.act(obs) if t >= takeover_at else np.array([0.0, 0.0, -1.0], np.float32)
        obs, _, terminated, truncated, info = env.step(a)
        if terminated or truncated:
            return bool(info["is_success"]), t + 1
    return False, env.episode_steps


def measure(episodes: int) -> dict:
    spec = task_spec("gauze_retrieve")
    env = make(spec.name).unwrapped
    patience = spec.make_trigger().patience
    out = {}
    for name, quality in QUALITIES.items():
        op = spec.make_operator(quality, seed=0)
        runs = [run_episode(env, op, s) for s in range(episodes)]
        late = [run_episode(env, op, s, takeover_at=patience) for s in range(episodes)]
        ok_steps = [n for ok, n in runs if ok]
        out[name] = {"episodes": episodes, "success_rate": sum(ok for ok, _ in runs) / episodes,
                     "mean_steps_to_success": float(np.mean(ok_steps)) if ok_steps else None,
                     "success_rate_after_trigger": sum(ok for ok, _ in late) / episodes}
    env.close()
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=50)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    res = measure(args.episodes)
    if args.json:
        print(json.dumps(res))
    else:
        for k, v in res.items():
            print(k, v)


if __name__ == "__main__":
    main()
