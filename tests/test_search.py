"""``rma3c-ray tune``: a real Optuna sqlite storage, trials as Ray tasks on a real local cluster, MLflow runs."""

from __future__ import annotations

import json
import subprocess
import sys

import optuna
import pytest

from conftest import side_by_side

from rma3c_ray.algorithms import ALGORITHMS
from rma3c_ray.orchestration.search import suggest

CLI = [sys.executable, "-m", "rma3c_ray.cli"]
FIXED = ["--set", "warmup_steps=1100", "--set", "hidden=[16,16]", "--set", "steps_per_iteration=100",
         "--set", "buffer_size=5000", "--set", "num_envs_per_env_runner=2"]


@pytest.mark.unit
@pytest.mark.parametrize("algo", list(ALGORITHMS))
def test_every_algorithm_declares_a_valid_search_space(algo):
    from rma3c_ray.runs.settings import build_config

    space = ALGORITHMS[algo].search_space
    assert space
    study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=0))
    for _ in range(3):
        params = suggest(study.ask(), space)
        assert set(params) == {n for n, *_ in space}
        fixed = {"warmup_steps": 1100} if not ALGORITHMS[algo].on_policy else {}
        build_config(algo, "cn", 0, "none", {**fixed, **params})  # every suggestion is a valid config


@pytest.mark.unit
def test_a_continued_study_proposes_new_points_and_a_new_one_is_reproducible(tmp_path):
    """Continuing a study (a second ``tune`` run, or a second driver) used to rebuild TPE with the same seed, so
    its random start proposed exactly the points the study had already tried."""
    from rma3c_ray.orchestration.search import open_study

    space = ALGORITHMS["maddpg"].search_space
    storage = f"sqlite:///{tmp_path / 'o.db'}"

    def session(name, k=3):
        st = open_study(name, storage, seed=0, episodes=100)
        out = []
        for _ in range(k):
            t = st.ask()
            out.append(suggest(t, space))
            st.tell(t, 0.0)
        return out

    first, second = session("s"), session("s")
    assert not any(p in first for p in second), (first, second)
    assert session("fresh") == first  # a new study with the same seed: the same points (reproducible)


@pytest.mark.unit
def test_export_of_a_study_with_a_fixed_budget_d_is_a_valid_sweep(tmp_path):
    """``tune --set d=0.5 --export`` used to write d under algo_settings, which the sweep parser refuses: the
    study could never be exported. d is the sweep's own field."""
    from rma3c_ray.orchestration.search import export_sweep
    from rma3c_ray.orchestration.sweep.spec import load_spec

    path = export_sweep(str(tmp_path / "best.yaml"), "rma3c", "cn", 1100, {"d": 0.5, "actor_lr": 0.02}, "st")
    spec = load_spec(path)
    assert {t.d for t in spec.trials} == {0.5} and spec.trials[0].settings["actor_lr"] == 0.02


@pytest.mark.integration
@pytest.mark.slow
def test_tune_study_runs_continues_and_exports(tmp_path):
    storage = f"sqlite:///{tmp_path / 'optuna.db'}"
    base = CLI + ["tune", "--algo", "maddpg", "--env", "cn", "--episodes", "48", "--storage", storage,
                  "--num-cpus", "2"] + FIXED
    r = subprocess.run(base + ["--trials", "3", "--export", str(tmp_path / "best.yaml"), "--json"], cwd=tmp_path,
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    assert len(r.stdout.strip().splitlines()) == 1 and "[tune maddpg-cn] trial" in r.stderr  # --json: result alone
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
    from rma3c_ray.orchestration.sweep.spec import load_spec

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


BAD_TUNE_INPUT = [
    (["--algo", "ppo", "--env", "cn", "--trials", "1"], "unknown algorithm 'ppo'"),
    (["--algo", "maddpg", "--env", "zz", "--trials", "1"], "unknown task"),
    (["--algo", "maddpg", "--env", "cn", "--trials", "-1"], "--trials must be a non-negative integer"),
    (["--algo", "maddpg", "--env", "cn", "--trials", "1", "--seed", "-1"], "a seed must lie in [0, 2**32)"),
    (["--algo", "maddpg", "--env", "cn", "--trials", "1", "--set", "actor_lr=0.1"], "searched by tune"),
    (["--algo", "maddpg", "--env", "cn", "--trials", "1", "--storage", "sqlite:////nonexistent/dir/o.db"],
     "Optuna storage"),
    (["--algo", "maddpg", "--env", "cn", "--trials", "1", "--storage", "nosuchdb://x"], "Optuna storage"),
    (["--algo", "maddpg", "--env", "cn", "--trials", "1", "--study", "../up"], "--study must be"),
    (["--algo", "maddpg", "--env", "cn", "--trials", "1", "--objective", "worst-case", "--attacks", "best-response"],
     "--attacks takes per-state attacks"),
    (["--algo", "rma3c", "--env", "cn", "--trials", "1", "--perturb", "noise"], "rma3c trains its own adversary"),
    # two configurations used to "complete" with the random policy's identical value
    (["--algo", "maddpg", "--env", "cn", "--trials", "2", "--episodes", "200"],
     "--episodes: maddpg trains nothing in 200 episodes: its first update comes after the replay warm-up of 25600 "
     "transitions (1024 episodes of 25 steps)"),
]


@pytest.mark.unit
@pytest.mark.parametrize("algo,kw,msg", [
    ("maddpg", {"objective": "clean"}, "--objective must be one of train, worst-case"),
    ("maddpg", {"perturb": "adversary:x"}, "--perturb must be none or noise"),
    ("maddpg", {"seeds": [0, 1]}, "--seeds belongs to --objective worst-case"),
    ("maddpg", {"test_episodes": 10}, "--test-episodes belongs to --objective worst-case"),
    ("maddpg", {"objective": "worst-case", "attacks": ["mad", "mad"]}, "--attacks must name distinct attacks"),
    ("maddpg", {"objective": "worst-case", "attacks": []}, "--attacks must name distinct attacks"),
    ("maddpg", {"objective": "worst-case", "attacks": ["noise"]}, "--attacks takes per-state attacks"),
    ("mappo", {"objective": "worst-case", "attacks": ["critic"]}, "the critic attack is not available for MAPPO"),
    ("maddpg", {"objective": "worst-case", "test_episodes": 0}, "--test-episodes must be a positive integer"),
    ("maddpg", {"objective": "worst-case", "seeds": [1, 1]}, "--seeds must name distinct seeds"),
    ("maddpg", {"objective": "worst-case", "seeds": [-1]}, "--seeds: each seed must be an integer in"),
    ("maddpg", {"objective": "worst-case", "attacks": "mad"}, "--attacks and --seeds take lists"),
])
def test_the_objective_is_checked_before_anything_runs(algo, kw, msg):
    from rma3c_ray.errors import UserError
    from rma3c_ray.orchestration.robust_objective import objective_record

    args = {"objective": "train", "perturb": "none", "seeds": None, "attacks": None, "test_episodes": None, **kw}
    with pytest.raises(UserError, match=msg.replace("(", r"\(")):
        objective_record(ALGORITHMS[algo], args["objective"], args["perturb"], 0, args["seeds"], args["attacks"],
                         args["test_episodes"])


@pytest.mark.unit
def test_the_worst_case_objective_defaults_to_every_attack_of_the_algorithm():
    from rma3c_ray.orchestration.robust_objective import objective_record

    rec = objective_record(ALGORITHMS["mappo"], "worst-case", "noise", 3, None, None, None)
    assert rec == {"objective": "worst-case", "perturb": "noise", "seeds": [3], "attacks": ["random-vertex", "mad"],
                   "test_episodes": 400}
    # the same sets in another order are the same objective (a study continues under either)
    again = objective_record(ALGORITHMS["mappo"], "worst-case", "noise", 0, [3], ["mad", "random-vertex"], 400)
    assert again == rec


@pytest.mark.unit
def test_a_study_made_before_objectives_were_pinned_continues_only_under_the_training_return():
    from rma3c_ray.errors import UserError
    from rma3c_ray.orchestration.robust_objective import LEGACY, pinned
    from rma3c_ray.orchestration.search import _pin_study

    old = {"algo": "maddpg", "episodes": 48}  # no "objective": it was made before there was a choice
    _pin_study(None, "s", old, {"algo": "maddpg", "objective": pinned({"objective": "train", "perturb": "none"})})
    noisy = pinned({"objective": "train", "perturb": "noise"})
    with pytest.raises(UserError, match="was made with objective=") as e:
        _pin_study(None, "s", old, {"algo": "maddpg", "objective": noisy})
    assert repr(LEGACY) in str(e.value) and "None" not in str(e.value)


@pytest.mark.integration
def test_tune_on_the_worst_case_scores_each_trial_by_its_attacked_tests(tmp_path, ray_per_test):
    """``--objective worst-case`` (issue #32, item 2): a trial trains w/ N at each of its seeds and is scored by
    the mean over seeds of its worst attack, read back here from the tests each seed's MLflow run logged; the
    clean return is recorded beside it, nothing is pruned, the export trains as the study did, and the study
    refuses to continue under another objective."""
    from conftest import cli_in_process
    from mlflow.tracking import MlflowClient

    storage = f"sqlite:///{tmp_path / 'optuna.db'}"
    base = ["tune", "--algo", "maddpg", "--env", "cn", "--episodes", "48", "--storage", storage, *FIXED,
            "--set", "d=0.25", "--set", "d_units=std", "--set", "perturb_scope=informative"]
    robust = ["--objective", "worst-case", "--perturb", "noise", "--seeds", "0,1", "--attacks", "random-vertex,mad",
              "--test-episodes", "3"]
    r = cli_in_process(base + robust + ["--trials", "1", "--export", tmp_path / "best.yaml", "--json"], tmp_path)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    summary = json.loads(r.stdout.strip().splitlines()[-1])
    st = optuna.load_study(study_name="maddpg-cn", storage=storage)
    assert summary["complete"] == 1 and summary["pruned"] == 0
    client = MlflowClient(f"sqlite:///{tmp_path / 'mlflow.db'}")
    exp = client.get_experiment_by_name("tune-maddpg-cn")
    for t in st.trials:
        assert t.intermediate_values == {}  # nothing reached the pruner
        runs = client.search_runs([exp.experiment_id], f"tags.optuna_trial = '{t.number}'")
        assert sorted(x.data.tags["mlflow.runName"] for x in runs) == [f"trial{t.number:04d}-s0",
                                                                       f"trial{t.number:04d}-s1"]
        worst, clean = [], []
        for x in runs:
            m, tags = x.data.metrics, x.data.tags
            seed = int(x.data.params["seed"])
            assert x.data.params["train_perturb"] == "noise" and seed in (0, 1)
            for k in ("none", "random_vertex", "mad"):  # each test: 1 run of 3 episodes, on the tuning's own seeds
                assert (m[f"test/{k}/episodes"], m[f"test/{k}/runs"]) == (3, 1)
                assert tags[f"test/{k}/protocol"] == "1x3" and tags[f"test/{k}/seed"] == str(300_000 + seed)
            assert "test/critic/mean" not in m  # not among --attacks
            worst.append(min(m["test/random_vertex/mean"], m["test/mad/mean"]))
            clean.append(m["test/none/mean"])
            assert m["tune/worst_case"] == pytest.approx(worst[-1])
        assert t.value == pytest.approx(sum(worst) / 2)
        assert t.user_attrs["clean"] == pytest.approx(sum(clean) / 2)
    assert summary["best_value"] == pytest.approx(max(t.value for t in st.trials))
    assert summary["best_clean"] == pytest.approx(st.best_trial.user_attrs["clean"])

    from rma3c_ray.orchestration.sweep.spec import load_spec

    spec = load_spec(tmp_path / "best.yaml")
    assert {t.train_mode for t in spec.trials} == {"noise"} and {t.d for t in spec.trials} == {0.25}
    assert {t.settings["d_units"] for t in spec.trials} == {"std"}
    assert list(spec.trials[0].eval_modes) == ["none", "random-vertex", "mad"]  # what it was tuned on

    r = cli_in_process(base + ["--trials", "1"], tmp_path)  # the training-return objective: another study
    assert r.returncode == 2 and "was made with objective=" in r.stderr and r.stderr.strip().count("\n") == 0


@pytest.mark.integration
def test_tune_bad_input_one_line(tmp_path):
    """Side by side: each case is the CLI's start-up and a one-line refusal."""
    dirs = [tmp_path / f"c{i}" for i in range(len(BAD_TUNE_INPUT))]
    for d in dirs:
        d.mkdir()
    for (args, msg), (r, _) in zip(BAD_TUNE_INPUT, side_by_side([CLI + ["tune"] + a for a, _ in BAD_TUNE_INPUT],
                                                                dirs, 240)):
        assert r.returncode == 2, (args, r.stderr)
        assert msg in r.stderr and "Traceback" not in r.stderr and r.stderr.strip().count("\n") == 0, (args, r.stderr)


@pytest.mark.unit
def test_tune_uses_only_public_optuna_apis():
    """Private pieces (``optuna.Trial(study, id)``, ``study._storage``, ``trial._trial_id``) break on Optuna
    upgrades; the search asks, tells and reports through the public API only."""
    import re
    from pathlib import Path

    src = (Path(__file__).resolve().parents[1] / "rma3c_ray/orchestration/search.py").read_text()
    private = re.findall(r"\._(?:storage|trial_id|study_id|cached_frozen_trial)\b|optuna\.(?:trial\.)?Trial\(", src)
    assert private == []


def _running_trial(st, owner=None):
    from rma3c_ray.orchestration.search import DRIVER_ATTR

    t = st.ask()
    if owner is not None:
        t.set_user_attr(DRIVER_ATTR, owner)
    return t


@pytest.mark.integration
def test_abandoned_trials_fail_and_live_drivers_keep_theirs(tmp_path):
    """Drivers sharing one study: a trial whose driver is gone (dead pid on this host, a stale heartbeat from
    any host, or no owner long after its start) is marked FAIL; trials of live drivers stay RUNNING."""
    import socket
    import time

    from rma3c_ray.orchestration.search import BEAT_ATTR, GRACE_S, fail_abandoned_trials

    st = optuna.create_study(study_name="s", storage=f"sqlite:///{tmp_path / 'o.db'}")
    host = socket.gethostname()
    dead = subprocess.Popen(["true"])
    dead.wait()
    live = subprocess.Popen(["sleep", "60"])
    try:
        t_dead = _running_trial(st, f"{host}:{dead.pid}")
        t_live = _running_trial(st, f"{host}:{live.pid}")
        t_remote = _running_trial(st, "another-host:4242")  # liveness known from its heartbeat only
        t_stale = _running_trial(st, "another-host:4243")
        t_orphan = _running_trial(st)  # a driver killed between ask() and recording itself
        t_stale.set_user_attr(BEAT_ATTR, time.time() - GRACE_S - 1)  # its last heartbeat: older than the grace
        for t in (t_live, t_remote):
            t.set_user_attr(BEAT_ATTR, time.time())
        assert fail_abandoned_trials(st) == sorted([t_dead.number, t_stale.number])
        for t in (t_live, t_remote):  # their drivers keep beating
            t.set_user_attr(BEAT_ATTR, time.time() + GRACE_S + 1)
        assert fail_abandoned_trials(st, now=time.time() + GRACE_S + 1) == [t_orphan.number]
        state = {t.number: t.state for t in st.get_trials()}
        assert state[t_live.number] == state[t_remote.number] == optuna.trial.TrialState.RUNNING
        assert {state[t.number] for t in (t_dead, t_stale, t_orphan)} == {optuna.trial.TrialState.FAIL}
    finally:
        live.kill()


@pytest.mark.integration
def test_tune_marks_a_killed_drivers_trial_failed(tmp_path):
    """The CLI reaps a trial left RUNNING by a driver of this host that is gone, and says so in one line."""
    import socket

    storage = f"sqlite:///{tmp_path / 'optuna.db'}"
    base = CLI + ["tune", "--algo", "maddpg", "--env", "cn", "--episodes", "48", "--storage", storage] + FIXED
    r = subprocess.run(base + ["--trials", "0"], cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    gone = subprocess.Popen(["true"])
    gone.wait()
    st = optuna.load_study(study_name="maddpg-cn", storage=storage)
    t = _running_trial(st, f"{socket.gethostname()}:{gone.pid}")
    r = subprocess.run(base + ["--trials", "0"], cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    assert f"trial(s) {t.number} lost their driver" in r.stdout and "Warning" not in r.stderr, r.stderr
    assert optuna.load_study(study_name="maddpg-cn", storage=storage).trials[t.number].state == \
        optuna.trial.TrialState.FAIL


@pytest.mark.integration
def test_ctrl_c_fails_the_drivers_own_trials_and_kills_the_parent_run(tmp_path):
    """SIGINT mid-search: the driver's running trial ends FAIL (not RUNNING), its study parent run KILLED."""
    import signal
    import time

    storage = f"sqlite:///{tmp_path / 'optuna.db'}"
    cmd = CLI + ["tune", "--algo", "maddpg", "--env", "cn", "--episodes", "4000", "--storage", storage,
                 "--num-cpus", "1", "--trials", "2"] + FIXED
    p = subprocess.Popen(cmd, cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    deadline = time.time() + 120
    for line in p.stdout:  # wait until a trial runs
        if "trial 0 started" in line or time.time() > deadline:
            break
    time.sleep(5)
    p.send_signal(signal.SIGINT)
    out = p.communicate(timeout=120)[0]
    assert p.returncode != 0 and "Traceback" not in out, out[-2000:]
    st = optuna.load_study(study_name="maddpg-cn", storage=storage)
    assert [t.state for t in st.trials] == [optuna.trial.TrialState.FAIL]

    import mlflow

    mlflow.set_tracking_uri(f"sqlite:///{tmp_path / 'mlflow.db'}")
    df = mlflow.search_runs(experiment_names=["tune-maddpg-cn"])
    assert df[df["tags.rma3c.role"] == "optuna-study"]["status"].tolist() == ["KILLED"]


@pytest.mark.unit
def test_an_interrupt_swallowed_by_a_library_still_stops_the_search_loop():
    """The tune loop polls _Interrupts: a KeyboardInterrupt that some callee catches is not lost."""
    import os
    import signal

    from rma3c_ray.orchestration.search import _Interrupts

    before = signal.getsignal(signal.SIGINT)
    flag = _Interrupts()
    try:
        assert not flag()
        try:
            os.kill(os.getpid(), signal.SIGINT)
            for _ in range(1000):  # the handler runs at the next bytecode boundary
                pass
        except KeyboardInterrupt:  # a library swallowing it
            pass
        assert flag()
    finally:
        flag.restore()
    assert signal.getsignal(signal.SIGINT) is before


@pytest.mark.integration
@pytest.mark.slow
def test_two_drivers_share_one_study_on_postgresql(pg_database, tmp_path):
    """cluster/README.md section 4: two ``tune --parallel 2`` drivers started together on one Ray cluster, one
    study in PostgreSQL (the URL in $OPTUNA_STORAGE) and one MLflow store. Each trial is asked once, finished by
    its own driver and tracked as one MLflow child run; nothing is left RUNNING."""
    import os
    import socket
    from collections import Counter

    from mlflow.tracking import MlflowClient
    from ray.cluster_utils import Cluster

    from rma3c_ray.orchestration.search import DRIVER_ATTR

    storage, per_driver = pg_database, 2
    mlflow_uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    # the store exists before the drivers, as a cluster's tracking server makes its database at its own start:
    # two MLflow clients creating one sqlite schema at once collide in MLflow's migrations
    MlflowClient(mlflow_uri).search_experiments()
    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 2, "include_dashboard": False})
    try:
        cmd = CLI + ["tune", "--algo", "maddpg", "--env", "cn", "--episodes", "48", "--study", "duo",
                     "--trials", str(per_driver), "--parallel", "2", "--address", cluster.address,
                     "--tracking-uri", mlflow_uri, "--json"] + FIXED
        env = {**os.environ, "OPTUNA_STORAGE": storage}
        dirs = [tmp_path / "a", tmp_path / "b"]  # two machines: their own working directory and --out
        procs = []
        for d in dirs:
            d.mkdir()
            procs.append(subprocess.Popen(cmd, cwd=d, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                          text=True))
        try:
            outs = [p.communicate(timeout=600) for p in procs]
        finally:
            for p in procs:
                if p.poll() is None:
                    p.kill()
                    p.wait()
    finally:
        cluster.shutdown()
    for p, (out, err) in zip(procs, outs):
        assert p.returncode == 0, out[-2000:] + err[-3000:]
        assert json.loads(out)["storage"] == storage

    total = 2 * per_driver
    study = optuna.load_study(study_name="duo", storage=storage)
    trials = study.get_trials()
    assert len(trials) == total and sorted(t.number for t in trials) == list(range(total))
    states = Counter(t.state for t in trials)
    # finished by its driver (none RUNNING or FAIL): complete, or stopped by the pruner (after the first two)
    assert set(states) <= {optuna.trial.TrialState.COMPLETE, optuna.trial.TrialState.PRUNED}, states
    assert states[optuna.trial.TrialState.COMPLETE] >= 2, states
    drivers = {f"{socket.gethostname()}:{p.pid}" for p in procs}
    assert Counter(t.user_attrs.get(DRIVER_ATTR) for t in trials) == {d: per_driver for d in drivers}
    assert all(t.intermediate_values for t in trials)
    # the second driver to open the study samples with its own seed: the first points differ between drivers
    assert len({json.dumps(t.params, sort_keys=True) for t in trials}) == total, [t.params for t in trials]

    # MLflow: one child run per trial, under the study's parent run
    client = MlflowClient(mlflow_uri)
    exp = client.get_experiment_by_name("tune-duo")
    runs = client.search_runs([exp.experiment_id], max_results=1000)
    parents = {r.info.run_id for r in runs if r.data.tags.get("rma3c.role") == "optuna-study"}
    kids = [r for r in runs if r.data.tags.get("rma3c.role") == "optuna-trial"]
    assert parents == {study.user_attrs["mlflow_parent_run_id"]}
    assert len(kids) == total and {r.data.tags["mlflow.parentRunId"] for r in kids} == parents
    assert sorted(int(r.data.tags["optuna_trial"]) for r in kids) == list(range(total))
