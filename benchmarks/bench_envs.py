"""Env steps/s of the project's tasks against raw mpe2 (its own parallel_env), measured in one process.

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

from rma3c_ray.envs import MPETask, make_env
from rma3c_ray.envs.tasks import get_task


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


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--tasks", default="cn,cn6,et,ka,pd")
    ap.add_argument("--steps", type=int, default=4000)
    ap.add_argument("--rounds", type=int, default=5)
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    adversary = lambda agent, o: 0.3 * np.tanh(o)  # noqa: E731  (a cheap stand-in for a network)
    print(f"{'task':5s} {'raw mpe2':>10s} {'task':>10s} {'+noise':>10s} {'+adversary':>11s}   "
          f"task/raw  noise/raw  noise/task  adv/task")
    for task in args.tasks.split(","):
        envs = {
            "raw": raw_mpe2(task),
            "task": MPETask(task),
            "noise": make_env(task, perturb="noise"),
            "adv": make_env(task, perturb="adversary", adversary=adversary),
        }
        acts = _actions(envs["task"], args.steps, rng)
        sps = {k: [] for k in envs}
        for _ in range(args.rounds):
            for k, env in envs.items():
                sps[k].append(steps_per_second(env, acts))
        m = {k: statistics.median(v) for k, v in sps.items()}
        print(f"{task:5s} {m['raw']:10.0f} {m['task']:10.0f} {m['noise']:10.0f} {m['adv']:11.0f}   "
              f"{m['task'] / m['raw']:8.2f} {m['noise'] / m['raw']:10.2f} {m['noise'] / m['task']:11.2f} "
              f"{m['adv'] / m['task']:9.2f}")
    print("wrapper overhead on a task = 1 - noise/task (target: < 15% on cn)")


if __name__ == "__main__":
    main()
