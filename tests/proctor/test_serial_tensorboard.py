"""`proctor train` (proctor/serial.py) writes TensorBoard event files in its run directory: the
evaluation rows, the learner's losses, α and discriminator stats, and the interventions."""
import json

from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from proctor.train import TrainConfig, run_training


def read_scalars(logdir) -> dict[str, list[tuple[int, float]]]:
    acc = EventAccumulator(str(logdir), size_guidance={"scalars": 0})
    acc.Reload()
    return {tag: [(e.step, e.value) for e in acc.Scalars(tag)] for tag in acc.Tags()["scalars"]}


def test_train_run_directory_holds_event_files_with_the_runs_tags_and_steps(tmp_path):
    run_dir = tmp_path / "run"
    cfg = TrainConfig(task="active_track", method="gail_sac", steps=400, seed=3, budget=120, eval_every=200,
                      eval_episodes=1, learning_starts=100, checkpoint_every=200, run_dir=str(run_dir),
                      learner={"batch_size": 32, "hidden": (32, 32)})
    out = run_training(cfg, log=lambda *_: None)
    assert list(run_dir.glob("events.out.tfevents.*")), sorted(p.name for p in run_dir.iterdir())
    s = read_scalars(run_dir)
    rows = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
    assert [step for step, _ in s["eval/return_mean"]] == [r["env_steps"] for r in rows] == [200, 400]
    assert [v for _, v in s["eval/return_mean"]] == [round_f32(r["return_mean"]) for r in rows]
    assert [v for _, v in s["eval/camera_losses"]] == [r["camera_losses"] for r in rows]
    assert "eval/success_rate" in s and "eval/interventions" in s
    # the learner's stats every 100 env steps; its losses once updates have begun (learning_starts 100)
    assert [step for step, _ in s["learner/updates"]] == [100, 200, 300, 400]
    for tag in ("learner/loss/critic", "learner/loss/actor", "learner/alpha", "learner/replay/human"):
        assert [step for step, _ in s[tag]] == [100, 200, 300, 400], tag
    for tag in ("learner/disc/accuracy", "learner/loss/discriminator", "learner/loss/imitation"):
        assert [step for step, _ in s[tag]] == [200, 300, 400], tag  # gail_sac's discriminator, once trained
    assert s["learner/loss/critic"][-1][1] < s["learner/loss/critic"][0][1]  # the critic is learning
    # the interventions: the used budget grows to what the summary says was spent
    used = s["interventions/used"]
    assert used and [v for _, v in used] == sorted(v for _, v in used)
    assert used[-1][1] == out["human_steps"] <= 120
    assert s["interventions/leases"][-1][1] >= 1


def round_f32(x: float) -> float:
    import numpy as np

    return float(np.float32(x))
