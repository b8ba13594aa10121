"""Run from the repository root: .venv/bin/python results/ablations/saturation_probe.py [checkpoint.pt ...]

Hypothesis 3 of notes.md, measured on learner checkpoints of `proctor train`: how saturated are the
operator's actions in R_E, the policy's sampled actions ã on R_E / R_A states, and how does D score
them (with and without clipping the actions to ±0.95, what `d_open_interval` does), and how does
D score uniform random actions on the same states (does D tell human from agent by the state)?
"""
import sys

import numpy as np
import torch

from common.learner import Learner

paths = sys.argv[1:] or ["runs/ablations/paper-active_track-s0/checkpoint.pt"]
for path in paths:
    state = torch.load(path, map_location="cpu", weights_only=False)
    ls = state["run"]["learner"]["learner"]
    learner = Learner.from_state_dict(ls)
    env_steps = state["run"]["actor"]["plain"]["env_steps"]
    rows = {}
    for name, buf in (("R_E", learner.replay.human), ("R_A", learner.replay.agent)):
        n = len(buf)
        obs = torch.from_numpy(buf.data["obs"][:n].copy())
        act = torch.from_numpy(buf.data["action"][:n].copy())
        gen = torch.Generator().manual_seed(0)
        with torch.no_grad():
            a_pi = learner.actor.sample(obs, torch.randn(n, learner.act_dim, generator=gen))[0]
            d_data = torch.sigmoid(learner.disc(obs, act))
            d_pi = torch.sigmoid(learner.disc(obs, a_pi))
            d_pi_clip = torch.sigmoid(learner.disc(obs, a_pi.clamp(-0.95, 0.95)))
            d_data_clip = torch.sigmoid(learner.disc(obs, act.clamp(-0.95, 0.95)))
            a_rand = torch.rand(n, learner.act_dim, generator=gen) * 2 - 1
            d_rand = torch.sigmoid(learner.disc(obs, a_rand))
        rows[name] = dict(n=n, stored_saturated=float((act.abs() > 0.99).float().mean()),
                          policy_saturated=float((a_pi.abs() > 0.99).float().mean()),
                          D_stored=float(d_data.mean()), D_stored_clipped=float(d_data_clip.mean()),
                          D_policy=float(d_pi.mean()), D_policy_clipped=float(d_pi_clip.mean()),
                          D_random=float(d_rand.mean()))
    print(f"{path} (env step {env_steps}, updates {learner.updates}, alpha {learner.log_alpha.exp().item():.3f})")
    print("| states | n | stored actions within 0.01 of ±1 | policy ã within 0.01 of ±1 | D(stored a) | "
          "D(stored a clipped ±0.95) | D(ã) | D(ã clipped ±0.95) | D(uniform random a) |")
    print("|---|---|---|---|---|---|---|---|---|")
    for name, r in rows.items():
        print(f"| {name} | {r['n']} | {r['stored_saturated']:.3f} | {r['policy_saturated']:.3f} | {r['D_stored']:.3f} | "
              f"{r['D_stored_clipped']:.3f} | {r['D_policy']:.3f} | {r['D_policy_clipped']:.3f} | {r['D_random']:.3f} |")
