"""Are a run's human transitions the operator's actions on their stored observations?

Usage: .venv/bin/python results/up-vs-train/human_actions_check.py RUN_DIR/learner/learner.pt ...
(the learner checkpoint of a `proctor up` ActiveTrack run with the oracle as the only human; the
oracle's operator has no noise or delay by default, so each stored action should equal
`ActiveTrackOperator().policy(obs)` clipped to [-1, 1]).
"""
import sys

import numpy as np
import torch

from common.operators.active_track import ActiveTrackOperator

op = ActiveTrackOperator()
for path in sys.argv[1:]:
    state = torch.load(path, map_location="cpu", weights_only=False)
    human = state["learner"]["replay"]["human"]
    n = int(human["size"])
    data = {k: np.asarray(v)[:n] for k, v in human["data"].items()}
    predicted = np.clip(np.array([op.policy(o) for o in data["obs"]], dtype=np.float32), -1, 1)
    err = np.abs(predicted - data["action"]).max(axis=1)
    print(f"{path}: {n} human transitions, {np.mean(err < 1e-4):.3f} within 1e-4 of the operator's action "
          f"(median error {np.median(err):.3g}, 90th percentile {np.quantile(err, 0.9):.3g})")
