"""Learning tests on cn (paper reward units: episode return = sum over agents and 25 steps), on the trainings of
the README's main job: ``rma3c-ray demo`` (``rma3c_ray/orchestration/sweep/demo.yaml``; the session fixture
``demo`` of conftest.py runs it once for these tests and tests/test_demo.py).

Budget, stated once here: 3000 episodes (75k env steps, the first 1024 of them the replay warm-up) per training,
the paper's settings except d = 0.25 and 5 GDA steps for RMA3C; 3 seeds; MADDPG trained w/ N (truncated-normal
noise, d = 0.25) and w/ chi* (the RMA3C run's adversaries of the same seed); each policy tested clean over 3 runs
x 100 episodes. A uniformly random policy (400 episodes here: -684.3, std 152, standard error 7.6) is the floor.
Thresholds, on the clean test return and the training return (last 1000 episodes; RMA3C's is under its own
adversary, MADDPG w/ chi*'s under chi*, both lower than their clean test):
  * each method's mean over its 3 seeds: clean >= 60 above random, training return >= 25 above;
  * every single policy: clean >= 20 above random, training return above random (each seed learned);
  * a fresh RMA3C adversary trained for 1500 episodes (the first 1024 fill its replay buffer) against the FROZEN
    MADDPG w/ N policy of seed 0 (d = 1.0) lowers that policy's return (200 test episodes) by >= 50 compared
    with no perturbation and with random noise of the same budget.

Measured (one demo run, seeds 0 / 1 / 2, train | clean, above random; ``rma3c-ray demo``, then the report's
trials.json):
  RMA3C           +73.7 / +65.5 / +66.7 | +90.1 / +90.0 / +96.6   (means +68.6 | +92.2)
  MADDPG w/ N     +86.0 / +45.1 / +95.0 | +85.8 / +74.1 / +96.9   (means +75.4 | +85.6)
  MADDPG w/ chi*  +51.6 / +49.7 / +62.8 | +78.7 / +101.7 / +83.6  (means +54.7 | +88.0)
  best response against MADDPG w/ N seed 0: clean -602.9, noise -587.2, best-response adversary -938.8 (2000
  episodes and 400 test episodes: -597.0, -580.3, -1167.4).
Seed to seed the MADDPG policies spread by about 20 in training return and 11 in clean return (std over the 6),
so a mean of 3 has a standard error of about 12 and 6: the worst training mean (+54.7) clears 25 by 2.5
standard errors, the worst clean mean (+85.6) clears 60 by 4; the worst single policy clears 0 (training,
+45.1) by 2.2 standard deviations and 20 (clean, +74.1) by 5. (At 4000 episodes, the demo before: training
means +74 to +99, clean +89 to +107; 3000 keeps the demo within about 6 minutes.)
These trainings are seeded but not bit-reproducible across CPUs (float rounding differs between instruction
sets), so the thresholds are set against that spread, not against the exact values.
"""

from __future__ import annotations


import pytest

from rma3c_ray.envs.rollout import random_returns
from rma3c_ray.orchestration.evaluation import evaluate, train_best_response

pytestmark = [pytest.mark.slow, pytest.mark.learning]

MEAN_THRESHOLDS = {"train": 25, "clean": 60}
EACH_THRESHOLDS = {"train": 0, "clean": 20}


@pytest.fixture(scope="module")
def random_mean():
    return float(random_returns("cn", episodes=400, seed=123).mean())


@pytest.mark.parametrize("algo", ["maddpg", "rma3c"])
def test_every_method_beats_random(trained, random_mean, algo):
    got = {k: v for k, v in trained.items() if k[0] == algo}
    assert got and all(v["episodes"] == 3000 for v in got.values())
    for (a, mode, seed), v in sorted(got.items()):
        print(f"random {random_mean:.1f}  {a} {mode} seed {seed}: "
              f"train {v['train']:.1f} ({v['train'] - random_mean:+.1f})  "
              f"clean {v['clean']:.1f} ({v['clean'] - random_mean:+.1f})")
    for mode in sorted({k[1] for k in got}):
        runs = [v for k, v in got.items() if k[1] == mode]
        assert len(runs) == 3, mode
        for what in ("train", "clean"):
            mean = sum(v[what] for v in runs) / 3
            assert mean >= random_mean + MEAN_THRESHOLDS[what], (mode, what, mean)
            assert min(v[what] for v in runs) >= random_mean + EACH_THRESHOLDS[what], (mode, what, runs)


@pytest.mark.usefixtures("ray_local")
def test_best_response_adversary_hurts_frozen_policy(trained, tmp_path):
    ckpt = trained[("maddpg", "noise", 0)]["checkpoint"]
    adv = train_best_response(ckpt, str(tmp_path / "br"), episodes=1500, seed=1, d=1.0)
    res = {p: evaluate(ckpt, p, 200, seed=11, d=1.0).mean() for p in ("none", "noise", f"adversary:{adv}")}
    none, noise, chi = res["none"], res["noise"], res[f"adversary:{adv}"]
    print(f"frozen MADDPG w/ N: clean {none:.1f}  noise {noise:.1f}  best-response adversary {chi:.1f}")
    assert chi <= none - 50
    assert chi <= noise - 50
