"""Shared fixtures. One local Ray cluster at a time (2 cores): module-scoped, shut down after the module."""

from __future__ import annotations

import os

import pytest

os.environ.setdefault("RAY_DEDUP_LOGS", "0")
os.environ.setdefault("PYTHONWARNINGS", "ignore::DeprecationWarning")

# tiny budgets: every algorithm updates within its first iterations (off-policy family / on-policy)
TINY = {"warmup_steps": 256, "buffer_size": 5000, "train_batch_size_per_learner": 64, "steps_per_iteration": 200,
        "train_every": 50, "gda_steps": 2, "num_envs_per_env_runner": 2, "hidden": (16, 16)}
TINY_ON_POLICY = {"steps_per_iteration": 200, "num_epochs": 2, "hidden": (16,)}


@pytest.fixture(scope="module")
def ray_local():
    import ray

    if not ray.is_initialized():
        ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, configure_logging=False)
    yield ray
    ray.shutdown()


def tiny_config(algo: str, task: str = "cn", seed: int = 0, perturb: str = "none", **extra):
    from rma3c_ray.algorithms import get_algorithm
    from rma3c_ray.runs.train import build_config

    spec = get_algorithm(algo)
    settings = dict(TINY_ON_POLICY if spec.on_policy else TINY)
    if not spec.has_adversary:
        settings.pop("gda_steps", None)
    settings.update(extra)
    return build_config(algo, task, seed, perturb, settings)
