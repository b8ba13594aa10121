"""`proctor demo`: the scripted operators drive both simulated tasks; a report of what they did."""
from __future__ import annotations

import time

import numpy as np


def run_operator_episodes(task: str, episodes: int, seed: int) -> list[dict]:
    """Run the task's scripted operator for some episodes; one summary dict per episode."""
    from common.envs import make
    from common.operators import make_operator

    env = make(task).unwrapped
    op = make_operator(task, seed=seed)
    out = []
    for ep in range(episodes):
        obs, info = env.reset(seed=seed + ep)
        op.reset()
        total, n, t0 = 0.0, 0, time.perf_counter()
        while True:
            obs, reward, terminated, truncated, info = env.step(op.act(obs))
            total, n = total + reward, n + 1
            if terminated or truncated:
                break
        out.append(
            {
                "episode": ep,
                "steps": n,
                "return": total,
                "camera_lost": bool(info.get("camera_lost", False)),
                "success": bool(info.get("is_success", False)),
                "seconds": time.perf_counter() - t0,
            }
        )
    env.close()
    return out


def run_demo(episodes: int = 3, seed: int = 0) -> int:
    for task in ("active_track", "gauze_retrieve"):
        rows = run_operator_episodes(task, episodes, seed)
        print(f"== {task}: scripted operator, {episodes} episodes")
        for r in rows:
            print(
                f"  episode {r['episode']}: {r['steps']} steps, return {r['return']:.1f}, "
                f"camera lost {r['camera_lost']}, success {r['success']}, {r['steps'] / r['seconds']:.0f} steps/s"
            )
        returns = [r["return"] for r in rows]
        print(f"  mean return {np.mean(returns):.1f} ± {np.std(returns):.1f}")
    return 0
