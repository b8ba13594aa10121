"""`proctor train`: a short single-process run writes its run directory and resumes exactly."""
import json

import numpy as np
import pytest
import torch

from common.train import TrainConfig, run_training


def small(tmp_path, name, **kw):
    base = dict(task="active_track", method="gail_sac", steps=600, seed=3, budget=120, eval_every=150,
                eval_episodes=1, learning_starts=100, checkpoint_every=200, run_dir=str(tmp_path / name),
                learner={"batch_size": 32, "hidden": (32, 32)})
    base.update(kw)
    return TrainConfig(**base)


def strip(rows):
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in rows]


def test_run_writes_run_directory(tmp_path):
    out = run_training(small(tmp_path, "a"), log=lambda *_: None)
    d = tmp_path / "a"
    for name in ("config.json", "metrics.jsonl", "checkpoint.pt", "summary.json", "learning_curve.png"):
        assert (d / name).exists(), name
    rows = [json.loads(line) for line in (d / "metrics.jsonl").read_text().splitlines()]
    assert [r["env_steps"] for r in rows] == [150, 300, 450, 600]
    assert out["complete"] and out["interventions"] <= 120 and out["interventions"] > 0
    assert rows[-1]["human_buffer"] == out["interventions"]
    cfg = json.loads((d / "config.json").read_text())
    assert cfg["eval_episode_steps"] == 200 and cfg["budget"] == 120


def test_interrupted_run_resumes_exactly(tmp_path):
    whole = run_training(small(tmp_path, "whole"), log=lambda *_: None)
    part = run_training(small(tmp_path, "part"), log=lambda *_: None, stop_at=250)
    assert not part["complete"] and 250 <= part["env_steps"] < 600
    resumed = run_training(small(tmp_path, "part"), log=lambda *_: None)
    assert strip(resumed["rows"]) == strip(whole["rows"])
    a = torch.load(tmp_path / "whole" / "checkpoint.pt", weights_only=False)["learner"]
    b = torch.load(tmp_path / "part" / "checkpoint.pt", weights_only=False)["learner"]
    wa, wb = a["actor"], b["actor"]
    for k in wa:
        np.testing.assert_array_equal(np.asarray(wa[k]), np.asarray(wb[k]))


def test_resume_refuses_a_different_config(tmp_path):
    run_training(small(tmp_path, "c"), log=lambda *_: None, stop_at=150)
    with pytest.raises(ValueError, match="different settings"):
        run_training(small(tmp_path, "c", seed=4), log=lambda *_: None)


def test_sac_runs_without_human(tmp_path):
    out = run_training(small(tmp_path, "s", method="sac", steps=300), log=lambda *_: None)
    assert out["interventions"] == 0 and out["budget"] == 0
