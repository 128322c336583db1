"""End-to-end training throughput per algorithm at the paper's settings on cn (local Ray, 1 env runner
in-process). The replay family (MADDPG, M3DDPG, RMA3C: 4 env copies) fills its warm-up (25,600 steps) and then
trains for ``--steps`` more env steps (one update round per 100 env steps); MAPPO (on-policy: 8 env copies,
3200 env steps per iteration) learns from its first iteration and trains for ``--steps`` env steps. The
training env steps/s are reported, with the ratio to sampling alone measured in the same run (so 1.0 =
learning is free): the warm-up for the replay family, the sampling phase of each iteration for MAPPO.

    python benchmarks/bench_train.py [--steps 20000] [--algos maddpg,m3ddpg,rma3c,mappo] [--quick]
                                     [--precision fp32,bf16]

``--precision fp32,bf16``: each algorithm whose learner takes the setting (the registry's ``precisions``) is
measured once per precision, one after the other in this process, and the bf16 / fp32 speed-up is printed.

``--quick``: a small check that every algorithm runs (warm-up 1024, 2000 steps); its numbers mean little.
"""

from __future__ import annotations

import argparse
import time

QUICK_OFF_POLICY = {"warmup_steps": 1024}
QUICK_ON_POLICY = {"steps_per_iteration": 500}


def _until(algo, steps: int) -> tuple[float, float]:
    """Train ``steps`` more env steps; (env steps/s end to end, env steps/s of the sampling phases alone)."""
    start, t0, sample_s = algo.counters["env_steps"], time.perf_counter(), 0.0
    while algo.counters["env_steps"] - start < steps:
        fam = algo.train()["family"]
        if fam.get("sample_steps_per_s"):
            sample_s += fam["env_steps"] / fam["sample_steps_per_s"]
    n = algo.counters["env_steps"] - start
    return n / (time.perf_counter() - t0), n / sample_s if sample_s > 0 else float("nan")


def measure(name: str, steps: int, quick: bool, precision: str = "fp32") -> tuple:
    from rma3c_ray.algorithms import get_algorithm
    from rma3c_ray.runs.settings import build_config

    spec = get_algorithm(name)
    settings = dict({} if not quick else QUICK_ON_POLICY if spec.on_policy else QUICK_OFF_POLICY)
    if precision != "fp32":
        settings["precision"] = precision
    algo = build_config(name, "cn", 0, "none", settings).build_algo()
    try:
        if spec.on_policy:  # no warm-up: sampling alone is the sampling phase of the training iterations
            sps, sampling = _until(algo, steps)
        else:  # the warm-up samples without learning
            t0 = time.perf_counter()
            while len(algo.buffer) < algo.config.warmup_steps:
                algo.train()
            sampling = algo.counters["env_steps"] / (time.perf_counter() - t0)
            sps, _ = _until(algo, steps)
        return name, precision, sampling, sps, algo.counters["updates"]
    finally:
        algo.stop()


def main():
    import ray

    from rma3c_ray.algorithms import ALGORITHMS

    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=None, help="env steps of training (default 20000; --quick 2000)")
    ap.add_argument("--algos", default=",".join(ALGORITHMS))
    ap.add_argument("--quick", action="store_true", help="small settings: check that it runs, not a measurement")
    ap.add_argument("--precision", default="fp32", help="comma list of learner precisions: fp32 or fp32,bf16")
    args = ap.parse_args()
    precisions = args.precision.split(",")
    from rma3c_ray.algorithms import get_algorithm

    runs = [(name, p) for name in args.algos.split(",") for p in precisions
            if p in get_algorithm(name).precisions]
    steps = args.steps or (2000 if args.quick else 20000)
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, configure_logging=False)
    try:
        rows = [measure(name, steps, args.quick, p) for name, p in runs]
    finally:
        ray.shutdown()
    print(f"cn, {'QUICK settings' if args.quick else 'paper settings'}, {steps} env steps of training "
          f"(after the warm-up for the replay family)")
    print(f"{'algo':8s} {'precision':>9s} {'sampling only':>14s} {'training':>10s} {'training/sampling':>18s} "
          f"{'updates':>8s} {'vs fp32':>8s}")
    fp32 = {name: sps for name, p, _, sps, _ in rows if p == "fp32"}
    for name, p, warm, sps, ups in rows:
        speedup = f"{sps / fp32[name]:8.2f}" if name in fp32 and p != "fp32" else ""
        print(f"{name:8s} {p:>9s} {warm:14.0f} {sps:10.0f} {sps / warm:18.2f} {ups:8d} {speedup}")


if __name__ == "__main__":
    main()
