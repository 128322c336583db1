"""The best-response trainer's cost per episode at several ``gda_steps`` (the adversary ascent steps per update
round; RMA3C's default, which the trainer used to take, is the paper's 20), against the first in the same run.

A best response trains a fresh RMA3C adversary against a frozen policy (``evaluation.train_best_response``).
With the actors frozen, each GDA step is one adversary step through the frozen actor and critic, so the round's
cost grows with ``gda_steps`` while the environment's does not. Whether fewer steps buy the same strength is a
question for the budget curve (``docs/results/br_budget``: one restart at gda_steps 5 against each seed-0
policy); this measures only the price.

    python benchmarks/bench_best_response.py [--policy docs/results/br_budget/policies/maddpg-cn-s0-8k.policy.pt]
        [--gda-steps 20,5] [--episodes 2000] [--d 0.25 --perturb-scope informative --d-units std]

Prints, per setting, the process CPU seconds of the warm-up (replay filling, no updates) and per 1000 episodes
after it, and the ratio of the latter to the first setting's. CPU time, not wall time: the machines here are
shared, and another job's load inflates the wall time but not this process's CPU time (all its threads count).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parents[1]


def measure(policy: str, gda_steps: int, episodes: int, threat: dict, d: float | None) -> dict:
    from rma3c_ray.orchestration.evaluation import train_best_response
    from rma3c_ray.runs.settings import build_config

    warm = build_config("rma3c", "cn", 0, "none", {}).warmup_episodes()
    marks = {}

    def progress(fam):
        n = int(fam["episodes_lifetime"])
        marks.setdefault("first", (n, time.process_time()))
        if n >= warm and "warm" not in marks:
            marks["warm"] = (n, time.process_time())

    c0 = time.process_time()
    with tempfile.TemporaryDirectory() as tmp:
        train_best_response(policy, str(Path(tmp) / "br"), episodes=episodes, seed=0, d=d, threat=threat or None,
                            settings={"gda_steps": gda_steps}, progress=progress)
    c1 = time.process_time()
    n_warm, c_warm = marks["warm"]
    return {"gda_steps": gda_steps, "warmup_cpu_s": c_warm - c0,
            "cpu_s_per_1000": (c1 - c_warm) / max(1, episodes - n_warm) * 1000, "episodes_after": episodes - n_warm}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--policy", default=str(HERE / "docs/results/br_budget/policies/maddpg-cn-s0-8k.policy.pt"))
    ap.add_argument("--gda-steps", default="20,5")
    ap.add_argument("--episodes", type=int, default=2000)
    ap.add_argument("--d", type=float, default=0.25)
    ap.add_argument("--perturb-scope", default="informative")
    ap.add_argument("--d-units", default="std")
    a = ap.parse_args(argv)
    import ray

    ray.init(num_cpus=1, include_dashboard=False, log_to_driver=False)
    try:
        rows = [measure(a.policy, int(g), a.episodes, {"perturb_scope": a.perturb_scope, "d_units": a.d_units}, a.d)
                for g in a.gda_steps.split(",")]
    finally:
        ray.shutdown()
    base = rows[0]["cpu_s_per_1000"]
    print(f"best-response trainer, {a.episodes} episodes, policy {Path(a.policy).name}")
    print("gda_steps  warm-up CPU s  CPU s / 1000 episodes after it  ratio to the first")
    for r in rows:
        print(f"{r['gda_steps']:>9}  {r['warmup_cpu_s']:>13.1f}  {r['cpu_s_per_1000']:>31.1f}  "
              f"{r['cpu_s_per_1000'] / base:>18.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
