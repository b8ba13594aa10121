"""`proctor train` (the serial topology): a short run writes its run directory, follows the paper's
protocol, and an interrupted run resumes exactly (equal digests of replay and weights)."""
import json

import pytest

from proctor.train import TrainConfig, run_training

from train_test_helpers import quiet, small


def strip(rows):
    return [{k: v for k, v in r.items() if k not in ("wall_s", "sent", "eval_s")} for r in rows]


def test_run_writes_run_directory_and_summary(tmp_path):
    out = run_training(small(tmp_path, "a"), log=quiet)
    d = tmp_path / "a"
    for name in ("config.json", "metrics.jsonl", "checkpoint.pt", "summary.json", "learning_curve.png",
                 "interventions.jsonl"):
        assert (d / name).exists(), name
    rows = [json.loads(line) for line in (d / "metrics.jsonl").read_text().splitlines()]
    assert [r["env_steps"] for r in rows] == [150, 300, 450, 600]
    summary = json.loads((d / "summary.json").read_text())
    assert summary["env_steps"] == 600 and summary["complete"]
    assert 0 < summary["human_steps"] <= 120 and summary["budget"] == 120
    assert summary["last_human_env_step"] <= 300  # nothing after the first half
    assert len(summary["replay_sha256"]) == 64 and len(summary["weights_sha256"]) == 64
    assert out["final_return"] == rows[-1]["return_mean"]
    cfg = json.loads((d / "config.json").read_text())
    assert cfg["eval_episode_steps"] == 200 and cfg["budget"] == 120


def test_interrupted_run_resumes_exactly(tmp_path):
    whole = run_training(small(tmp_path, "whole"), log=quiet)
    part = run_training(small(tmp_path, "part"), log=quiet, stop_at=250)
    assert not part["complete"] and 250 <= part["env_steps"] < 600
    resumed = run_training(small(tmp_path, "part"), log=quiet)
    assert strip(resumed["rows"]) == strip(whole["rows"])
    for key in ("replay_sha256", "weights_sha256", "human_steps", "last_human_env_step"):
        assert resumed[key] == whole[key], key


def test_same_seed_same_digests_other_seed_other_digests(tmp_path):
    a = run_training(small(tmp_path, "a", steps=300, eval_every=300), log=quiet)
    b = run_training(small(tmp_path, "b", steps=300, eval_every=300), log=quiet)
    c = run_training(small(tmp_path, "c", steps=300, eval_every=300, seed=4), log=quiet)
    assert a["replay_sha256"] == b["replay_sha256"] and a["weights_sha256"] == b["weights_sha256"]
    assert c["replay_sha256"] != a["replay_sha256"]


def test_resume_refuses_a_different_config(tmp_path):
    run_training(small(tmp_path, "c"), log=quiet, stop_at=150)
    with pytest.raises(ValueError, match="different settings"):
        run_training(small(tmp_path, "c", seed=4), log=quiet)


@pytest.mark.parametrize("stop_at", [150, None], ids=["paused", "complete"])
def test_resume_refuses_a_checkpoint_whose_learner_a_changed_default_made(tmp_path, stop_at):
    """The same flags, but the learner the checkpoint's run resolved is not this code's (a default such
    as the GAIL-SAC form changed since): resuming refuses, and a finished run is not passed off as it."""
    import torch

    run_training(small(tmp_path, "d"), log=quiet, stop_at=stop_at)
    ckpt = tmp_path / "d" / "checkpoint.pt"
    state = torch.load(ckpt, map_location="cpu", weights_only=False)
    state["identity"]["learner"]["q_target_max"] = 1.0  # as if that run's default had been another
    torch.save(state, ckpt)
    with pytest.raises(ValueError, match=r"different settings: \['learner.q_target_max'\]"):
        run_training(small(tmp_path, "d"), log=quiet)


def test_sac_runs_without_human(tmp_path):
    out = run_training(small(tmp_path, "s", method="sac", steps=300, budget=500), log=quiet)
    assert out["interventions"] == 0 and out["budget"] == 0 and out["human_steps"] == 0


def test_gauze_retrieve_starts_with_the_demonstration(tmp_path):
    out = run_training(small(tmp_path, "g", task="gauze_retrieve", steps=400, budget=60, demo_steps=50,
                             eval_every=400, eval_episodes=1), log=quiet)
    assert out["demo_steps"] >= 50  # whole episodes, at least this many steps
    assert 0 < out["human_steps"] <= 60
    assert out["last_human_env_step"] <= 200 + out["demo_steps"]
    import torch

    from common.learner import Learner  # noqa: F401  (the replay holds demo + budgeted human steps)
    rows = out["rows"]
    assert rows[-1]["human_buffer"] == out["demo_steps"] + out["human_steps"]


def test_the_gail_form_flag_reaches_the_learner_of_the_serial_topology():
    from common.config import option_values
    from proctor.cli import build_parser
    from proctor.train import TRAIN_OPTIONS, TrainConfig

    args = build_parser().parse_args(["train", "--method", "gail_sac", "--gail-form", "alpha_cap", "--steps", "10"])
    cfg = TrainConfig(**option_values(args, TRAIN_OPTIONS))
    assert cfg.serial_config().learner == {"gail_form": "alpha_cap"}
    assert TrainConfig(**option_values(build_parser().parse_args(["train"]), TRAIN_OPTIONS)).serial_config().learner == {}


def test_set_overrides_any_learner_field_as_the_distributed_learner_does():
    """`proctor train --set KEY=VALUE` reaches the run's learner (its identity) like `proctor learner
    --set`; an unknown field or an item without `=` is refused by name before anything runs."""
    from proctor.cli import build_parser, train_config_from_args
    from proctor.train import run_identity
    from services.learner.main import add_arguments, config_from_args

    argv = ["--method", "ia_sac", "--set", "q_target_max=100", "--set", "omega=2.5", "--batch-size", "64"]
    cfg = train_config_from_args(build_parser().parse_args(["train", *argv]))
    learner = run_identity(cfg)["learner"]
    assert (learner["q_target_max"], learner["omega"], learner["batch_size"]) == (100, 2.5, 64)
    import argparse

    parser = argparse.ArgumentParser()
    add_arguments(parser)
    service = config_from_args(parser.parse_args(argv))
    assert (service.learner["q_target_max"], service.learner["omega"], service.learner["batch_size"]) == (100, 2.5, 64)
    for bad, named in ((["--set", "q_target_maxx=100"], "q_target_maxx"), (["--set", "q_target_max"], "q_target_max")):
        with pytest.raises(SystemExit) as exc:
            train_config_from_args(build_parser().parse_args(["train", *bad]))
        assert named in str(exc.value)
