"""HI-SAC: SAC on R = R_A ∪ R_E, the human's actions written over the agent's (Eq. 8), nothing else.

The human's takeover happens where actions are taken (`ActorCore.tick` in services/actor/core.py):
a human-flagged transition carries a^E and goes to R_E. The learner then trains plain SAC
(common/methods/sac.py: Eq. 2-4, Eq. 11's critic on all of R) on both buffers; it has no term of its
own. (Plain SAC differs only in what it accepts: `Learner.ingest` refuses human transitions for it.)
"""
from __future__ import annotations

from common.methods.sac import SAC


class HISAC(SAC):
    """HI-SAC's gradient step: SAC's, on batches that include R_E's human transitions."""
