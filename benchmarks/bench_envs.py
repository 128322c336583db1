"""Env steps/s of the project's tasks against raw mpe2 (its own parallel_env), measured in one process.

Columns: raw mpe2, the task, + noise ("w/ N"), + a cheap numpy adversary (the wrapper's cost) and + chi* (a
random 2x64 RMA3C adversary network run by the torch perturber, as MAPPO's env-side "w/ chi*" does).
Prints ratios (machines here are shared and noisy: only ratios measured side by side mean anything).
Actions are pre-sampled, so only env stepping is timed; each configuration is measured in interleaved
rounds and the median round is reported.

    python benchmarks/bench_envs.py [--tasks cn,et] [--steps 5000] [--rounds 5]
"""

from __future__ import annotations

import argparse
import importlib
import statistics
import time

import numpy as np
import torch

from rma3c_ray.algorithms.common.perturbers import chi_star_perturber
from rma3c_ray.algorithms.core import StackedMLP
from rma3c_ray.envs import MPETask, make_env
from rma3c_ray.envs.tasks import get_task
from rma3c_ray.perturbation.torch_perturber import EnvSideChiStar


def _actions(env, n, rng):
    return [{a: rng.dirichlet(np.ones(env.action_space(a).shape[0])).astype(np.float32)
             for a in env.possible_agents} for _ in range(n)]


def steps_per_second(env, actions, seed=0) -> float:
    env.reset(seed=seed)
    t0 = time.perf_counter()
    for act in actions:
        if not env.agents:
            env.reset()
        env.step(act)
    return len(actions) / (time.perf_counter() - t0)


def raw_mpe2(task):
    spec = get_task(task)
    mod = importlib.import_module(f"mpe2.{spec.mpe2_module}")
    return mod.parallel_env(max_cycles=25, continuous_actions=True, **spec.mpe2_kwargs)


def random_chi_star(env, d=0.3) -> EnvSideChiStar:
    """An untrained adversary network of the task's sizes (its cost per step is what a trained one costs)."""
    agents = list(env.possible_agents)
    dims = [env.observation_space(a).shape[0] for a in agents]
    net = StackedMLP(len(dims), max(dims), max(dims), (64, 64), in_dims=dims, out_dims=dims)
    return EnvSideChiStar(chi_star_perturber(net, d), agents)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--tasks", default="cn,cn6,et,ka,pd")
    ap.add_argument("--steps", type=int, default=4000)
    ap.add_argument("--rounds", type=int, default=5)
    args = ap.parse_args()
    torch.set_num_threads(1)  # as in the env runners
    rng = np.random.default_rng(0)
    adversary = lambda agent, o: 0.3 * np.tanh(o)  # noqa: E731  (a cheap stand-in for a network)
    print(f"{'task':5s} {'raw mpe2':>10s} {'task':>10s} {'+noise':>10s} {'+adversary':>11s} {'+chi*':>10s}   "
          f"task/raw  noise/raw  noise/task  adv/task  chi*/task")
    for task in args.tasks.split(","):
        envs = {
            "raw": raw_mpe2(task),
            "task": MPETask(task),
            "noise": make_env(task, perturb="noise"),
            "adv": make_env(task, perturb="adversary", adversary=adversary),
            "chi": make_env(task, perturb="adversary", adversary=random_chi_star(MPETask(task))),
        }
        acts = _actions(envs["task"], args.steps, rng)
        sps = {k: [] for k in envs}
        for _ in range(args.rounds):
            for k, env in envs.items():
                sps[k].append(steps_per_second(env, acts))
        m = {k: statistics.median(v) for k, v in sps.items()}
        print(f"{task:5s} {m['raw']:10.0f} {m['task']:10.0f} {m['noise']:10.0f} {m['adv']:11.0f} {m['chi']:10.0f}   "
              f"{m['task'] / m['raw']:8.2f} {m['noise'] / m['raw']:10.2f} {m['noise'] / m['task']:11.2f} "
              f"{m['adv'] / m['task']:9.2f} {m['chi'] / m['task']:10.2f}")
    print("wrapper overhead on a task = 1 - noise/task (target: < 15% on cn)")


if __name__ == "__main__":
    main()
