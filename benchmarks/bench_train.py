"""End-to-end training throughput per algorithm at the paper's settings on cn (local Ray, 1 env runner
in-process, 4 env copies). Each algorithm fills its warm-up (25,600 steps) and then trains for
``--steps`` more env steps (one update round per 100 env steps); the post-warm-up env steps/s are
reported, with the ratio to sampling alone measured in the same run (so 1.0 = learning is free).

    python benchmarks/bench_train.py [--steps 20000] [--algos maddpg,m3ddpg,rma3c]
"""

from __future__ import annotations

import argparse
import time


def main():
    import ray

    from rma3c_ray.algorithms import ALGORITHMS
    from rma3c_ray.runs.train import build_config

    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=20000)
    ap.add_argument("--algos", default=",".join(ALGORITHMS))
    args = ap.parse_args()
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, configure_logging=False)
    rows = []
    for name in args.algos.split(","):
        algo = build_config(name, "cn", 0, "none", {}).build_algo()
        try:
            t0 = time.perf_counter()
            while len(algo.buffer) < algo.config.warmup_steps:
                algo.train()
            warm = algo.counters["env_steps"] / (time.perf_counter() - t0)  # sampling only
            start, t1 = algo.counters["env_steps"], time.perf_counter()
            while algo.counters["env_steps"] - start < args.steps:
                algo.train()
            sps = (algo.counters["env_steps"] - start) / (time.perf_counter() - t1)
            rows.append((name, warm, sps, algo.counters["updates"]))
        finally:
            algo.stop()
    print(f"cn, paper settings, {args.steps} env steps after warm-up")
    print(f"{'algo':8s} {'sampling only':>14s} {'training':>10s} {'training/sampling':>18s} {'updates':>8s}")
    for name, warm, sps, ups in rows:
        print(f"{name:8s} {warm:14.0f} {sps:10.0f} {sps / warm:18.2f} {ups:8d}")
    ray.shutdown()


if __name__ == "__main__":
    main()
