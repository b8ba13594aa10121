"""What makes two cells the same run, and the commit a cell records (proctor/cells.py)."""
from proctor.cells import run_identity, up_vs_train_config
from proctor.train import TrainConfig


def test_identity_ignores_the_run_directory_and_resolves_the_tasks_defaults():
    a = TrainConfig(task="active_track", method="ia_sac", seed=1, steps=10_000, run_dir="x")
    b = TrainConfig(task="active_track", method="ia_sac", seed=1, steps=10_000, budget=500, eval_every=100,
                    eval_episodes=5, run_dir="y")
    assert run_identity(a) == run_identity(b)
    assert run_identity(a) != run_identity(TrainConfig(task="active_track", method="ia_sac", seed=2, steps=10_000))
    assert run_identity(a) != run_identity(TrainConfig(task="active_track", method="ia_sac", seed=1, steps=10_000,
                                                       budget=400))


def test_up_vs_train_config_is_what_its_train_topology_runs():
    cfg = up_vs_train_config({"topology": "train", "method": "hi_sac", "seed": 2, "task": "active_track",
                              "steps": 10_000})
    assert (cfg.method, cfg.seed, cfg.steps, cfg.learner) == ("hi_sac", 2, 10_000, {})


def test_the_recorded_commit_names_the_checkout_the_code_came_from():
    import subprocess
    from pathlib import Path

    import proctor.cells as cells_module

    here = Path(cells_module.__file__).resolve().parent
    head = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, cwd=here).stdout.strip()
    commit = cells_module.git_commit()
    assert commit.split("-")[0] == head
    dirty = subprocess.run(["git", "diff", "--quiet", "HEAD", "--", "*.py"], cwd=here).returncode != 0
    assert commit.endswith("-dirty") == dirty
