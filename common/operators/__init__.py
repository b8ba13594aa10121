"""Scripted operators: the simulated humans of experiments and tests.

Each acts through the task's own action space, from the observation alone (what a station sees),
and its quality is adjustable (noise, reaction delay), since real operators are imperfect.
"""
from common.operators.base import Operator, OperatorQuality

__all__ = ["Operator", "OperatorQuality", "make_operator"]


def make_operator(task: str, quality: OperatorQuality | None = None, seed: int | None = None) -> Operator:
    """The scripted operator for a task name (`active_track` / `gauze_retrieve` or a gymnasium id)."""
    key = task.lower().replace("proctor/", "").replace("-v0", "").replace("-", "_")
    if key in ("active_track", "activetrack"):
        from common.operators.active_track import ActiveTrackOperator

        return ActiveTrackOperator(quality, seed)
    if key in ("gauze_retrieve", "gauzeretrieve"):
        from common.operators.gauze_retrieve import GauzeRetrieveOperator

        return GauzeRetrieveOperator(quality, seed)
    raise ValueError(f"no scripted operator for task {task!r}")
