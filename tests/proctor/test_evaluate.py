"""`proctor eval`: the policy of a finished or interrupted `proctor train` run and of `proctor up`'s learner
checkpoint, scored as the mean action (reproducing the run's own evaluation) and sampled."""
import json

import numpy as np
import pytest

from common.envs import make
from common.learner import Policy
from proctor.cli import main as cli_main
from proctor.evaluate import (CheckpointError, evaluate, final_policy_figure, final_policy_scores,
                              find_checkpoint, load_policy)
from proctor.train import run_training
from services.learner.core import LearnerService, LearnerServiceConfig

from train_test_helpers import quiet, small

pytestmark = pytest.mark.timeout(300)


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("eval")
    out = run_training(small(tmp, "done", eval_episodes=2), log=quiet)
    return tmp / "done", out


def test_finished_run_keeps_its_final_policy_and_eval_reproduces_its_last_evaluation(finished):
    run_dir, out = finished
    loaded = load_policy(run_dir)
    assert loaded["task"] == "active_track" and loaded["env_steps"] == 600
    assert loaded["policy_version"] == out["rows"][-1]["policy_version"]
    assert (loaded["eval_episodes"], loaded["eval_episode_steps"]) == (2, 200)  # the run's own protocol
    result = evaluate(loaded, modes=["deterministic"])
    last = out["rows"][-1]
    assert result["episodes"] == 2
    assert result["deterministic"]["return_mean"] == pytest.approx(last["return_mean"])
    assert result["deterministic"]["camera_losses"] == last["camera_losses"]


def test_sampled_mode_differs_from_the_mean_action_and_repeats_with_its_seed(finished):
    loaded = load_policy(finished[0])
    a = evaluate(loaded, episodes=2, seed=5)
    b = evaluate(loaded, episodes=2, modes=["sampled"], seed=5)
    assert a["sampled"] == b["sampled"]
    assert a["sampled"]["return_mean"] != a["deterministic"]["return_mean"]


def test_run_in_progress_is_read_from_its_learner_state(tmp_path):
    cfg = small(tmp_path, "part", eval_episodes=2)
    out = run_training(cfg, log=quiet, stop_at=300)
    assert not out["complete"]
    loaded = load_policy(tmp_path / "part" / "checkpoint.pt")
    assert 300 <= loaded["env_steps"] < 600 and loaded["policy_version"] > 0
    policy = Policy.from_weights(loaded["weights"])
    obs, _ = make("active_track").unwrapped.reset(seed=0)
    assert policy.act(obs, deterministic=True).shape == (3,)


def test_up_learner_checkpoint_is_read(tmp_path):
    spec_env = make("gauze_retrieve").unwrapped
    obs_dim, act_dim = spec_env.observation_space.shape[0], spec_env.action_space.shape[0]
    service = LearnerService(LearnerServiceConfig(task="gauze_retrieve", method="ia_sac", steps=1_000,
                                                  learner={"batch_size": 32, "hidden": (32, 32)}), obs_dim, act_dim)
    run_dir = tmp_path / "up-gauze_retrieve"
    (run_dir / "learner").mkdir(parents=True)
    service.checkpoint(run_dir / "learner" / "learner.pt")
    loaded = load_policy(run_dir)
    assert loaded["task"] == "gauze_retrieve" and loaded["env_steps"] == 0
    assert set(loaded["weights"]) == set(service.learner.weights())
    for k, v in service.learner.weights().items():
        np.testing.assert_array_equal(loaded["weights"][k], v)
    result = evaluate(loaded, episodes=1, episode_steps=5)
    assert result["deterministic"]["episodes"] == 1 and result["sampled"]["episodes"] == 1


def test_cli_prints_json_for_both_modes(finished, capsys):
    assert cli_main(["eval", str(finished[0]), "--episodes", "1"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["episodes"] == 1 and set(out) >= {"deterministic", "sampled", "policy_version", "env_steps"}


@pytest.mark.parametrize("content", [None, b"not a checkpoint", "dir"])
def test_a_path_without_a_policy_is_a_clear_error(tmp_path, capsys, content):
    path = tmp_path / "x.pt"
    if content == "dir":
        path = tmp_path / "empty"
        path.mkdir()
    elif content is not None:
        path.write_bytes(content)
    with pytest.raises(CheckpointError):
        load_policy(path)
    assert cli_main(["eval", str(path)]) == 2
    assert "[eval]" in capsys.readouterr().err


def test_unknown_mode_is_rejected(finished, capsys):
    assert cli_main(["eval", str(finished[0]), "--modes", "greedy"]) == 2
    assert "modes must be among" in capsys.readouterr().err


def test_find_checkpoint_prefers_the_train_checkpoint(finished):
    assert find_checkpoint(finished[0]).name == "checkpoint.pt"


def test_final_policy_scores_for_a_cell_record(finished, tmp_path):
    run_dir, out = finished
    scores = final_policy_scores(run_dir)
    assert "source" not in scores and scores["episodes"] == 2
    assert scores["deterministic"]["return_mean"] == pytest.approx(out["rows"][-1]["return_mean"])
    said = []
    assert final_policy_scores(tmp_path, log=said.append) is None and "no final policy" in said[0]


def test_final_policy_figure_over_the_cells_that_kept_a_policy():
    def rec(det, sam):
        return {"final_policy": {"deterministic": {"success_rate": det}, "sampled": {"success_rate": sam}}}
    assert final_policy_figure([{"final_policy": None}, {}]) == "—"
    assert final_policy_figure([rec(0.0, 0.8), rec(1.0, 1.0), {}], "success_rate") == "0.50 / 0.90 (2)"
