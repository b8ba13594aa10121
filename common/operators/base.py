"""The scripted-operator interface and its imperfections (noise, reaction delay)."""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class OperatorQuality:
    """How imperfect a scripted operator is.

    noise_std: standard deviation of Gaussian noise added to each action component (action units).
    delay_steps: reaction delay; the operator acts on the observation of `delay_steps` steps ago.
    """

    noise_std: float = 0.0
    delay_steps: int = 0

    def __post_init__(self):
        if self.noise_std < 0 or not np.isfinite(self.noise_std):
            raise ValueError(f"noise_std must be a finite number >= 0, got {self.noise_std}")
        if self.delay_steps < 0:
            raise ValueError(f"delay_steps must be >= 0, got {self.delay_steps}")


class Operator:
    """A simulated human: maps observations to actions in the task's action space [-1, 1]^n.

    Subclasses implement `policy(obs)` (the ideal action) and may override `reset_policy()`.
    `act(obs)` applies the reaction delay and noise of `quality` and clips to [-1, 1].
    """

    def __init__(self, quality: OperatorQuality | None = None, seed: int | None = None):
        self.quality = quality or OperatorQuality()
        self.rng = np.random.default_rng(seed)
        self._history: deque = deque(maxlen=self.quality.delay_steps + 1)

    def reset(self, seed: int | None = None) -> None:
        """Start a new episode (forget the delayed observations)."""
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        self._history.clear()
        self.reset_policy()

    def act(self, obs: np.ndarray) -> np.ndarray:
        self._history.append(np.array(obs, dtype=np.float64, copy=True))
        action = np.asarray(self.policy(self._history[0]), dtype=np.float64)
        if self.quality.noise_std > 0:
            action = action + self.rng.normal(0.0, self.quality.noise_std, size=action.shape)
        return np.clip(action, -1.0, 1.0).astype(np.float32)

    def policy(self, obs: np.ndarray) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def reset_policy(self) -> None:
        """Hook for operators with internal state (e.g. a grasp phase)."""
