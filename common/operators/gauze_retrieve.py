"""Scripted operator for `proctor/GauzeRetrieve-v0`: approach, grasp, lift, from the observation alone.

It reads the tool tip position, the jaw angle, the gauze position and gauze - tip (all in cm; see
`common.envs.gauze_retrieve`) and goes through four phases, with hysteresis so that action noise
does not make it flip between them:

- approach: jaw open, move to a hover point 7 mm above the gauze centre, straight over it;
- descend: once aligned in x and the jaw is open, lower the tip to 1 mm below the gauze centre or
  to the lowest height the env allows (back to approach if x drifts by more than 3 mm);
- close: close the jaw and hold still until the jaw angle stops shrinking (the jaw has squeezed
  the gauze); an empty close (jaw angle ~0) means a miss: back to approach;
- lift: keep the jaw closed and lift at full speed; if the gauze stays behind (it is more than
  3 mm below the tip) the grasp slipped: back to approach.

Moves are proportional, 0.5 of the remaining error per step (saturating at 1 cm), slower than a
dead-beat step but stable under a one-step reaction delay. The lift needs no phase of its own for
SurRoL's 4.5 cm lift height: the jaw stays closed and the tip rises 1 cm a step.

Measured (50 episodes, seeds 0-49; results/gauze-retrieve-difficulty/README.md, `before/` and `after/`) on
the SurRoL-sized task: 100 % success with no noise (15.0 steps on average), 96 % with noise_std 0.1,
100 % with a one-step delay; the same when it takes over at the task trigger's step 5 (100 / 96 /
100 %). On the task before it was made SurRoL-sized (2.5 cm lift): 100 % (12.7 steps), 94 %, 100 %.
"""
from __future__ import annotations

import numpy as np

from common.operators.base import Operator, OperatorQuality

#: Observation indices (see common.envs.gauze_retrieve).
TIP = slice(0, 3)
JAW = 6
GAUZE = slice(7, 10)
REL = slice(13, 16)

HOVER_ABOVE = 0.7  # cm above the gauze centre while aligning
GRASP_BELOW = 0.1  # cm: tip this far below the gauze centre when closing
ALIGN_IN = 0.1  # cm: |x error| to start descending
ALIGN_OUT = 0.3  # cm: |x error| that aborts a descent
DEPTH_TOL = 0.05  # cm: close when the tip is this close to the grasp height
DESCEND_OVERSHOOT = 1.0  # cm
JAW_OPEN_MIN = 0.6  # rad: the jaw counts as open
JAW_EMPTY = 0.05  # rad: closed on nothing
JAW_SETTLED = 0.01  # rad: a smaller change per step means the jaw has stopped on the gauze
SLIP = 0.3  # cm: gauze this far below the tip while lifting = slipped
CM_PER_ACTION = 2.0  # cm error per unit action: gain 0.5, stable with a 1-step reaction delay
TIP_Z_MIN = 0.05  # cm: the lowest tip height the env allows


class GauzeRetrieveOperator(Operator):
    """See the module docstring."""

    def __init__(self, quality: OperatorQuality | None = None, seed: int | None = None):
        super().__init__(quality, seed)
        self.reset_policy()

    def reset_policy(self) -> None:
        self.phase = "approach"
        self._last_jaw = None

    def policy(self, obs: np.ndarray) -> np.ndarray:
        obs = np.asarray(obs, dtype=np.float64)
        tip, gauze, rel = obs[TIP], obs[GAUZE], obs[REL]
        jaw = float(obs[JAW])
        last_jaw, self._last_jaw = self._last_jaw, jaw
        ex = float(rel[0])

        if self.phase == "descend" and abs(ex) > ALIGN_OUT:
            self.phase = "approach"
        if self.phase == "approach" and abs(ex) < ALIGN_IN and jaw >= JAW_OPEN_MIN:
            self.phase = "descend"
        grasp_z = max(float(gauze[2]) - GRASP_BELOW, TIP_Z_MIN)
        if self.phase == "descend" and tip[2] - grasp_z < DEPTH_TOL:
            self.phase = "close"
        if self.phase == "close":
            if jaw < JAW_EMPTY:
                self.phase = "approach"
            elif last_jaw is not None and jaw < JAW_OPEN_MIN and last_jaw - jaw < JAW_SETTLED:
                self.phase = "lift"
        if self.phase == "lift" and float(rel[2]) < -SLIP:
            self.phase = "approach"

        if self.phase == "approach":
            return self._move(ex, float(gauze[2]) + HOVER_ABOVE - float(tip[2]), 1.0)
        if self.phase == "descend":  # aim below the grasp height: the env's floor clip stops the tip
            return self._move(ex, grasp_z - DESCEND_OVERSHOOT - float(tip[2]), 1.0)
        if self.phase == "close":
            return np.array([0.0, 0.0, -1.0])
        return np.array([0.0, 1.0, -1.0])  # lift

    @staticmethod
    def _move(ex_cm: float, ez_cm: float, jaw: float) -> np.ndarray:
        return np.array([
            np.clip(ex_cm / CM_PER_ACTION, -1.0, 1.0),
            np.clip(ez_cm / CM_PER_ACTION, -1.0, 1.0),
            jaw,
        ])
