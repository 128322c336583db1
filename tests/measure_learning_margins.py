"""The measurement behind test_learning.py's RMA3C budget (not a test): one seed of the test's RMA3C training,
its training return (mean of the last 10 iterations' returns, as the test) and its clean test return.

    python tests/measure_learning_margins.py SEED [GDA_STEPS] [EPISODES]      # e.g. 0 5 4000, then 1 and 2
"""

from __future__ import annotations

import json
import sys
import tempfile
import time

import numpy as np
import ray

from rma3c_ray.orchestration.evaluation import evaluate
from rma3c_ray.runs.train import build_config


def main(seed: int, gda: int = 5, episodes: int = 4000) -> dict:
    ray.init(num_cpus=1, include_dashboard=False, log_to_driver=False, configure_logging=False)
    t0 = time.time()
    algo = build_config("rma3c", "cn", seed, "none", {"d": 0.25, "gda_steps": gda}).build_algo()
    tail: list = []
    with tempfile.TemporaryDirectory() as d:
        try:
            while algo.counters["episodes"] < episodes:
                tail = (tail + [algo.train()["family"]["episode_return_mean"]])[-10:]
            ckpt = algo.save_to_path(d)
        finally:
            algo.stop()
        clean = float(evaluate(ckpt, "none", 400, seed=7).mean())
    return {"seed": seed, "gda_steps": gda, "episodes": episodes, "train": float(np.mean(tail)), "clean": clean,
            "seconds": time.time() - t0}


if __name__ == "__main__":
    print(json.dumps(main(*(int(x) for x in sys.argv[1:4]))))
