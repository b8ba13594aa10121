"""Run from the repository root: .venv/bin/python results/ablations/reference_metrics.py

Learner metrics of results/active-track/before-one-loop (gail_sac vs ia_sac), mean over seeds at chosen steps."""
import json, glob, numpy as np
recs = {m: [json.load(open(f)) for f in sorted(glob.glob(f"results/active-track/before-one-loop/cells/{m}-b500-s*.json"))]
        for m in ("gail_sac", "ia_sac")}
keys = ("return_mean", "alpha", "policy/entropy", "q/mean", "disc/accuracy", "disc/d_policy", "loss/imitation", "loss/bc")
print("| method | env steps | " + " | ".join(keys) + " |")
for m, rs in recs.items():
    for step in (1000, 1500, 2000, 3000, 5000, 7500, 10000):
        rows = [next(r for r in rec["rows"] if r["env_steps"] == step) for rec in rs]
        cells = []
        for k in keys:
            v = [r[k] for r in rows if k in r]
            cells.append(f"{np.mean(v):.3g}" if v else "–")
        print(f"| {m} | {step} | " + " | ".join(cells) + " |")
for m, rs in recs.items():
    first = [next(r for r in rec["rows"] if r.get("disc_updates", 0) > 0) if m == "gail_sac" else None for rec in rs]
    s160 = [next((r["env_steps"] for r in rec["rows"] if r["return_mean"] >= 160), None) for rec in rs]
    hb = [rec["rows"][-1]["human_buffer"] / (rec["rows"][-1]["human_buffer"] + rec["rows"][-1]["agent_buffer"]) for rec in rs]
    print(m, "steps to 160:", s160, "| R_E share of R at the end: %.3f" % np.mean(hb),
          "| first eval with D trained:", [(f["env_steps"], f["human_buffer"]) for f in first] if first[0] else "-")
