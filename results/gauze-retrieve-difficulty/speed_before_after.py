"""Env speed before and after issue 11 under the same load, interleaved: random actions, resets included;
wall-clock and this process's CPU time (the machine is shared, so CPU time is the env's own cost).

    .venv/bin/python results/gauze-retrieve-difficulty/speed_before_after.py --before-rev 6ddf242
"""
import argparse
import json
import subprocess
import time

import numpy as np

from random_exploration import load_module  # same directory


def bench(mod, steps, seed=0):
    env = mod.GauzeRetrieveEnv()
    acts = np.random.default_rng(seed).uniform(-1, 1, (steps, 3)).astype(np.float32)
    env.reset(seed=seed)
    w0, c0 = time.perf_counter(), time.process_time()
    for a in acts:
        _, _, term, trunc, _ = env.step(a)
        if term or trunc:
            env.reset()
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    env.close()
    return {"steps_per_s_wall": steps / wall, "steps_per_s_cpu": steps / cpu}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--before-rev", required=True)
    ap.add_argument("--steps", type=int, default=10000)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    src = subprocess.run(["git", "show", f"{args.before_rev}:common/envs/gauze_retrieve.py"], check=True,
                         capture_output=True, text=True).stdout
    old = load_module(src, "gauze_retrieve_before")
    import common.envs.gauze_retrieve as new

    runs = {"before": [], "after": []}
    for _ in range(args.repeats):
        for name, mod in (("before", old), ("after", new)):
            runs[name].append(bench(mod, args.steps))
    summary = {k: {m: float(np.median([r[m] for r in v])) for m in v[0]} for k, v in runs.items()}
    print(json.dumps({"median": summary, "runs": runs, "before_rev": args.before_rev}))


if __name__ == "__main__":
    main()
