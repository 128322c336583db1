"""Learning tests on cn (paper reward units: episode return = sum over agents and 25 steps).

Budgets and margins, stated once here:
  * uniformly random policy on cn: mean over 400 episodes (about -690, std about 145, so its standard
    error is about 7);
  * MADDPG, paper settings, 8000 episodes (200k env steps): beats random by >= 80 (training return of the
    last 400 episodes, and 400 clean test episodes);
  * RMA3C, paper settings but d = 0.25 and 10 GDA steps (CI time), 6000 episodes, trained under its own
    adversary: beats random by >= 40 on its training return and by >= 60 tested clean;
  * a fresh RMA3C adversary trained for 2000 episodes against the FROZEN MADDPG policy (d = 1.0) lowers that
    policy's return by >= 50 compared with no perturbation and with random noise of the same budget.
"""

from __future__ import annotations

import numpy as np
import pytest

from rma3c_ray.envs.rollout import random_returns
from rma3c_ray.orchestration.evaluation import evaluate, train_best_response
from rma3c_ray.runs.train import build_config

pytestmark = [pytest.mark.slow, pytest.mark.usefixtures("ray_local")]


@pytest.fixture(scope="module")
def random_mean():
    return float(random_returns("cn", episodes=400, seed=123).mean())


def _train(algo_name, episodes, settings, out):
    algo = build_config(algo_name, "cn", 0, "none", settings).build_algo()
    try:
        tail = []
        while algo.counters["episodes"] < episodes:
            fam = algo.train()["family"]
            tail = (tail + [fam["episode_return_mean"]])[-10:]
        return algo.save_to_path(str(out)), float(np.mean(tail))
    finally:
        algo.stop()


@pytest.fixture(scope="module")
def maddpg_policy(tmp_path_factory):
    return _train("maddpg", 8000, {}, tmp_path_factory.mktemp("maddpg") / "ckpt")


def test_maddpg_beats_random(maddpg_policy, random_mean):
    ckpt, train_return = maddpg_policy
    clean = evaluate(ckpt, "none", 400, seed=7).mean()
    print(f"random {random_mean:.1f}  MADDPG train (last 400 eps) {train_return:.1f}  clean test {clean:.1f}")
    assert train_return >= random_mean + 80
    assert clean >= random_mean + 80


def test_rma3c_beats_random(tmp_path, random_mean):
    ckpt, train_return = _train("rma3c", 6000, {"d": 0.25, "gda_steps": 10}, tmp_path / "rma3c")
    clean = evaluate(ckpt, "none", 400, seed=7).mean()
    print(f"random {random_mean:.1f}  RMA3C train (under its adversary) {train_return:.1f}  clean test {clean:.1f}")
    assert train_return >= random_mean + 40
    assert clean >= random_mean + 60


def test_best_response_adversary_hurts_frozen_policy(maddpg_policy, tmp_path):
    ckpt, _ = maddpg_policy
    adv = train_best_response(ckpt, str(tmp_path / "br"), episodes=2000, seed=1, d=1.0)
    res = {p: evaluate(ckpt, p, 400, seed=11, d=1.0).mean() for p in ("none", "noise", f"adversary:{adv}")}
    none, noise, chi = res["none"], res["noise"], res[f"adversary:{adv}"]
    print(f"frozen MADDPG: clean {none:.1f}  noise {noise:.1f}  best-response adversary {chi:.1f}")
    assert chi <= none - 50
    assert chi <= noise - 50
