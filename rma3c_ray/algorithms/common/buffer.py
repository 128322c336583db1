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
        """Write the filled part to ``path`` (.npz, next_obs by reference: see the module doc); temp file +
        rename, so it is atomic."""
        path = Path(path)
        tmp = path.with_name(path.name + ".tmp")
        n = self.size
        obs, nxt = self.data["obs"][:n], self.data["next_obs"][:n]
        stride, linked = link_next_obs(obs, nxt)
        with open(tmp, "wb") as f:
            np.savez(f, ptr=self.ptr, size=self.size, capacity=self.capacity, next_obs_stride=stride,
                     next_obs_linked=linked, next_obs_rest=nxt[~linked],
                     **{k: v[:n] for k, v in self.data.items() if k != "next_obs"})
        os.replace(tmp, path)

    def load(self, path: str | os.PathLike) -> None:
        with np.load(path, allow_pickle=False) as z:
            size, ptr = int(z["size"]), int(z["ptr"])
            if size > self.capacity:
                raise ValueError(f"saved buffer holds {size} rows, more than this buffer's capacity {self.capacity}")
            fields = {k: z[k] for k in FIELDS if k != "next_obs"}
            # older checkpoints hold next_obs whole
            fields["next_obs"] = z["next_obs"] if "next_obs" in z.files else unlink_next_obs(
                fields["obs"], int(z["next_obs_stride"]), z["next_obs_linked"], z["next_obs_rest"])
            for k in FIELDS:
                if fields[k].shape[1:] != self.shapes[k]:
                    raise ValueError(f"saved buffer field {k} has rows of shape {fields[k].shape[1:]}, "
                                     f"this run expects {self.shapes[k]} (checkpoint from another task?)")
                self.data[k][:size] = fields[k]
            self.size = size
            self.ptr = ptr % self.capacity


def link_next_obs(obs: np.ndarray, nxt: np.ndarray, max_stride: int = 64,
                  probe: int = 4096) -> tuple[int, np.ndarray]:
    """(stride, linked): ``linked[i]`` says that ``nxt[i]`` is bit for bit ``obs[i + stride]``; the stride is
    the one that links most of the first ``probe`` rows (0 links nothing)."""
    n = len(obs)
    row = int(np.prod(obs.shape[1:]))
    bits_o = np.ascontiguousarray(obs).reshape(n, row).view(np.uint32)
    bits_n = np.ascontiguousarray(nxt).reshape(n, row).view(np.uint32)
    best, best_hits = 0, 0
    for k in range(1, min(max_stride, n - 1) + 1):
        m = min(probe, n - k)
        hits = int(np.all(bits_n[:m] == bits_o[k:k + m], axis=1).sum())
        if hits > best_hits:
            best, best_hits = k, hits
    linked = np.zeros(n, bool)
    if best:
        linked[:n - best] = np.all(bits_n[:n - best] == bits_o[best:], axis=1)
    return best, linked


def unlink_next_obs(obs: np.ndarray, stride: int, linked: np.ndarray, rest: np.ndarray) -> np.ndarray:
    """The inverse of ``link_next_obs``: next_obs from obs, the links and the rows stored whole."""
    linked = np.asarray(linked, bool)
    if linked.shape != (len(obs),) or len(rest) != int((~linked).sum()) or (linked.any() and stride < 1):
        raise ValueError("saved buffer: its next_obs links do not match its rows (a damaged checkpoint?)")
    nxt = np.empty_like(obs)
    idx = np.flatnonzero(linked)
    if len(idx) and idx[-1] + stride >= len(obs):
        raise ValueError("saved buffer: a next_obs link points past its rows (a damaged checkpoint?)")
    nxt[idx] = obs[idx + stride]
    nxt[~linked] = rest
    return nxt
