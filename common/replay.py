"""Replay storage: a numpy ring buffer and the agent/human pair R_A, R_E of Algorithm 1.

`ReplayBuffer` stores transitions in preallocated numpy arrays, one per field in `FIELDS` (the
fields a gradient step reads are column views of one packed float32 matrix, so a training batch is
one gather), and overwrites the oldest once full. `DualReplay` holds R_A (agent) and R_E (human):
`add()` routes each transition to exactly one of them by its `human` flag, and `sample()` draws
uniformly, with replacement, from R = R_A ∪ R_E ("all"), from R_E ("human") or from R_A ("agent").

Input validation lives in `common.learner.validate_batch`; the buffers trust their input.
"""
from __future__ import annotations

import hashlib
from collections.abc import Mapping, Sequence

import numpy as np

SOURCES = ("all", "human", "agent")


# The fields a gradient step reads are stored side by side in one float32 row, in this order, so
# that sampling them is one gather ("packed" below); terminated is stored there as 0.0 / 1.0.
PACKED_FIELDS = ("obs", "action", "reward", "next_obs", "terminated")


def field_specs(obs_dim: int, act_dim: int) -> dict[str, tuple[tuple[int, ...], np.dtype]]:
    """Per-transition shape and storage dtype of every stored field."""
    return {
        "obs": ((obs_dim,), np.dtype(np.float32)),
        "action": ((act_dim,), np.dtype(np.float32)),
        "reward": ((), np.dtype(np.float32)),
        "next_obs": ((obs_dim,), np.dtype(np.float32)),
        "terminated": ((), np.dtype(np.float32)),  # 0.0 / 1.0, part of the packed row
        "truncated": ((), np.dtype(np.bool_)),
        "human": ((), np.dtype(np.bool_)),
        "policy_version": ((), np.dtype(np.int64)),
        "actor_id": ((), np.dtype(np.int64)),  # -1 when the sender gave none
        "seq": ((), np.dtype(np.int64)),  # -1 when the sender gave none
    }


FIELDS = tuple(field_specs(1, 1))

#: The fields a transition's digest covers, in this order: what the transition *is*, not who sent it
#: (actor_id and seq are transport bookkeeping and differ between topologies).
DIGEST_FIELDS = ("obs", "action", "reward", "next_obs", "terminated", "truncated", "human", "policy_version")
#: The digest of an empty replay.
EMPTY_DIGEST = bytes(32)


def chain_digest(digest: bytes, batch: Mapping[str, np.ndarray], specs) -> bytes:
    """`digest` extended by each transition of `batch` in order: d <- sha256(d || transition bytes).

    Chained per transition, so the result depends only on the transitions and their order, not on
    how they were cut into batches; 32 bytes of state, so it goes into a checkpoint as it is.
    """
    n = len(batch["reward"])
    if n == 0:
        return digest
    cols = [np.ascontiguousarray(np.asarray(batch[k], dtype=specs[k][1]).reshape(n, -1)).view(np.uint8)
            for k in DIGEST_FIELDS]
    for row in np.concatenate(cols, axis=1):
        digest = hashlib.sha256(digest + row.tobytes()).digest()
    return digest


def packed_slices(obs_dim: int, act_dim: int) -> dict[str, slice]:
    """Column slice of each PACKED_FIELDS field within a packed row."""
    out, start = {}, 0
    for k in PACKED_FIELDS:
        width = {"obs": obs_dim, "action": act_dim, "next_obs": obs_dim}.get(k, 1)
        out[k] = slice(start, start + width)
        start += width
    return out
OPTIONAL_FIELDS = ("actor_id", "seq")


class ReplayBuffer:
    """Fixed-capacity FIFO ring of transitions stored as numpy arrays."""

    def __init__(self, capacity: int, obs_dim: int, act_dim: int):
        if capacity < 1:
            raise ValueError(f"capacity must be >= 1, got {capacity}")
        self.capacity, self.obs_dim, self.act_dim = int(capacity), int(obs_dim), int(act_dim)
        self.specs = field_specs(obs_dim, act_dim)
        self.packed_slices = packed_slices(obs_dim, act_dim)
        width = self.packed_slices["terminated"].stop
        self.packed = np.zeros((self.capacity, width), np.float32)
        self.data = {}  # field -> array; the packed fields are column views of self.packed
        for k, (shape, dtype) in self.specs.items():
            if k in self.packed_slices:
                view = self.packed[:, self.packed_slices[k]]
                self.data[k] = view if shape else view[:, 0]
            else:
                self.data[k] = np.zeros((self.capacity, *shape), dtype)
        self.pos = 0  # next slot to write
        self.size = 0

    def __len__(self) -> int:
        return self.size

    def add(self, batch: Mapping[str, np.ndarray]) -> None:
        """Append N transitions (arrays with leading dim N); missing optional fields become -1."""
        n = len(batch["reward"])
        if n == 0:
            return
        start = max(0, n - self.capacity)  # more than capacity: only the newest fit
        idx = (self.pos + np.arange(n - start)) % self.capacity
        for k in self.specs:
            if k in batch:
                self.data[k][idx] = batch[k][start:]
            else:
                self.data[k][idx] = -1
        self.pos = int((self.pos + n - start) % self.capacity)
        self.size = min(self.capacity, self.size + n - start)

    def gather(self, idx: np.ndarray, keys: Sequence[str], out: Mapping[str, np.ndarray] | None = None):
        """Rows `idx` of each field in `keys`, written into `out` (preallocated) if given."""
        if out is None:
            return {k: self.data[k][idx] for k in keys}
        for k in keys:
            np.take(self.data[k], idx, axis=0, out=out[k])
        return out

    def gather_packed(self, idx: np.ndarray, out: np.ndarray) -> None:
        """Rows `idx` of the packed training fields into `out` [len(idx), width]."""
        np.take(self.packed, idx, axis=0, out=out)

    def state_dict(self) -> dict:
        """Filled rows of every field (copies) plus the ring position; numpy arrays only."""
        return {
            "capacity": self.capacity,
            "pos": self.pos,
            "size": self.size,
            "data": {k: v[: self.size].copy() for k, v in self.data.items()},
        }

    def load_state_dict(self, state: Mapping) -> None:
        """Restore `state_dict()` output; the capacity and field shapes must match."""
        if int(state["capacity"]) != self.capacity:
            raise ValueError(f"replay capacity mismatch: checkpoint {state['capacity']}, buffer {self.capacity}")
        size, pos = int(state["size"]), int(state["pos"])
        data = {k: np.asarray(state["data"][k]) for k in self.specs}
        for k, (shape, dtype) in self.specs.items():
            if data[k].shape != (size, *shape):
                raise ValueError(f"replay field {k!r}: shape {data[k].shape}, expected {(size, *shape)}")
        for k in self.specs:
            self.data[k][:size] = data[k]  # rows >= size are never read before being written
        self.size, self.pos = size, pos


class DualReplay:
    """R_A (agent transitions) and R_E (human transitions); R = R_A ∪ R_E is sampled as one pool."""

    def __init__(self, capacity: int, obs_dim: int, act_dim: int, human_capacity: int | None = None):
        self.agent = ReplayBuffer(capacity, obs_dim, act_dim)
        self.human = ReplayBuffer(human_capacity or capacity, obs_dim, act_dim)
        self.digest = EMPTY_DIGEST
        """chained SHA-256 of every transition added, in insertion order, across R_A and R_E
        (`chain_digest`); `summary.json`'s `replay_sha256` is its hex"""

    def __len__(self) -> int:
        return len(self.agent) + len(self.human)

    def add(self, batch: Mapping[str, np.ndarray]) -> None:
        """Route each transition to R_E if batch['human'] is true, else to R_A."""
        human = np.asarray(batch["human"], dtype=bool)
        self.digest = chain_digest(self.digest, batch, self.agent.specs)
        for buf, mask in ((self.human, human), (self.agent, ~human)):
            if mask.any():
                buf.add({k: v[mask] for k, v in batch.items()})

    def size(self, source: str = "all") -> int:
        if source == "all":
            return len(self)
        if source == "human":
            return len(self.human)
        if source == "agent":
            return len(self.agent)
        raise ValueError(f"source must be one of {SOURCES}, got {source!r}")

    def sample(
        self,
        batch_size: int,
        rng: np.random.Generator,
        source: str = "all",
        keys: Sequence[str] = FIELDS,
        out: Mapping[str, np.ndarray] | None = None,
    ) -> dict[str, np.ndarray]:
        """`batch_size` transitions drawn uniformly with replacement from `source`.

        For "all", each stored transition is equally likely whichever buffer holds it; the rows come
        back grouped (R_A draws first, then R_E), which no loss depends on.
        """
        n = self.size(source)
        if n == 0:
            raise ValueError(f"cannot sample from empty replay source {source!r}")
        if source == "human":
            return self.human.gather(rng.integers(0, n, size=batch_size), keys, out)
        if source == "agent":
            return self.agent.gather(rng.integers(0, n, size=batch_size), keys, out)
        n_agent = len(self.agent)
        idx = rng.integers(0, n, size=batch_size)
        is_agent = idx < n_agent
        idx_a, idx_e = idx[is_agent], idx[~is_agent] - n_agent
        k = len(idx_a)
        if out is None:
            out = {key: np.empty((batch_size, *self.agent.specs[key][0]), self.agent.specs[key][1]) for key in keys}
        self.agent.gather(idx_a, keys, {key: out[key][:k] for key in keys})
        self.human.gather(idx_e, keys, {key: out[key][k:] for key in keys})
        return dict(out)

    def sample_packed(self, batch_size: int, rng: np.random.Generator, source: str, out: np.ndarray) -> None:
        """Like `sample`, for the packed training fields only, into out [batch_size, width].

        Draws the same indices as `sample` would with the same generator state.
        """
        n = self.size(source)
        if n == 0:
            raise ValueError(f"cannot sample from empty replay source {source!r}")
        idx = rng.integers(0, n, size=batch_size)
        if source == "human":
            return self.human.gather_packed(idx, out)
        if source == "agent":
            return self.agent.gather_packed(idx, out)
        n_agent = len(self.agent)
        is_agent = idx < n_agent
        idx_a, idx_e = idx[is_agent], idx[~is_agent] - n_agent
        k = len(idx_a)
        self.agent.gather_packed(idx_a, out[:k])
        self.human.gather_packed(idx_e, out[k:])

    def state_dict(self) -> dict:
        return {"agent": self.agent.state_dict(), "human": self.human.state_dict(),
                "digest": np.frombuffer(self.digest, np.uint8).copy()}

    def load_state_dict(self, state: Mapping) -> None:
        self.agent.load_state_dict(state["agent"])
        self.human.load_state_dict(state["human"])
        # a checkpoint from before digests existed: the digest restarts (documented, not silent)
        digest = state.get("digest")
        self.digest = EMPTY_DIGEST if digest is None else np.asarray(digest, np.uint8).tobytes()
