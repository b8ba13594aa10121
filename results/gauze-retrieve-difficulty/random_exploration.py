"""How often uniform random actions (SAC's warm-up, its only source of a first reward) succeed, on this
GauzeRetrieve and on the task before issue 11 (its module from git), same seeds and actions.

    .venv/bin/python results/gauze-retrieve-difficulty/random_exploration.py --episodes 400 --before-rev 6ddf242

Reports per task: episodes, successes, episodes with a grasp (the constraint held at some step), and
the highest gauze lift seen (cm).
"""
from __future__ import annotations

import argparse
import importlib.util
import json
import subprocess
import tempfile

import numpy as np


def load_module(source: str, name: str):
    with tempfile.NamedTemporaryFile("w", suffix=".py", delete=False) as f:
        f.write(source)
    spec = importlib.util.spec_from_file_location(name, f.name)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def explore(mod, episodes: int, seed: int = 0) -> dict:
    env = mod.GauzeRetrieveEnv()
    rng = np.random.default_rng(seed)
    successes = grasps = 0
    top = 0.0
    for ep in range(episodes):
        env.reset(seed=10_000 + ep)
        grasped = False
        for _ in range(env.episode_steps):
            _, _, term, trunc, info = env.step(rng.uniform(-1, 1, 3).astype(np.float32))
            grasped |= info["grasped"]
            top = max(top, info["gauze_height"])
            if term or trunc:
                break
        successes += bool(info["is_success"])
        grasps += grasped
    env.close()
    return {"episodes": episodes, "successes": successes, "grasp_episodes": grasps, "max_lift_cm": 100 * top,
            "lift_height_cm": 100 * mod.LIFT_HEIGHT}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=400)
    ap.add_argument("--before-rev", required=True, help="git revision of the task before issue 11")
    args = ap.parse_args()
    old_src = subprocess.run(["git", "show", f"{args.before_rev}:common/envs/gauze_retrieve.py"],
                             check=True, capture_output=True, text=True).stdout
    import common.envs.gauze_retrieve as new

    out = {"before": explore(load_module(old_src, "gauze_retrieve_before"), args.episodes),
           "after": explore(new, args.episodes), "before_rev": args.before_rev}
    print(json.dumps(out))


if __name__ == "__main__":
    main()
