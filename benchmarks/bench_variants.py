"""What RMA3C's robust variants (issue #14) cost per learner round, as ratios to the paper's rule in the same
process: paper settings on cn (3 agents, obs 18, 5 actions, batch 1024, 2x64 hidden, 20 GDA steps), one thread,
thread CPU time, rounds of every variant interleaved, per-repetition medians of the ratio (shared, noisy
machines).

    python benchmarks/bench_variants.py [--rounds 7] [--gda-steps 20] [--batch 1024]
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch

from rma3c_ray.algorithms.core import JointNets
from rma3c_ray.algorithms.core.runtime import tune_malloc
from rma3c_ray.algorithms.core.update import make_optimizers
from rma3c_ray.algorithms.rma3c.robust import RobustRMA3CUpdate
from rma3c_ray.algorithms.rma3c.update_rule import RMA3CUpdate

VARIANTS = {  # name: (rule, settings); the first is the baseline
    "paper": (RMA3CUpdate, {}),
    "anchor 0.5": (RobustRMA3CUpdate, {"clean_anchor": 0.5}),
    "anchor + smooth 5": (RobustRMA3CUpdate, {"clean_anchor": 0.5, "smooth_weight": 5.0}),
    "anchor + smooth 5, pgd 3": (RobustRMA3CUpdate, {"clean_anchor": 0.5, "smooth_weight": 5.0,
                                                     "smooth_pgd_steps": 3}),
    "saturation 0.1": (RobustRMA3CUpdate, {"saturation_weight": 0.1}),
    "critic pgd 3": (RobustRMA3CUpdate, {"critic_pgd_steps": 3}),
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=7)
    ap.add_argument("--gda-steps", type=int, default=20)
    ap.add_argument("--batch", type=int, default=1024)
    args = ap.parse_args()
    torch.set_num_threads(1)
    tune_malloc()
    n, obs, act, B = 3, 18, 5, args.batch
    g = torch.Generator().manual_seed(0)
    batch = {"obs": torch.randn(B, n, obs, generator=g), "next_obs": torch.randn(B, n, obs, generator=g),
             "actions": torch.softmax(torch.randn(B, n, act, generator=g), -1),
             "rewards": torch.randn(B, n, generator=g), "dones": torch.zeros(B)}
    setups = {}
    for name, (cls, kw) in VARIANTS.items():
        torch.manual_seed(0)
        nets = JointNets([obs] * n, act, hidden=(64, 64), adversary=True)
        setups[name] = (cls(gda_steps=args.gda_steps, **kw), nets, make_optimizers(nets))
    times = {name: [] for name in VARIANTS}
    for rep in range(args.rounds + 1):  # the first repetition warms up
        for name, (rule, nets, opts) in setups.items():
            t0 = time.thread_time()
            rule.round(nets, opts, batch, generator=torch.Generator().manual_seed(rep))
            if rep:
                times[name].append(time.thread_time() - t0)
    base = times["paper"]
    print(f"{'variant':28s} {'ms/round':>9s} {'x paper':>8s}")
    for name, ts in times.items():
        ratio = statistics.median(t / b for t, b in zip(ts, base))
        print(f"{name:28s} {1e3 * statistics.median(ts):9.1f} {ratio:8.2f}")


if __name__ == "__main__":
    main()
