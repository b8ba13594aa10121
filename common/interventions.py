"""When the simulated human intervenes: a budget of human steps, spent in the first half of training
with decreasing frequency, in segments that start when the task needs help.

The paper (Section V.C): "the frequency of human intervention is reduced throughout training, and
all the interventions are done in the first half of the training process"; 500 human steps for
ActiveTrack, 1,000 / 1,500 / 2,000 for GauzeRetrieve plus about 200 steps of initial full
demonstration. The protocol, exactly (`InterventionSchedule`, used by `proctor train` and by the
supervisor of `proctor up`):

- the intervention window is env steps `0 <= t < window * total_steps` (the first half);
- by env step t the human may have spent at most `allowance(t)` steps, a curve whose rate falls
  linearly from its peak at t = 0 to zero at the window's end, where it reaches the whole budget;
- a segment *starts* only inside the window and while the steps spent are below the allowance
  (`may_start`); once started it goes on while inside the window and below the whole budget
  (`may_continue`), so it may run past the curve (by one segment: the next start waits until the
  curve has caught up) but never past the budget and never past the window: a segment under way at
  the window's end stops at that step;
- plain SAC gets no interventions and no demonstration (`common.tasks.TaskSpec.budget_for`).

Within that, a segment starts when the task's trigger says the agent needs help, and lasts until
the trigger says the situation is resolved (or the episode ends, or `may_continue` says no).
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np



@dataclass(frozen=True)
class InterventionSchedule:
    """Budget and timing of human interventions over a training run.

    budget: human steps allowed after the initial demonstration.
    total_steps: env steps of the whole run; interventions end at `window * total_steps`.
    demo_steps: initial full demonstration (whole episodes, at least this many steps), not counted
        in `budget`.
    """

    budget: int
    total_steps: int
    demo_steps: int = 0
    window: float = 0.5

    def __post_init__(self):
        if self.budget < 0 or self.demo_steps < 0:
            raise ValueError("budget and demo_steps must be >= 0")
        if self.total_steps <= 0 or not 0 < self.window <= 1:
            raise ValueError("total_steps must be positive and window in (0, 1]")

    @property
    def window_end(self) -> float:
        """The first env step outside the intervention window (`window * total_steps`)."""
        return self.window * self.total_steps

    def in_window(self, step: int) -> bool:
        """Env step `step` (0-based, the step about to be taken) lies inside the intervention window."""
        return step < self.window_end

    def allowance(self, step: int) -> float:
        """Human steps (beyond the demonstration) that may have been spent by env step `step`.

        Rate ∝ (1 − x) on x = step / window-end: frequency falls linearly to zero at the window end,
        where the allowance reaches the whole budget (and stays there; `in_window` ends interventions).
        """
        x = min(max(step, 0) / self.window_end, 1.0)
        return self.budget * (1.0 - (1.0 - x) ** 2)

    def may_start(self, step: int, used: int) -> bool:
        """A new intervention segment may start at env step `step` with `used` steps spent."""
        return self.in_window(step) and used < min(self.budget, self.allowance(step))

    def may_continue(self, step: int, used: int) -> bool:
        """A segment under way may take env step `step`: inside the window and below the budget."""
        return self.in_window(step) and used < self.budget



class ActiveTrackTrigger:
    """The cube is about to leave the view: help until it is near the image centre again."""

    def __init__(self, edge: float = 0.65, recentred: float = 0.15, max_segment: int = 40):
        self.edge, self.recentred, self.max_segment = edge, recentred, max_segment

    def needs_help(self, obs: np.ndarray, episode_step: int) -> bool:
        c_x, c_y = float(obs[7]), float(obs[8])
        return obs[6] < 0.5 or max(abs(c_x), abs(c_y)) > self.edge

    def resolved(self, obs: np.ndarray, segment_steps: int) -> bool:
        return math.hypot(float(obs[7]), float(obs[8])) < self.recentred or segment_steps >= self.max_segment


class GauzeRetrieveTrigger:
    """An episode has reached `patience` steps without a lift (a lift ends it): show the agent the rest.

    `needs_help` looks at the episode's step count alone, not at the grasp or where the tool is.

    The segment lasts until the episode ends (success or time-out) or `max_segment` steps.
    """

    def __init__(self, patience: int = 5, max_segment: int = 50):
        self.patience, self.max_segment = patience, max_segment

    def needs_help(self, obs: np.ndarray, episode_step: int) -> bool:
        return episode_step >= self.patience

    def resolved(self, obs: np.ndarray, segment_steps: int) -> bool:
        return segment_steps >= self.max_segment
