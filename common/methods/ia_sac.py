"""IA-SAC: SAC plus behaviour cloning of the human's actions (Eq. 9).

The actor loss is SAC's (Eq. 4) plus ω·E_{(s,a)~R_E} ||π(s) − a||², with π(s) = tanh(μ(s)) the
policy's mean action, on a separate batch from R_E (whenever R_E holds data). Everything else is
SAC's update (common/methods/sac.py).
"""
from __future__ import annotations

import torch

from common.methods.sac import SAC


def bc_loss(pi_det: torch.Tensor, action_e: torch.Tensor, omega: float) -> torch.Tensor:
    """ω · mean_b ||π(s_b) − a_b||² over an R_E batch (Eq. 9, squared L2 summed over action dims)."""
    return omega * (pi_det - action_e).square().sum(-1).mean()


class IASAC(SAC):
    """IA-SAC's gradient step: SAC's, with the BC term of Eq. 9 in the actor loss."""

    def imitation_batch(self):
        return self.sample("human") if len(self.learner.replay.human) else None  # its own batch from R_E

    def imitation_loss(self, obs, a_pi, mean, human):
        pi_e = self.actor.deterministic(human["obs"])  # π(s) = tanh(μ(s))
        loss_bc = bc_loss(pi_e, human["action"], self.cfg.omega)  # ω E_{R_E} ||π(s) − a^E||²   Eq. 9
        return loss_bc, {"loss/bc": loss_bc}
