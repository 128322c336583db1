"""Sampling throughput on cn, measured in one process, reported as ratios.

  raw      mpe2's own parallel_env, uniformly random soft actions, the same number of env copies stepped
           one after the other (no policy at all: the ceiling);
  ours     JointEnvRunner with RMA3C's actors AND adversaries in the loop (every step: adversary forward,
           perturbation, actor forward, Gumbel-softmax, for all agents and copies in one batched call);
  rllib    RLlib's default MultiAgentEnvRunner with its default (PPO) module, shared by the agents, on the
           same task through rma3c_ray.envs.rllib_env.

Targets (issue 3): ours >= 0.7 x raw and >= 2 x rllib.

    python benchmarks/bench_sampling.py [--envs 4] [--steps 4000] [--rounds 3] [--quick]

``--quick``: 400 steps, 1 round: a check that it runs, not a measurement.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import torch


def raw_mpe2(num_envs: int, steps: int) -> float:
    import mpe2.simple_spread_v3 as ss

    envs = [ss.parallel_env(N=3, max_cycles=25, continuous_actions=True) for _ in range(num_envs)]
    rng = np.random.default_rng(0)
    for i, e in enumerate(envs):
        e.reset(seed=i)
    agents = list(envs[0].possible_agents)
    T = steps // num_envs
    acts = rng.dirichlet(np.ones(5), size=(T, num_envs, len(agents))).astype(np.float32)
    t0 = time.perf_counter()
    for t in range(T):
        for k, e in enumerate(envs):
            if not e.agents:
                e.reset()
            e.step({a: acts[t, k, i] for i, a in enumerate(agents)})
    return T * num_envs / (time.perf_counter() - t0)


def ours(num_envs: int, steps: int) -> float:
    from rma3c_ray.algorithms.common.env_runner import JointEnvRunner
    from rma3c_ray.runs.settings import build_config

    cfg = build_config("rma3c", "cn", 0, "none", {"num_envs_per_env_runner": num_envs})
    runner = JointEnvRunner(config=cfg, worker_index=0)
    try:
        runner.sample(num_env_steps=num_envs * 25)  # warm up
        t0 = time.perf_counter()
        out = runner.sample(num_env_steps=steps)
        return out["env_steps"] / (time.perf_counter() - t0)
    finally:
        runner.stop()


def rllib_default(num_envs: int, steps: int) -> float:
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.env.multi_agent_env_runner import MultiAgentEnvRunner

    from rma3c_ray.envs.rllib_env import RLlibMPEEnv

    cfg = (PPOConfig().environment(RLlibMPEEnv, env_config={"task": "cn"})
           .multi_agent(policies={"shared"}, policy_mapping_fn=lambda aid, *a, **k: "shared")
           .env_runners(num_envs_per_env_runner=num_envs, num_env_runners=0))
    runner = MultiAgentEnvRunner(config=cfg)
    runner.sample(num_timesteps=num_envs * 25)
    t0 = time.perf_counter()
    eps = runner.sample(num_timesteps=steps)
    n = sum(e.env_steps() for e in eps)
    return n / (time.perf_counter() - t0)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--envs", type=int, default=4)
    ap.add_argument("--steps", type=int, default=4000)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--quick", action="store_true", help="400 steps, 1 round: check that it runs")
    args = ap.parse_args()
    if args.quick:
        args.steps, args.rounds = 400, 1
    torch.set_num_threads(1)
    res = {"raw": [], "ours": [], "rllib": []}
    for _ in range(args.rounds):
        res["raw"].append(raw_mpe2(args.envs, args.steps))
        res["ours"].append(ours(args.envs, args.steps))
        res["rllib"].append(rllib_default(args.envs, args.steps))
    m = {k: statistics.median(v) for k, v in res.items()}
    print(f"cn, {args.envs} env copies, {args.steps} env steps per measurement, median of {args.rounds} rounds")
    print(f"  raw mpe2 (random actions)      {m['raw']:8.0f} env steps/s")
    print(f"  ours (RMA3C actors+adversaries){m['ours']:8.0f} env steps/s")
    print(f"  RLlib MultiAgentEnvRunner      {m['rllib']:8.0f} env steps/s")
    print(f"  ours / raw   = {m['ours'] / m['raw']:.2f}   (target >= 0.70)")
    print(f"  ours / rllib = {m['ours'] / m['rllib']:.2f}   (target >= 2)")


if __name__ == "__main__":
    main()
