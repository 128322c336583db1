"""Learning tests on cn (paper reward units: episode return = sum over agents and 25 steps).

Budgets and margins, stated once here:
  * uniformly random policy on cn: mean over 400 episodes (about -690, std about 145, so its standard
    error is about 7);
  * MADDPG, paper settings, 8000 episodes (200k env steps): beats random by >= 80 (training return of the
    last 400 episodes, and 400 clean test episodes);
  * RMA3C, paper settings but d = 0.25 and 5 GDA steps (CI time), 4000 episodes, trained under its own
    adversary: beats random by >= 40 on its training return and by >= 60 tested clean;
  * a fresh RMA3C adversary trained for 2000 episodes against the FROZEN MADDPG policy (d = 1.0) lowers that
    policy's return by >= 50 compared with no perturbation and with random noise of the same budget.

RMA3C's budget (6000 episodes before): measured train / clean return, seeds 0, 1, 2, random -684.3, so the
thresholds are train >= -644.3 and clean >= -624.3; the worst seed clears them by >= 22 (3 standard errors) at
each budget, and gains little past 4000 episodes (10 GDA steps):
  4000 eps: -604/-587, -596/-602, -615/-595;  5000 eps: -601/-579, -606/-580, -618/-600;
  6000 eps: -590/-573, -596/-577, -613/-595.
With 5 GDA steps (the test's setting since: half the learner's work; 83 s for the 4000 episodes on one core of
an idle machine) at 4000 episodes: -592/-584, -597/-596, -607/-591; the worst seed clears the thresholds by 37
(train) and 28 (clean). Measured with ``python tests/measure_learning_margins.py SEED 5 4000``.

The two trainings are independent and single-threaded: they run side by side as Ray tasks (one CPU each) on
the module's 2-CPU cluster, both started before the first test waits for one; the best-response test runs in
the driver while RMA3C still trains (MADDPG + best response take about as long as RMA3C's 4000 episodes).
"""

from __future__ import annotations

import sys

import numpy as np
import pytest
import ray
from ray import cloudpickle

from rma3c_ray.envs.rollout import random_returns
from rma3c_ray.orchestration.evaluation import evaluate, train_best_response
from rma3c_ray.runs.train import build_config

pytestmark = [pytest.mark.slow, pytest.mark.usefixtures("ray_local")]

# fixture name -> (algorithm, episodes, settings): the budgets of the module docstring
TRAININGS = {"maddpg_policy": ("maddpg", 8000, {}),
             "rma3c_policy": ("rma3c", 4000, {"d": 0.25, "gda_steps": 5})}

# pytest imports this file as a top-level module that Ray's workers cannot import: ship _train by value
cloudpickle.register_pickle_by_value(sys.modules[__name__])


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
def trainings(ray_local, request, tmp_path_factory):
    """The trainings the selected tests of this module use, all started at once (one CPU each)."""
    used = {f for item in request.session.items if item.module is request.module for f in item.fixturenames}
    task = ray.remote(num_cpus=1, max_retries=0)(_train)
    refs = {name: task.remote(algo, episodes, settings, str(tmp_path_factory.mktemp(algo) / "ckpt"))
            for name, (algo, episodes, settings) in TRAININGS.items() if name in used}
    yield refs
    for ref in refs.values():  # a test that failed before waiting for its training leaves no task running
        ray.cancel(ref, force=True)


@pytest.fixture(scope="module")
def maddpg_policy(trainings):
    return ray.get(trainings["maddpg_policy"])


@pytest.fixture(scope="module")
def rma3c_policy(trainings):
    return ray.get(trainings["rma3c_policy"])


def test_maddpg_beats_random(maddpg_policy, random_mean):
    ckpt, train_return = maddpg_policy
    clean = evaluate(ckpt, "none", 400, seed=7).mean()
    print(f"random {random_mean:.1f}  MADDPG train (last 400 eps) {train_return:.1f}  clean test {clean:.1f}")
    assert train_return >= random_mean + 80
    assert clean >= random_mean + 80


def test_best_response_adversary_hurts_frozen_policy(maddpg_policy, tmp_path):
    ckpt, _ = maddpg_policy
    adv = train_best_response(ckpt, str(tmp_path / "br"), episodes=2000, seed=1, d=1.0)
    res = {p: evaluate(ckpt, p, 400, seed=11, d=1.0).mean() for p in ("none", "noise", f"adversary:{adv}")}
    none, noise, chi = res["none"], res["noise"], res[f"adversary:{adv}"]
    print(f"frozen MADDPG: clean {none:.1f}  noise {noise:.1f}  best-response adversary {chi:.1f}")
    assert chi <= none - 50
    assert chi <= noise - 50


def test_rma3c_beats_random(rma3c_policy, random_mean):
    ckpt, train_return = rma3c_policy
    clean = evaluate(ckpt, "none", 400, seed=7).mean()
    print(f"random {random_mean:.1f}  RMA3C train (under its adversary) {train_return:.1f}  clean test {clean:.1f}")
    assert train_return >= random_mean + 40
    assert clean >= random_mean + 60
