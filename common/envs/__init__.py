"""Simulated dVRK tasks, registered with gymnasium on import.

- `proctor/ActiveTrack-v0`: the ECM keeps a moving red cube centred in its camera image.
- `proctor/GauzeRetrieve-v0`: a PSM grasps a gauze and lifts it (the paper's modified task).
"""
import gymnasium as gym

TASKS = {
    "active_track": "proctor/ActiveTrack-v0",
    "gauze_retrieve": "proctor/GauzeRetrieve-v0",
}


def _register() -> None:
    registry = gym.envs.registration.registry
    if "proctor/ActiveTrack-v0" not in registry:
        gym.register(
            id="proctor/ActiveTrack-v0",
            entry_point="common.envs.active_track:ActiveTrackEnv",
            max_episode_steps=None,
        )
    if "proctor/GauzeRetrieve-v0" not in registry:
        gym.register(
            id="proctor/GauzeRetrieve-v0",
            entry_point="common.envs.gauze_retrieve:GauzeRetrieveEnv",
            max_episode_steps=None,
        )


def task_id(task: str) -> str:
    """Gymnasium id for a short task name (`active_track`) or an id itself."""
    if task in TASKS.values():
        return task
    try:
        return TASKS[task]
    except KeyError:
        raise ValueError(f"unknown task {task!r}; choose from {sorted(TASKS)}") from None


def make(task: str, **kwargs):
    """gymnasium.make for a Proctor task by short name or id."""
    return gym.make(task_id(task), **kwargs)


_register()
