"""Reward functions of the ORIGINAL multi-agent particle environments (openai/multiagent-particle-envs),
computed from an mpe2 world state. The paper's numbers use these rewards (docs/algorithms.md, "Environments
and rewards"); mpe2 changed them.

Every function takes the mpe2 ``world`` after ``world.step()`` and returns one float per agent, in the
order of ``world.agents``. Notation: p_i agent positions, l_k landmark positions, |.| the Euclidean norm.

cn  (simple_spread, N agents / N landmarks, ``world.collaborative = True``): the original environment sums
    the per-agent rewards and gives the sum to every agent (shared reward). Per agent the original reward is
    g - c_i with g = -sum_k min_j |p_j - l_k| and c_i = #{j : |p_i - p_j| < size_i + size_j}, which counts
    agent i itself (distance 0). Shared reward per agent per step: N*g - N - 2*C, C = number of colliding
    pairs (i < j).   [mpe2: 0.5*g + 0.5*(-(c_i - 1)), no sharing.]
et  (simple_reference, collaborative): per agent -|goal_a.pos - goal_b.pos|^2 (goal_a = the OTHER agent,
    goal_b = its target landmark); shared: every agent gets -sum_i |goal_a_i - goal_b_i|^2.
    [mpe2: -dist instead of -dist^2, mixed local/global with local_ratio.]
ka  (simple_push): good agent -|p - goal|; adversary min_good |p_g - goal| - |p_adv - goal|.  [same in mpe2]
pd  (simple_adversary): good agents -min_good |p_g - goal| + sum_adv |p_a - goal|; adversary
    -|p_adv - goal|^2.  [mpe2: adversary -|p_adv - goal| (no square).]
"""

from __future__ import annotations

import numpy as np


def _positions(entities) -> np.ndarray:
    return np.array([e.state.p_pos for e in entities], dtype=np.float64)


def cooperative_navigation(world) -> np.ndarray:
    agents = world.agents
    P = _positions(agents)
    L = _positions(world.landmarks)
    # g = -sum over landmarks of the distance to the closest agent
    d_al = np.sqrt(((P[:, None, :] - L[None, :, :]) ** 2).sum(-1))
    g = -d_al.min(axis=0).sum()
    sizes = np.array([a.size for a in agents])
    d_aa = np.sqrt(((P[:, None, :] - P[None, :, :]) ** 2).sum(-1))
    collide = np.array([a.collide for a in agents], dtype=bool)
    hits = (d_aa < sizes[:, None] + sizes[None, :]).sum(axis=1)  # includes self
    per_agent = g - np.where(collide, hits, 0)
    return np.full(len(agents), per_agent.sum())


def exchange_target(world) -> np.ndarray:
    total = 0.0
    for a in world.agents:
        if a._goal_a is None or a._goal_b is None:
            continue
        total -= float(np.sum(np.square(a.goal_a.state.p_pos - a.goal_b.state.p_pos)))
    return np.full(len(world.agents), total)


def _dist(a, b) -> float:
    return float(np.sqrt(np.sum(np.square(a.state.p_pos - b.state.p_pos))))


def keep_away(world) -> np.ndarray:
    good = [a for a in world.agents if not a.adversary]
    out = []
    for a in world.agents:
        if a.adversary:
            out.append(min(_dist(g, g.goal_a) for g in good) - _dist(a, a.goal_a))
        else:
            out.append(-_dist(a, a.goal_a))
    return np.array(out)


def physical_deception(world) -> np.ndarray:
    good = [a for a in world.agents if not a.adversary]
    advs = [a for a in world.agents if a.adversary]
    good_rew = -min(_dist(g, g.goal_a) for g in good) + sum(_dist(a, a.goal_a) for a in advs)
    return np.array(
        [-float(np.sum(np.square(a.state.p_pos - a.goal_a.state.p_pos))) if a.adversary else good_rew
         for a in world.agents]
    )
