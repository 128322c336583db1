"""``rma3c-ray tune``: a real Optuna sqlite storage, trials as Ray tasks on a real local cluster, MLflow runs."""

from __future__ import annotations

import json
import subprocess
import sys

import optuna
import pytest

from rma3c_ray.algorithms import ALGORITHMS
from rma3c_ray.search import suggest

CLI = [sys.executable, "-m", "rma3c_ray.cli"]
FIXED = ["--set", "warmup_steps=1100", "--set", "hidden=[16,16]", "--set", "steps_per_iteration=100",
         "--set", "buffer_size=5000", "--set", "num_envs_per_env_runner=2"]


@pytest.mark.parametrize("algo", list(ALGORITHMS))
def test_every_algorithm_declares_a_valid_search_space(algo):
    from rma3c_ray.train import build_config

    space = ALGORITHMS[algo].search_space
    assert space
    study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=0))
    for _ in range(3):
        params = suggest(study.ask(), space)
        assert set(params) == {n for n, *_ in space}
        fixed = {"warmup_steps": 1100} if not ALGORITHMS[algo].on_policy else {}
        build_config(algo, "cn", 0, "none", {**fixed, **params})  # every suggestion is a valid config


@pytest.mark.slow
def test_tune_study_runs_continues_and_exports(tmp_path):
    storage = f"sqlite:///{tmp_path / 'optuna.db'}"
    base = CLI + ["tune", "--algo", "maddpg", "--env", "cn", "--episodes", "48", "--storage", storage,
                  "--num-cpus", "2", "--quiet"] + FIXED
    r = subprocess.run(base + ["--trials", "3", "--export", str(tmp_path / "best.yaml")], cwd=tmp_path,
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    summary = json.loads(r.stdout.strip().splitlines()[-1])
    study = optuna.load_study(study_name="maddpg-cn", storage=storage)
    assert len(study.trials) == 3 == summary["trials"]
    assert summary["complete"] + summary["pruned"] == 3 and summary["complete"] >= 2  # 2 startup trials never prune
    for t in study.trials:  # intermediate returns reached the pruner, step = episodes so far
        assert t.intermediate_values and all(s > 0 for s in t.intermediate_values)
    assert study.best_value == pytest.approx(summary["best_value"])

    # MLflow: one child run per trial under the study's parent run
    import mlflow

    mlflow.set_tracking_uri(f"sqlite:///{tmp_path / 'mlflow.db'}")
    df = mlflow.search_runs(experiment_names=["tune-maddpg-cn"])
    parent = df[df["tags.rma3c.role"] == "optuna-study"]
    kids = df[df["tags.rma3c.role"] == "optuna-trial"]
    assert len(parent) == 1 and len(kids) == 3
    assert set(kids["tags.mlflow.parentRunId"]) == set(parent["run_id"])
    assert sorted(kids["tags.optuna_trial"].astype(int)) == [0, 1, 2]

    # the export is a valid sweep file holding the best parameters
    from rma3c_ray.sweep.spec import load_spec

    spec = load_spec(tmp_path / "best.yaml")
    assert {t.seed for t in spec.trials} == set(range(10))
    for k, v in study.best_params.items():
        assert spec.trials[0].settings[k] == pytest.approx(v)

    # rerunning continues the same study; a different budget is refused (trials stay comparable)
    r = subprocess.run(base + ["--trials", "1"], cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    assert len(optuna.load_study(study_name="maddpg-cn", storage=storage).trials) == 4
    bad = [a if a != "48" else "96" for a in base]
    r = subprocess.run(bad + ["--trials", "1"], cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert r.returncode == 2 and "episodes" in r.stderr and r.stderr.strip().count("\n") == 0


@pytest.mark.parametrize("args, msg", [
    (["--algo", "ppo", "--env", "cn", "--trials", "1"], "unknown algorithm 'ppo'"),
    (["--algo", "maddpg", "--env", "zz", "--trials", "1"], "unknown task"),
    (["--algo", "maddpg", "--env", "cn", "--trials", "-1"], "--trials must be a non-negative integer"),
    (["--algo", "maddpg", "--env", "cn", "--trials", "1", "--set", "actor_lr=0.1"], "searched by tune"),
    (["--algo", "maddpg", "--env", "cn", "--trials", "1", "--storage", "sqlite:////nonexistent/dir/o.db"],
     "Optuna storage"),
    (["--algo", "maddpg", "--env", "cn", "--trials", "1", "--storage", "nosuchdb://x"], "Optuna storage"),
])
def test_tune_bad_input_one_line(tmp_path, args, msg):
    r = subprocess.run(CLI + ["tune"] + args, cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert r.returncode == 2, r.stderr
    assert msg in r.stderr and "Traceback" not in r.stderr and r.stderr.strip().count("\n") == 0
