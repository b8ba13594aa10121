"""SAC alone: evaluation success per 1,000 env steps on the task before issue 11 (the 3 seeds of
results/gauze-retrieve/before-one-loop) and on this one (sac-s*.metrics.jsonl here); writes sac_table.md.

    .venv/bin/python results/gauze-retrieve-difficulty/compare_sac.py
"""
from __future__ import annotations

import glob
import json
import os

HERE = os.path.dirname(os.path.abspath(__file__))
OLD = os.path.join(HERE, "..", "gauze-retrieve", "before-one-loop", "cells", "sac-b0-s{}.json")


def old_curves() -> dict[str, dict[int, float]]:
    out = {}
    for seed in range(3):
        with open(OLD.format(seed)) as f:
            rows = json.load(f)["rows"]
        out[f"before s{seed}"] = {int(r["env_steps"]): float(r["success_rate"]) for r in rows}
    return out


def new_curves() -> dict[str, dict[int, float]]:
    out = {}
    for path in sorted(glob.glob(os.path.join(HERE, "sac-s*.metrics.jsonl"))):
        seed = os.path.basename(path).split(".")[0].split("-")[1]
        with open(path) as f:
            rows = [json.loads(line) for line in f if line.strip()]
        out[f"now {seed}"] = {int(r["env_steps"]): float(r["success_rate"]) for r in rows if "success_rate" in r}
    return out


def table(curves: dict[str, dict[int, float]]) -> str:
    names = list(curves)
    steps = sorted({s for c in curves.values() for s in c})
    lines = ["| env steps | " + " | ".join(names) + " |", "|---" * (len(names) + 1) + "|"]
    for s in steps:
        lines.append(f"| {s} | " + " | ".join(f"{curves[n][s]:.2f}" if s in curves[n] else "" for n in names) + " |")
    best = ["best"] + [f"{max(c.values()):.2f}" if c else "" for c in curves.values()]
    lines.append("| " + " | ".join(best) + " |")
    return "\n".join(lines) + "\n"


def main() -> None:
    curves = {**old_curves(), **new_curves()}
    text = ("# SAC alone on GauzeRetrieve: evaluation success rate (100 episodes every 1,000 steps)\n\n"
            "before: results/gauze-retrieve/before-one-loop (task before issue 11); now: this task, "
            "`proctor train --task gauze_retrieve --method sac --steps 40000 --seed S`.\n\n" + table(curves))
    with open(os.path.join(HERE, "sac_table.md"), "w") as f:
        f.write(text)
    print(text)


if __name__ == "__main__":
    main()
