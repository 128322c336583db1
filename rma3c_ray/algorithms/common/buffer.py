"""Joint replay buffer: one row per env step with every agent's transition aligned, as MADDPG's centralized
critics need (RLlib's multi-agent episode buffers sample each agent's rows on their own). Saved with
checkpoints."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

FIELDS = ("obs", "actions", "rewards", "next_obs", "terminateds")


class JointReplayBuffer:
    """Ring buffer of joint transitions: obs/next_obs (n, obs_max) TRUE observations (zero padded),
    actions (n, act_dim) soft actions, rewards (n,), terminateds () float (1 = the episode ended in a terminal state;
    0 at time-limit truncation); uniform sampling."""

    def __init__(self, capacity: int, n_agents: int, obs_dim: int, act_dim: int):
        if capacity < 1:
            raise ValueError(f"replay buffer capacity must be >= 1, got {capacity}")
        self.capacity = int(capacity)
        self.shapes = {"obs": (n_agents, obs_dim), "actions": (n_agents, act_dim), "rewards": (n_agents,),
                       "next_obs": (n_agents, obs_dim), "terminateds": ()}
        self.data = {k: np.zeros((self.capacity, *s), np.float32) for k, s in self.shapes.items()}
        self.ptr = 0
        self.size = 0

    def __len__(self) -> int:
        return self.size

    def add(self, batch: dict[str, np.ndarray]) -> None:
        n = len(batch["obs"])
        if n == 0:
            return
        if n > self.capacity:  # keep the newest rows only
            batch = {k: v[-self.capacity:] for k, v in batch.items()}
            n = self.capacity
        idx = (self.ptr + np.arange(n)) % self.capacity
        for k in FIELDS:
            v = np.asarray(batch[k], np.float32)
            if v.shape[1:] != self.shapes[k]:
                raise ValueError(f"buffer field {k}: expected rows of shape {self.shapes[k]}, got {v.shape[1:]}")
            self.data[k][idx] = v
        self.ptr = int((self.ptr + n) % self.capacity)
        self.size = int(min(self.size + n, self.capacity))

    def sample(self, batch_size: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
        idx = rng.integers(0, self.size, batch_size)
        return {k: v[idx] for k, v in self.data.items()}

    # -------------------------------------------------------------- persistence
    def save(self, path: str | os.PathLike) -> None:
        """Write the filled part to ``path`` (.npz, uncompressed); temp file + rename, so it is atomic."""
        path = Path(path)
        tmp = path.with_name(path.name + ".tmp")
        with open(tmp, "wb") as f:
            np.savez(f, ptr=self.ptr, size=self.size, capacity=self.capacity,
                     **{k: v[: self.size] for k, v in self.data.items()})
        os.replace(tmp, path)

    def load(self, path: str | os.PathLike) -> None:
        with np.load(path, allow_pickle=False) as z:
            size, ptr = int(z["size"]), int(z["ptr"])
            if size > self.capacity:
                raise ValueError(f"saved buffer holds {size} rows, more than this buffer's capacity {self.capacity}")
            for k in FIELDS:
                if z[k].shape[1:] != self.shapes[k]:
                    raise ValueError(f"saved buffer field {k} has rows of shape {z[k].shape[1:]}, "
                                     f"this run expects {self.shapes[k]} (checkpoint from another task?)")
                self.data[k][:size] = z[k]
            self.size = size
            self.ptr = ptr % self.capacity
