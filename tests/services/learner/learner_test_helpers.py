"""Helpers of the learner tests (importable because conftest.py puts this directory on sys.path)."""
import zlib

import numpy as np

OBS_DIM, ACT_DIM = 10, 3  # active_track
SMALL = {"batch_size": 32, "hidden": (32, 32)}


def make_batch(actor: str, seq: int, n: int = 8, human=False, version: int = 0, sent: float | None = None,
               obs_dim: int = OBS_DIM, rng_seed: int | None = None) -> dict:
    """The fields of a valid `transitions` message (also what decode() returns)."""
    rng = np.random.default_rng(rng_seed if rng_seed is not None else zlib.crc32(f"{actor}/{seq}".encode()))
    return {
        "actor": actor, "seq": seq, "sent": float(seq) + 0.5 if sent is None else sent,
        "obs": rng.standard_normal((n, obs_dim)).astype(np.float32),
        "action": rng.uniform(-1, 1, (n, ACT_DIM)).astype(np.float32),
        "reward": rng.standard_normal(n).astype(np.float32),
        "next_obs": rng.standard_normal((n, obs_dim)).astype(np.float32),
        "terminated": np.zeros(n, bool), "truncated": np.zeros(n, bool),
        "human": np.broadcast_to(np.asarray(human, bool), (n,)).copy(),
        "policy_version": np.full(n, version, np.int64),
    }
