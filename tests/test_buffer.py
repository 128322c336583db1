"""The joint replay buffer's file: next_obs stored by reference where it is another row's obs, lossless to the
bit, smaller, and older files (next_obs whole) still load."""

from __future__ import annotations

import numpy as np
import pytest

from rma3c_ray.algorithms.common.buffer import FIELDS, JointReplayBuffer, link_next_obs, unlink_next_obs

pytestmark = pytest.mark.unit

N_AGENTS, OBS, ACT = 3, 6, 5


def _rollouts(n_envs: int, episodes: int, horizon: int, rng) -> dict:
    """Rows as the env runners append them: n_envs vectorised envs, step by step (row t * n_envs + e)."""
    rows = {k: [] for k in FIELDS}
    for _ in range(episodes):
        traj = rng.normal(size=(horizon + 1, n_envs, N_AGENTS, OBS)).astype(np.float32)
        traj[0, 0, 0, :2] = [-0.0, np.nan]  # a signed zero and a NaN must come back bit for bit
        for t in range(horizon):
            rows["obs"].append(traj[t])
            rows["next_obs"].append(traj[t + 1])
            rows["actions"].append(rng.random((n_envs, N_AGENTS, ACT), dtype=np.float32))
            rows["rewards"].append(rng.normal(size=(n_envs, N_AGENTS)).astype(np.float32))
            rows["terminateds"].append(np.zeros(n_envs, np.float32))
    return {k: np.concatenate(v) for k, v in rows.items()}


def _bits(buf: JointReplayBuffer) -> dict:
    return {k: buf.data[k][:buf.size].view(np.uint32).copy() for k in FIELDS}


@pytest.mark.parametrize("capacity", [10_000, 700])  # 700: the ring wrapped, its seam is stored whole
def test_saved_buffer_round_trips_bit_for_bit_and_is_smaller(tmp_path, capacity):
    rng = np.random.default_rng(0)
    batch = _rollouts(n_envs=4, episodes=10, horizon=25, rng=rng)
    buf = JointReplayBuffer(capacity, N_AGENTS, OBS, ACT)
    for i in range(0, 1000, 100):  # one episode of the 4 envs per add, as a training iteration appends them
        buf.add({k: v[i:i + 100] for k, v in batch.items()})
    buf.save(tmp_path / "b.npz")
    back = JointReplayBuffer(capacity, N_AGENTS, OBS, ACT)
    back.load(tmp_path / "b.npz")
    assert (back.size, back.ptr) == (buf.size, buf.ptr)
    want, got = _bits(buf), _bits(back)
    assert all(np.array_equal(want[k], got[k]) for k in FIELDS)
    with np.load(tmp_path / "b.npz") as z:
        assert int(z["next_obs_stride"]) == 4
        # all rows but each env's last step of each episode (4 per 100 rows), also across the wrapped ring's seam
        assert len(z["next_obs_rest"]) == 4 * buf.size // 100
    plain = tmp_path / "plain.npz"
    np.savez(plain, ptr=buf.ptr, size=buf.size, capacity=buf.capacity,
             **{k: v[:buf.size] for k, v in buf.data.items()})
    assert (tmp_path / "b.npz").stat().st_size < 0.75 * plain.stat().st_size
    old = JointReplayBuffer(capacity, N_AGENTS, OBS, ACT)
    old.load(plain)  # a checkpoint written before next_obs went by reference
    assert all(np.array_equal(want[k], _bits(old)[k]) for k in FIELDS)


def test_links_only_what_is_equal_to_the_bit():
    obs = np.arange(24, dtype=np.float32).reshape(8, 1, 3)
    nxt = np.roll(obs, -2, axis=0).copy()  # stride 2, but the last two rows point past the end
    nxt[3, 0, 1] = np.nextafter(nxt[3, 0, 1], np.float32(np.inf))  # one row differs by one ulp in one coordinate
    stride, linked = link_next_obs(obs, nxt)
    assert stride == 2
    assert linked.tolist() == [True, True, True, False, True, True, False, False]
    assert np.array_equal(unlink_next_obs(obs, stride, linked, nxt[~linked]), nxt)
    rand = np.random.default_rng(1).normal(size=(50, 2, 3)).astype(np.float32)
    stride, linked = link_next_obs(rand, np.random.default_rng(2).normal(size=(50, 2, 3)).astype(np.float32))
    assert stride == 0 and not linked.any()  # nothing to link: stored whole
    with pytest.raises(ValueError, match="damaged"):
        unlink_next_obs(obs, 2, np.ones(8, bool), nxt[:0])  # links past the end
