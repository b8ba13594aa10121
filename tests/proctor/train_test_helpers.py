"""A short `proctor train` run with small networks, for the tests of the serial topology and of `proctor eval`."""
from proctor.train import TrainConfig


def small(tmp_path, name, **kw) -> TrainConfig:
    base = dict(task="active_track", method="gail_sac", steps=600, seed=3, budget=120, eval_every=150,
                eval_episodes=1, learning_starts=100, checkpoint_every=200, run_dir=str(tmp_path / name),
                learner={"batch_size": 32, "hidden": (32, 32)})
    base.update(kw)
    return TrainConfig(**base)


def quiet(*_):
    pass
