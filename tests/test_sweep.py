"""Sweeps: spec validation (no Ray), and real sweeps on real local Ray clusters read back from a real MLflow store.

The Ray tests run ``rma3c-ray sweep`` as its own process (it starts and stops its own local cluster), one at a
time; the two-node test starts a ``ray.cluster_utils.Cluster`` and points the sweep at it.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from conftest import cli_in_process, side_by_side
from rma3c_ray.algorithms.core import bf16_unsupported
from rma3c_ray.errors import UserError
from rma3c_ray.orchestration.sweep.spec import load_spec, parse_spec, select_chunk

ROOT = Path(__file__).resolve().parents[1]
CLI = [sys.executable, "-m", "rma3c_ray.cli"]
TINY = {"warmup_steps": 256, "buffer_size": 5000, "train_batch_size_per_learner": 64, "steps_per_iteration": 100,
        "hidden": [16, 16], "num_envs_per_env_runner": 2}


def base(**over) -> dict:
    d = {"name": "t", "algorithms": ["rma3c", "maddpg"], "tasks": ["cn"], "seeds": 2,
         "train_modes": ["none", "chi*"], "episodes": 1100}  # past the default replay warm-up (1024 episodes)
    d.update(over)
    return d


# ------------------------------------------------------------------------------------------ spec
@pytest.mark.unit
@pytest.mark.parametrize(
    "over, field",
    [
        ({"algos": ["rma3c"]}, "unknown key 'algos' (did you mean 'algorithms'?)"),
        ({"tasks": ["cn", "cn9"]}, "tasks[1]: unknown task 'cn9'"),
        ({"algorithms": ["rma3c", "ppo"]}, "algorithms[1]: unknown algorithm 'ppo'"),
        ({"seeds": [0, 1.5]}, "seeds[1]: seeds must be non-negative integers"),
        ({"seeds": "ten"}, "seeds: must be a seed count or a non-empty list"),
        ({"seeds": 0}, "seeds: a seed count must be >= 1"),
        ({"episodes": 0}, "episodes: must be an integer >= 1"),
        ({"episodes": {"rma3c": 10}}, "episodes: no budget for 'maddpg'"),
        ({"d": -0.5}, "d: "),
        ({"d": [0.5, "big"]}, "d[1]: budget d must be a number"),
        ({"d": [0.1, 0.1000001]}, "d: a budget is listed twice"),  # the same trial key d0.1 (it skipped one)
        ({"train_modes": ["none", "adversarial"]}, "train_modes[1]: unknown train mode 'adversarial'"),
        ({"algorithms": ["maddpg"]}, "train_modes: chi* trains against RMA3C's adversary"),
        ({"settings": {"warmup_step": 10}}, "settings: "),
        (
            {"algo_settings": {"maddpg": {"gda_steps": 3}}},
            "algo_settings: maddpg on cn: unknown maddpg setting 'gda_steps'",
        ),
        ({"settings": {"d": 0.3}}, "settings: 'd' is set by the sweep itself"),
        ({"eval": {"modes": ["none", "worst"]}}, "eval.modes[1]: unknown evaluation mode 'worst'"),
        ({"eval": {"runs": 0}}, "eval.runs: must be an integer >= 1"),
        ({"eval": {"episode": 5}}, "eval: unknown key 'episode' (did you mean 'episodes'?)"),
        (
            {"eval": {"modes": ["best-response"], "br_settings": {"hidden": [8]}}},
            "eval.br_settings: hidden: set by the policy under test",
        ),
        ({"eval": {"modes": ["best-response"], "br_settings": {"warmup_step": 8}}}, "eval.br_settings: "),
        ({"eval": {"br_settings": [1]}}, "eval.br_settings: must be a mapping"),
        ({"resources": {"cpus_per_trial": 0}}, "resources.cpus_per_trial: must be a number in (0, 1024]"),
        ({"name": "a b"}, "name: required, letters/digits"),
        ({"name": "smoke\n"}, "name: required, letters/digits"),  # re.match(...$) let the newline through
        ({"groups": [{"name": "g\n"}]}, "groups[0].name: required, letters/digits"),
        ({"groups": [{"name": "g", "tasks": ["xx"]}]}, "groups[0].tasks[0]: unknown task 'xx'"),
        ({"groups": [{"name": "g"}, {"name": "g"}]}, "groups[1].name: group 'g' is defined twice"),
        ({"groups": [None]}, "groups[0]: must be a mapping, got null"),
        ({"settings": [1]}, "settings: must be a mapping, got a list"),
    ],
)
def test_bad_sweep_fields_name_the_field(over, field):
    with pytest.raises(UserError) as e:
        parse_spec(base(**over), "s.yaml")
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith("s.yaml: ")
    assert field in msg, msg


@pytest.mark.integration
def test_bad_sweep_file_cli_one_line(tmp_path):
    f = tmp_path / "bad.yaml"
    f.write_text("name: x\nalgorithms: [rma3c]\ntasks: [cn]\nepisodes: 10\nseeds: [0, -1]\n")
    r = subprocess.run(CLI + ["sweep", str(f)], capture_output=True, text=True, cwd=tmp_path, timeout=120)
    assert r.returncode == 2
    assert r.stderr.strip().count("\n") == 0 and "seeds[1]" in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "sweeps_out").exists() and not (tmp_path / "mlflow.db").exists()
    f.write_text("name: x\nalgorithms: [rma3c\n")
    r = subprocess.run(CLI + ["sweep", str(f), "--check"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "not valid YAML (line" in r.stderr and r.stderr.strip().count("\n") == 0


@pytest.mark.integration
def test_a_sweep_directory_resumes_only_as_itself(tmp_path):
    """``sweep DIR --resume`` takes the spec DIR's sweep.json holds (resumed for real in the killed-midway test);
    anything else about a directory is one line, exit 2, before any Ray cluster."""
    raw = {"name": "kt", "algorithms": ["maddpg"], "tasks": ["cn"], "seeds": 1, "train_modes": ["none"],
           "episodes": 1100}
    for name in ("kt", "renamed"):
        (tmp_path / "out" / name).mkdir(parents=True)
        (tmp_path / "out" / name / "sweep.json").write_text(json.dumps({"spec": raw}))
    (tmp_path / "empty").mkdir()
    cases = [(["out/kt"], "holds a started sweep: continue it with --resume"),
             (["empty", "--resume"], "is a directory without sweep.json"),
             (["out/renamed", "--resume"], "holds sweep 'kt' but is named 'renamed'"),
             (["out/kt", "--resume", "--out", "elsewhere"], "--out elsewhere differs from the parent of out/kt")]
    for args, needle in cases:
        r = cli_in_process(["sweep", *args], tmp_path)
        assert r.returncode == 2 and needle in r.stderr and r.stderr.count("\n") == 1, (args, r.stderr)
    r = cli_in_process(["sweep", "out/kt", "--check"], tmp_path)
    assert r.returncode == 0 and "main.maddpg-cn-s0-none-d1: 1100 episodes" in r.stdout, r.stderr


@pytest.mark.unit
def test_expansion_and_dependencies():
    spec = parse_spec(base(seeds=[3, 5], d=[0.5, 1.0]))
    keys = [t.key for t in spec.trials]
    assert len(keys) == len(set(keys)) == 2 * 2 * (1 + 2)  # d x seeds x (rma3c + maddpg none/chi*)
    for t in spec.trials:
        if t.train_mode == "chi*":
            dep = spec.trial(t.depends_on)
            assert (dep.algo, dep.task, dep.seed, dep.d) == ("rma3c", t.task, t.seed, t.d)
    assert {t.train_mode for t in spec.trials if t.algo == "rma3c"} == {"none"}


@pytest.mark.unit
@pytest.mark.parametrize("over, field, needle", [
    ({"episodes": 200}, "episodes", "rma3c trains nothing in 200 episodes: its first update comes after the replay "
                                    "warm-up of 25600 transitions (1024 episodes of 25 steps)"),
    ({"episodes": 1100, "settings": {"warmup_steps": 30000}}, "episodes", "(1200 episodes of 25 steps)"),
    ({"eval": {"modes": ["best-response"], "br_episodes": 500}}, "eval.br_episodes",
     "a best-response adversary trained 500 episodes is untrained"),
    ({"eval": {"modes": ["best-response"], "br_episodes": 500, "br_settings": {"warmup_steps": 20000}}},
     "eval.br_episodes", "its replay warm-up is 20000 transitions (800 episodes)"),
])
def test_a_budget_inside_the_replay_warm_up_is_refused(over, field, needle):
    """It used to run and report the untrained policy's return (the random policy's) as a result."""
    with pytest.raises(UserError) as e:
        parse_spec(base(**over), "s.yaml")
    msg = str(e.value)
    assert msg.startswith(f"s.yaml: {field}: ") and needle in msg and "\n" not in msg, msg


@pytest.mark.unit
def test_a_group_adds_to_the_top_level_mappings_instead_of_replacing_them():
    """A group with its own ``settings``/``eval`` used to drop the top-level ones silently (here: hidden and
    warmup_steps, so the groups' networks differed; the eval modes and br_episodes fell back to defaults)."""
    spec = parse_spec(base(algorithms=["rma3c", "maddpg"], train_modes=["none"], seeds=1,
                           settings={"warmup_steps": 5000, "hidden": [32, 32]},
                           algo_settings={"rma3c": {"gda_steps": 3}},
                           eval={"modes": ["none", "best-response"], "br_episodes": 1100},
                           groups=[{"name": "g", "settings": {"buffer_size": 200000}, "eval": {"runs": 2},
                                    "algo_settings": {"rma3c": {"adversary_lr": 0.01}}},
                                   {"name": "h", "settings": {"hidden": [8]}, "eval": {"modes": ["none"]}}]))
    by = {(t.group, t.algo): t for t in spec.trials}
    g = by["g", "rma3c"]
    assert g.settings == {"warmup_steps": 5000, "hidden": [32, 32], "buffer_size": 200000, "gda_steps": 3,
                          "adversary_lr": 0.01, "d": 1.0}
    assert (g.eval_modes, g.eval_runs, g.br_episodes) == (("none", "best-response"), 2, 1100)
    assert by["g", "maddpg"].settings == {"warmup_steps": 5000, "hidden": [32, 32], "buffer_size": 200000, "d": 1.0}
    h = by["h", "rma3c"]  # a key the group names replaces the top-level value
    assert h.settings["hidden"] == [8] and h.settings["warmup_steps"] == 5000 and h.eval_modes == ("none",)


@pytest.mark.unit
def test_mappo_is_skipped_on_competitive_tasks():
    spec = parse_spec(base(algorithms=["rma3c", "mappo"], tasks=["cn", "ka"], seeds=1))
    assert {(t.algo, t.task) for t in spec.trials} == {("rma3c", "cn"), ("rma3c", "ka"), ("mappo", "cn")}
    assert any("mappo on ka" in what for what, _ in spec.skipped)


@pytest.mark.unit
def test_shipped_sweep_files():
    paper = load_spec(ROOT / "sweeps" / "paper.yaml")
    # independently: main 4 tasks (MAPPO on cn, et), cnscale 2 tasks, budget 3 d on cn; 10 seeds
    main = 4 * 10 + 2 * 4 * 10 * 3 + 2 * 10 * 3
    cnscale = 2 * 10 + 2 * 2 * 10 * 3 + 2 * 10 * 3
    budget = 3 * (10 + 3 * 10 * 2)
    assert len(paper.trials) == main + cnscale + budget
    assert {t.task for t in paper.trials} == {"cn", "et", "ka", "pd", "cn4", "cn6"}
    assert {t.seed for t in paper.trials} == set(range(10))
    main_eval = [t for t in paper.trials if t.group == "main" and t.algo != "mappo"]
    assert all(set(t.eval_modes) == {"none", "noise", "chi*", "best-response"} for t in main_eval)
    assert all(t.eval_episodes == 2000 and t.eval_runs == 10 for t in paper.trials)
    for f in sorted((ROOT / "sweeps").glob("*.yaml")):  # every committed sweep file still parses
        if f.name == "bf16_parity.yaml" and bf16_unsupported():  # a CPU without bf16 units refuses it, one line
            with pytest.raises(UserError, match="no native bf16 units"):
                load_spec(f)
            continue
        assert load_spec(f).trials, f
    from rma3c_ray.orchestration.demo import DEMO_SPEC

    assert len(load_spec(DEMO_SPEC).trials) == 9


# ------------------------------------------------------------------------------------------ real sweeps
def _write_sweep(tmp_path: Path, **over) -> Path:
    data = {"name": "kt", "algorithms": ["rma3c", "maddpg"], "tasks": ["cn"], "seeds": 2, "train_modes": ["chi*"],
            "episodes": 40, "d": 0.5, "settings": TINY, "algo_settings": {"rma3c": {"gda_steps": 1}},
            "eval": {"modes": ["none", "chi*"], "episodes": 8, "runs": 2}, "checkpoint_every": 1}
    data.update(over)
    f = tmp_path / "sweep.yaml"
    f.write_text(yaml.safe_dump(data))
    return f


def _runs(db: Path, experiment: str):
    import mlflow

    mlflow.set_tracking_uri(f"sqlite:///{db}")
    kind = mlflow.get_experiment_by_name(experiment).tags.get("mlflow.experimentKind")
    assert kind == "custom_model_development"  # MLflow's UI opens the sweep's experiment on its runs
    return mlflow.search_runs(experiment_names=[experiment])


def _trial_runs(df):
    return df[df["tags.rma3c.role"] == "trial"]


def _mid_training(run_dir: Path) -> bool:
    """A checkpoint written, far from the end (30 iterations): not in its final save / MLflow upload."""
    try:
        return 2 <= int((run_dir / "latest").read_text().split("_")[1]) <= 15
    except (OSError, ValueError, IndexError):
        return False


def _sweep_caught_mid_training(tmp_path: Path, after_one_finished: bool, **popen):
    """A 4-trial sweep on 1 CPU (the RMA3C trainings first, 120 episodes each: long enough to be caught mid-way;
    the MADDPG chi* ones after them, 40: they only run on a resume), started in its own session; returns once a
    training is mid-way (and, if asked, another one has finished)."""
    f = _write_sweep(tmp_path, episodes={"rma3c": 120, "maddpg": 40})
    out = tmp_path / "out"
    cmd = CLI + ["sweep", str(f), "--out", str(out), "--num-cpus", "1"]
    p = subprocess.Popen(cmd, cwd=tmp_path, text=True, start_new_session=True, **popen)
    trials = out / "kt" / "trials"
    deadline = time.time() + 300
    while time.time() < deadline and p.poll() is None:
        started = [d for d in trials.glob("*") if not (d / "done.json").exists() and _mid_training(d)]
        if started and (not after_one_finished or list(trials.glob("*/done.json"))):
            break
        time.sleep(0.3)
    return f, cmd, p, out


def _kill_session(sid: int, timeout: float = 20.0) -> None:
    """SIGKILL every process of session ``sid`` (the driver was started with start_new_session) until none is left."""
    deadline = time.time() + timeout
    while time.time() < deadline:
        alive = []
        for stat in Path("/proc").glob("[0-9]*/stat"):
            try:
                fields = stat.read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[3]) == sid and fields[0] != "Z":  # fields after the name: state, ppid, pgrp, session
                alive.append(int(stat.parent.name))
        if not alive:
            return
        for pid in alive:
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        time.sleep(0.2)
    raise AssertionError(f"processes of session {sid} still alive after SIGKILL")


@pytest.mark.integration
@pytest.mark.slow
def test_sweep_killed_midway_resumes_to_one_run_per_trial(tmp_path):
    """SIGKILL the sweep driver while trainings run; --resume finishes every trial with exactly one FINISHED
    MLflow run, keeps the finished ones, continues the interrupted ones from their checkpoints, and never
    oversubscribes the cluster (4 trainings queue on 1 CPU); a finished chi* source left its copy in chi/."""
    # caught when one training finished and the next one has written a checkpoint
    f, cmd, p, out = _sweep_caught_mid_training(tmp_path, True, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    trials = out / "kt" / "trials"
    assert p.poll() is None, p.stdout.read()
    # the driver and every Ray process it started, at once (a crashed machine): a trial must not get to finish
    # in the seconds fate sharing would take to reach the workers
    _kill_session(p.pid)
    p.wait()
    before = {d.parent.name: json.loads(d.read_text()) for d in trials.glob("*/done.json")}
    interrupted = [d.name for d in trials.glob("*") if (d / "run.json").exists() and not (d / "done.json").exists()]
    assert before and interrupted
    # a finished RMA3C run's chi* copy is there at once, not only when its stage ends: a chunk cut off keeps it
    assert sorted(d.name for d in (out / "kt" / "chi").iterdir()) == sorted(k for k in before if ".rma3c-" in k)
    db = tmp_path / "mlflow.db"
    df = _trial_runs(_runs(db, "sweep-kt"))
    assert "RUNNING" in set(df["status"])  # a SIGKILLed driver cannot close its runs: --resume does

    # an orphan: a RUNNING child run no trial owns (a driver killed between create and record)
    from mlflow.tracking import MlflowClient

    client = MlflowClient(f"sqlite:///{db}")
    meta = json.loads((out / "kt" / "sweep.json").read_text())
    orphan = client.create_run(meta["experiment_id"], tags={"mlflow.parentRunId": meta["parent_run_id"]}).info.run_id

    # resuming into another MLflow store (it used to go to the sweep's own store without a word): one line
    r = subprocess.run(cmd + ["--resume", "--tracking-uri", f"sqlite:///{tmp_path / 'other.db'}"], cwd=tmp_path,
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "differs (leave it out to resume there)" in r.stderr, r.stderr[-1500:]
    assert r.stderr.count("\n") == 1 and not (tmp_path / "other.db").exists()
    # the sweep's directory names the sweep to resume as well as its file does (the spec it stored)
    resume = CLI + ["sweep", str(out / "kt"), "--resume", "--num-cpus", "1"]
    r = subprocess.run(resume, cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    summary = json.loads(r.stdout.strip().splitlines()[-1])
    assert summary["status"] == "FINISHED" and summary["trainings_done"] == 4 and summary["evaluations_done"] == 4
    assert summary["max_concurrent_trainings"] == 1 and summary["max_concurrent_evaluations"] == 1

    df = _runs(db, "sweep-kt")
    trial_df = _trial_runs(df)
    keys = [t.key for t in load_spec(f).trials]
    assert sorted(trial_df["tags.trial"]) == sorted(keys)  # exactly one run per trial, no duplicates
    assert set(trial_df["status"]) == {"FINISHED"}
    assert client.get_run(orphan).info.status == "FAILED"
    assert "orphaned" in client.get_run(orphan).data.tags["failure_reason"]
    parent = df[df["tags.rma3c.role"] == "sweep"]
    assert len(parent) == 1 and parent["status"].iloc[0] == "FINISHED"
    assert set(trial_df["tags.mlflow.parentRunId"]) == {parent["run_id"].iloc[0]}
    for k, d in before.items():  # finished trials were not rerun
        assert json.loads((trials / k / "done.json").read_text())["started"] == d["started"]
    for k in interrupted:  # interrupted ones continued from a checkpoint, in the same run, without gaps
        run = trial_df[trial_df["tags.trial"] == k].iloc[0]
        assert run["tags.resumed_from"].startswith(str(trials / k / "checkpoints"))
        steps = [m.step for m in client.get_metric_history(run["run_id"], "episodes_lifetime")]
        assert steps == list(range(1, len(steps) + 1))
    for m in ("none", "chistar"):
        assert trial_df[f"metrics.test/{m}/mean"].notna().all()
    # (a finished sweep resumed again runs nothing: tests/test_secrets.py, which resumes one anyway)


@pytest.mark.integration
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["sigterm", "ctrl-c"])
def test_a_live_sweep_refuses_a_second_driver_and_sigterm_to_its_group_is_one_line(tmp_path, sig):
    """While a sweep runs, ``sweep --resume`` of it from another process is refused in one line (before: it ran
    the same trials again, and Tune printed a traceback for each one it found busy). Then a scheduler's stop:
    SIGTERM to the driver and every Ray process it started. The driver says one line and exits 130 within
    seconds, its MLflow runs closed (KILLED, resumable), not RUNNING. (Before: Tune's exit hook retried the dead
    GCS for 60 s, then a C++ error line and exit 1.) Ctrl-C (SIGINT to the group) ends the same way (before:
    Tune's own SIGINT handler ended the stage and the sweep reported its trials FAILED)."""
    _, cmd, p, out = _sweep_caught_mid_training(tmp_path, False, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    assert p.poll() is None, p.stderr.read()
    if sig == signal.SIGTERM:
        second = subprocess.run(cmd + ["--resume"], cwd=tmp_path, capture_output=True, text=True, timeout=120)
        assert second.returncode == 2 and second.stderr.count("\n") == 1 and "is in use" in second.stderr, \
            second.stderr[-2000:]
        assert p.poll() is None  # the first driver goes on
    os.killpg(p.pid, sig)
    _, err = p.communicate(timeout=120)
    assert p.returncode == 130, err[-2000:]
    assert err.strip().splitlines()[-1] == "rma3c-ray: interrupted" and "GCS" not in err, err[-2000:]
    df = _runs(tmp_path / "mlflow.db", "sweep-kt")
    assert len(_trial_runs(df)) >= 1 and "RUNNING" not in set(df["status"])
    assert set(df[df["tags.rma3c.role"] == "sweep"]["status"]) == {"KILLED"}


def _tune_trial_processes(cluster) -> list[int]:
    """Pids of the cluster's Ray workers running a Tune trial (a killed driver's jobs, until Ray reaps them):
    children of the cluster's raylets (other Ray clusters on the machine have their own)."""
    from ray._private import ray_constants

    raylets = {n.all_processes[ray_constants.PROCESS_TYPE_RAYLET][0].process.pid for n in cluster.list_all_nodes()}
    pids = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            name, rest = stat.read_text().rsplit(")", 1)
            text = (stat.parent / "cmdline").read_bytes().decode(errors="replace")
        except OSError:
            continue
        if int(rest.split()[1]) in raylets and text.startswith(("ray::ImplicitFunc", "ray::sweep_job")):
            pids.append(int(stat.parent.name))
    return pids


@pytest.mark.integration
@pytest.mark.slow
def test_sweep_on_two_nodes_without_a_shared_filesystem(tmp_path, mlflow_server, monkeypatch):
    """A sweep on a two-node ray.cluster_utils.Cluster (1 CPU each) whose jobs share no filesystem: each works in
    a node-local scratch directory, deleted when the job ends, and everything later stages need travels through
    a real MLflow server on PostgreSQL with a proxied artifact store. Trainings spread over both nodes; the
    baseline w/ chi* trains against the RMA3C run's logged model; evaluation (clean, chi*, the stronger of two
    best responses, whose trainer runs a remote env runner inside the job's placement group) and the report work;
    the driver is SIGKILLed mid-training and --resume continues the interrupted training from its snapshot, in
    the same MLflow run."""
    from mlflow.tracking import MlflowClient
    from ray.cluster_utils import Cluster

    from rma3c_ray.checkpoints import KEY_ENV

    # every node holds the signing key (their raylets inherit it): snapshots come back only signed (issue #34)
    monkeypatch.setenv(KEY_ENV, "two-node-key")
    uri = mlflow_server["uri"]
    client = MlflowClient(uri)
    br = {k: TINY[k] for k in ("warmup_steps", "buffer_size", "train_batch_size_per_learner", "steps_per_iteration")}
    # a snapshot every 3 iterations (each is an upload through the server): the iterations after the last one
    # are run again on resume, and logged once (the metrics wait for the snapshot that holds them)
    f = _write_sweep(tmp_path, name="nofs", seeds=[1], train_modes=["none", "chi*"], episodes=120, checkpoint_every=3,
                     eval={"modes": ["none", "chi*", "best-response"], "episodes": 4, "runs": 1, "br_episodes": 12,
                           "br_restarts": 2, "br_settings": {**br, "gda_steps": 1, "num_env_runners": 1}})
    out, scratch = tmp_path / "out", tmp_path / "scratch"
    # each node its own model cache and scratch root, as on separate machines (their raylets' environment; the
    # driver's cache is a third), so a file one node leaves for another cannot make the test pass (issue #33)
    own = {n: {"RMA3C_RAY_CACHE": str(tmp_path / f"cache-{n}"), "RMA3C_RAY_SCRATCH": str(tmp_path / f"scratch-{n}")}
           for n in ("head", "worker")}
    monkeypatch.setenv("RMA3C_RAY_CACHE", str(tmp_path / "cache-driver"))
    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 1, "include_dashboard": False,
                                                            "env_vars": own["head"]})
    try:
        cluster.add_node(num_cpus=1, env_vars=own["worker"])
        cluster.wait_for_nodes()
        cmd = CLI + ["sweep", str(f), "--out", str(out), "--address", cluster.address, "--tracking-uri", uri,
                     "--no-shared-fs", "--scratch", str(scratch)]
        p = subprocess.Popen(cmd, cwd=tmp_path, text=True, start_new_session=True, stdout=subprocess.PIPE,
                             stderr=subprocess.STDOUT)
        # caught when a training has uploaded a snapshot holding a checkpoint (and is far from its end)
        deadline, caught = time.time() + 300, None
        while time.time() < deadline and p.poll() is None and caught is None:
            exp = client.get_experiment_by_name("sweep-nofs")
            runs = client.search_runs([exp.experiment_id], "tags.`rma3c.role` = 'trial'") if exp else []
            for r in runs:
                held = r.data.tags.get("rma3c.state", "- -").split()[1]
                if held.startswith("ckpt_") and 3 <= int(held[5:]) <= 15:
                    caught = r
            time.sleep(0.3)
        assert caught is not None and p.poll() is None, p.stdout.read() if p.poll() is not None else "not caught"
        _kill_session(p.pid)
        p.wait()
        first_output = p.stdout.read()
        deadline = time.time() + 60  # the killed driver's trial workers are reaped by Ray
        while _tune_trial_processes(cluster) and time.time() < deadline:
            time.sleep(0.5)
        assert not _tune_trial_processes(cluster)
        held = client.get_run(caught.info.run_id).data.tags["rma3c.state"].split()[1]

        r = subprocess.run(cmd[:-3] + ["--resume", "--json"], cwd=tmp_path, capture_output=True, text=True,
                           timeout=900)
        assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
        summary = json.loads(r.stdout)
        assert summary["status"] == "FINISHED" and summary["no_shared_fs"] is True
        assert summary["trainings_done"] == 3 and summary["evaluations_done"] == 3
        assert summary["max_concurrent_trainings"] == 2  # capacity 2 CPUs: the two first-stage trainings at once
    finally:
        cluster.shutdown()

    # no job needed Tune's retry (a failed first attempt, hidden by the retry, used to pass)
    assert "RETRY" not in first_output and "RETRY" not in r.stderr, (first_output + r.stderr)[-3000:]
    # each node worked in its own scratch root and left nothing there; --scratch (overridden on both) unused
    for n in own:
        assert (tmp_path / f"scratch-{n}").is_dir()
        left = [q for q in (tmp_path / f"scratch-{n}").rglob("*") if q.is_file()]
        assert not left, left[:5]
    assert not scratch.exists() or not [q for q in scratch.rglob("*") if q.is_file()]
    # the baseline's node fetched the RMA3C model into its own cache
    assert any((tmp_path / f"cache-{n}" / "models").is_dir() for n in own)
    # nothing of a job stayed on a node, or went to the driver's output directory
    assert {q.name for q in (out / "nofs").iterdir()} <= {"sweep.json", "summary.json", "tune"}
    trial_runs = [x for x in client.search_runs([client.get_experiment_by_name("sweep-nofs").experiment_id])
                  if x.data.tags.get("rma3c.role") == "trial" and x.info.status == "FINISHED"]
    keys = [t.key for t in load_spec(f).trials]
    assert sorted(x.data.tags["trial"] for x in trial_runs) == sorted(keys)  # one finished run per trial
    assert len({x.data.tags["node_id"] for x in trial_runs}) == 2  # spread over both nodes
    by_key = {x.data.tags["trial"]: x for x in trial_runs}
    resumed = by_key[caught.data.tags["trial"]]
    assert resumed.info.run_id == caught.info.run_id  # the same MLflow run continued ...
    assert resumed.data.tags["resumed_from"].endswith(f"checkpoints/{held}")  # ... from its snapshot
    steps = [m.step for m in client.get_metric_history(resumed.info.run_id, "episodes_lifetime")]
    assert steps == list(range(1, len(steps) + 1))  # every iteration logged once, none lost
    base = by_key[next(k for k in keys if k.endswith("chistar-d0.5"))]
    rma3c = by_key[next(k for k in keys if ".rma3c-" in k)]
    assert base.data.tags["chi_star_model"] == rma3c.data.tags["model/policy"]  # chi* came from the RMA3C model
    for x in trial_runs:
        for m in ("none", "chistar", "best_response"):
            assert f"test/{m}/mean" in x.data.metrics, (x.data.tags["trial"], m)
        files = {a.path for a in client.list_artifacts(x.info.run_id, "eval")}
        assert {"eval/best_response_adversary", "eval/best_response_adversary_r1"} <= files
        # the strongest of the 2 restarts was chosen on selection episodes, each restart's mean logged beside it
        assert {f"test/best_response/restart_select_mean_r{r}" for r in (0, 1)} <= set(x.data.metrics)
        snap = [a.path for a in client.list_artifacts(x.info.run_id, "state")]  # the latest snapshot alone
        assert snap == [f"state/{x.data.tags['rma3c.state'].split()[2]}"], snap
    rep = cli_in_process(["report", str(out / "nofs"), "--out", str(tmp_path / "report")], tmp_path)  # no Ray
    assert rep.returncode == 0, rep.stderr[-2000:]
    records = json.loads((tmp_path / "report" / "trials.json").read_text())
    assert len(records["runs"]) == 3 and records["counts"]["missing_or_unfinished"] == 0
    assert not records["missing_tests"], records["missing_tests"]


@pytest.mark.integration
def test_no_shared_fs_needs_a_tracking_server(tmp_path):
    """--no-shared-fs on a file store (sqlite: only this machine sees it) is one line, before Ray starts."""
    f = _write_sweep(tmp_path, name="nofs")
    r = subprocess.run(CLI + ["sweep", str(f), "--out", str(tmp_path / "out"), "--no-shared-fs"], cwd=tmp_path,
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "needs an MLflow tracking server" in r.stderr, r.stderr
    assert not (tmp_path / "out").exists() and not (tmp_path / "mlflow.db").exists()


_side_by_side = side_by_side


@pytest.mark.integration
@pytest.mark.slow
def test_env_runner_actors_are_inside_each_jobs_reservation(tmp_path):
    """Each training with num_env_runners: 1 starts an env-runner actor (1 CPU) besides its own process. Tune
    used to reserve the process only: on 2 CPUs two trainings started, their env runners found no CPU, and the
    sweep waited forever. Now a training's placement group holds both: one at a time, and it finishes."""
    from rma3c_ray.orchestration.sweep.jobs import job_bundles

    settings = {k: v for k, v in TINY.items() if k != "gda_steps"} | {"num_env_runners": 1}
    f = _write_sweep(tmp_path, name="pg", algorithms=["maddpg"], seeds=2, train_modes=["none"], episodes=16,
                     settings=settings, algo_settings={}, eval={"modes": ["none"], "episodes": 4, "runs": 1})
    t = load_spec(f).trials[0]
    assert job_bundles(t, 1, training=True) == [{"CPU": 1}, {"CPU": 1}]
    assert job_bundles(t, 1, training=False) == [{"CPU": 1}]
    r = subprocess.run(CLI + ["sweep", str(f), "--num-cpus", "2", "--json"], cwd=tmp_path, capture_output=True,
                       text=True, timeout=400)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-3000:]
    summary = json.loads(r.stdout)
    assert summary["trainings_done"] == 2 and summary["evaluations_done"] == 2
    assert summary["max_concurrent_trainings"] == 1  # what fits: 2 CPUs per training on 2 CPUs
    assert summary["max_concurrent_evaluations"] == 2  # evaluations run in their process alone


@pytest.mark.integration
def test_unreachable_ray_address_is_one_line_and_writes_nothing(tmp_path):
    f = _write_sweep(tmp_path, name="unreach")
    cmd = CLI + ["sweep", str(f), "--address", "127.0.0.1:9"]
    # the second: --num-cpus with --address used to be dropped without a word
    (r, seconds), (r2, _) = _side_by_side([cmd, cmd + ["--num-cpus", "2"]], tmp_path, 120)
    assert r.returncode == 2 and seconds < 60
    assert "cannot reach Ray at '127.0.0.1:9'" in r.stderr and "Traceback" not in r.stderr
    assert r.stderr.strip().count("\n") == 0
    assert r2.returncode == 2 and "--num-cpus sizes the local cluster" in r2.stderr and r2.stderr.count("\n") == 1
    assert not (tmp_path / "sweeps_out").exists() and not (tmp_path / "mlflow.db").exists()


@pytest.mark.integration
def test_unusable_tracking_uri_is_one_line_and_writes_nothing(tmp_path):
    f = _write_sweep(tmp_path, name="badtrack")
    # no such store; a server that is not there; a database server that is not there (MLflow's store retried it
    # for 101 s with a warning each time) and one that is, without the database
    uris = ("bogus://x", "http://127.0.0.1:9", "postgresql://postgres:s3cret PW@127.0.0.1:9/test",
            "postgresql://postgres@127.0.0.1:5432/rma3c_no_such_db")
    cmds = [CLI + ["sweep", str(f), "--num-cpus", "1", "--tracking-uri", uri] for uri in uris]
    for uri, (r, seconds) in zip(uris, _side_by_side(cmds, tmp_path, 180)):
        lines = r.stderr.strip().splitlines()
        # a password on the command line also gets the one-line warning that it shows in ps
        warned = lines[:-1] == ["rma3c-ray: warning: a URL with a password on the command line shows in ps (and in "
                                "Ray's job list): give it in $MLFLOW_TRACKING_URI / $OPTUNA_STORAGE instead"]
        assert r.returncode == 2 and "MLflow tracking URI" in lines[-1], r.stderr
        assert (warned if "s3cret" in uri else len(lines) == 1), r.stderr
        assert "s3cret" not in r.stderr and "WARNING" not in r.stderr and "Traceback" not in r.stderr
        assert seconds < 90
    assert not (tmp_path / "sweeps_out").exists()


@pytest.mark.integration
def test_seeds_select_a_chunk_of_the_file(tmp_path, capsys):
    from rma3c_ray.cli import main

    f = _write_sweep(tmp_path, name="chunk", seeds=3)
    assert main(["sweep", str(f), "--check", "--seeds", "0,2"]) == 0
    listed = [line.split(":")[0] for line in capsys.readouterr().out.splitlines() if line.startswith("main.")]
    assert listed == [t.key for t in load_spec(f).trials if t.seed in (0, 2)] and len(listed) == 4
    # groups too; a chunk keeps the group its chi* tests need (robust.yaml's chi_group: paper)
    robust = str(ROOT / "sweeps" / "robust.yaml")
    assert main(["sweep", robust, "--check", "--seeds", "0", "--groups", "paper,authors"]) == 0
    listed = [line.split(":")[0] for line in capsys.readouterr().out.splitlines() if "-s0-" in line]
    assert listed == ["paper.maddpg-cn-s0-none-d1", "paper.rma3c-cn-s0-none-d1", "authors.rma3c-cn-s0-none-d1"]
    assert main(["sweep", robust, "--check", "--groups", "authors"]) == 2
    assert "chi* tests need group(s) paper in the same chunk" in capsys.readouterr().err
    assert main(["sweep", robust, "--check", "--seeds", "0", "--groups", "variant", "--train-chi"]) == 0
    assert capsys.readouterr().out.splitlines()[:2] == [  # the chi* source first, without tests
        "paper.rma3c-cn-s0-none-d1: 30000 episodes, for its chi* adversaries only, no tests",
        "variant.rma3c-cn-s0-none-d1: 30000 episodes, eval none, noise, own, noise+own, chi*, best-response"]
    bad = {"5": "--seeds 5: not in sweep 'chunk' (it has: 0,1,2)", "1,1": "listed twice",
           "0,": "comma-separated seeds", "-1": "a seed must lie in"}
    runs = _side_by_side([CLI + ["sweep", str(f), "--check", "--seeds", b] for b in bad], tmp_path, 120)
    for (value, needle), (r, _) in zip(bad.items(), runs):
        assert r.returncode == 2 and needle in r.stderr and r.stderr.count("\n") == 1, (value, r.stderr)


@pytest.mark.integration
def test_a_chunk_takes_chi_star_from_an_earlier_sweeps_copies(demo, tmp_path):
    """The demo sweep keeps its chi* adversaries under chi/<key>/ (the final policy.pt + manifest); a chunk of
    another sweep that does not run its chi group takes them with --chi-from, and its baseline trains and is
    tested against exactly those adversaries. Without them, or with a tampered copy, the chunk is refused in one
    line before anything runs; a resume cannot switch them."""
    from rma3c_ray.checkpoints import verify

    chi = demo["sweep"] / "chi"
    keys = [f"main.rma3c-cn-s{s}-none-d0.25" for s in range(3)]
    assert sorted(p.name for p in chi.iterdir()) == keys
    for k in keys:
        verify(chi / k)
        final = Path(json.loads((demo["sweep"] / "trials" / k / "done.json").read_text())["checkpoint"])
        assert (chi / k / "policy.pt").read_bytes() == (final / "policy.pt").read_bytes()
    f = _write_sweep(tmp_path, name="reuse", seeds=1, d=0.25, episodes=24, chi_group="main",
                     groups=[{"name": "main", "algorithms": ["rma3c"]}, {"name": "b", "algorithms": ["maddpg"]}],
                     eval={"modes": ["chi*"], "episodes": 8, "runs": 1})
    bad = tmp_path / "bad"
    shutil.copytree(chi, bad)
    (bad / keys[0] / "policy.pt").write_bytes((bad / keys[0] / "policy.pt").read_bytes() + b"x")
    cmd = CLI + ["sweep", str(f), "--groups", "b", "--num-cpus", "1"]
    refused = {"": f"or their adversaries from --chi-from, or --train-chi (missing: {keys[0]})",
               str(bad): "policy.pt does not match its sha256", str(tmp_path / "nope"): "not a directory"}
    runs = _side_by_side([cmd + (["--chi-from", d] if d else []) for d in refused], tmp_path, 120)
    for (d, needle), (r, _) in zip(refused.items(), runs):
        assert r.returncode == 2 and needle in r.stderr and r.stderr.count("\n") == 1, (d, r.stderr)
    assert not (tmp_path / "sweeps_out").exists()
    r = subprocess.run(cmd + ["--chi-from", str(chi), "--json"], cwd=tmp_path, capture_output=True, text=True,
                       timeout=600)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    assert json.loads(r.stdout)["status"] == "FINISHED"
    root, key = tmp_path / "sweeps_out" / "reuse", "b.maddpg-cn-s0-chistar-d0.25"
    assert json.loads((root / "sweep.json").read_text())["chi_from"] == str(chi)
    meta = json.loads((root / "trials" / key / "run.json").read_text())
    assert meta["perturb_source"] == str(chi / keys[0])
    assert (root / "trials" / key / "chi_star/policy.pt").read_bytes() == (chi / keys[0] / "policy.pt").read_bytes()
    assert json.loads((root / "eval" / key / "chistar.json").read_text())["perturb"] == f"adversary:{chi / keys[0]}"
    assert not (root / "chi").exists()  # it trained no chi* of its own
    r = subprocess.run(cmd + ["--resume", "--chi-from", str(bad)], cwd=tmp_path, capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 2 and "--chi-from" in r.stderr and "differs" in r.stderr, r.stderr
    r = subprocess.run(cmd + ["--resume", "--train-chi"], cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "started without --train-chi" in r.stderr and r.stderr.count("\n") == 1, r.stderr


@pytest.mark.integration
def test_train_chi_trains_a_chunks_chi_star_sources_without_reporting_them(tmp_path):
    """--train-chi: a chunk without its chi group trains that group's RMA3C run of its seed for the adversary
    alone (no tests; first, so the chi* baseline can train against it), keeps the copy under chi/ for later
    chunks, and its report holds only the chunk's own trials, so it merges with the chunk that reported the
    RMA3C run. A resume keeps the flag (test_a_chunk_takes_chi_star...: it cannot be added there) and the
    sources it trained: a --chi-from directory that holds one of them by then is refused."""
    import mlflow
    from rma3c_ray.checkpoints import verify

    f = _write_sweep(tmp_path, name="tc", seeds=1, episodes=24, d=0.25, chi_group="main",
                     groups=[{"name": "main", "algorithms": ["rma3c"]}, {"name": "b", "algorithms": ["maddpg"]}],
                     eval={"modes": ["none", "chi*"], "episodes": 8, "runs": 1})
    chi_key, key = "main.rma3c-cn-s0-none-d0.25", "b.maddpg-cn-s0-chistar-d0.25"
    given = tmp_path / "copies"  # empty for now: the chunk trains its chi* source itself
    given.mkdir()
    r = subprocess.run(CLI + ["sweep", str(f), "--groups", "b", "--train-chi", "--chi-from", str(given),
                              "--num-cpus", "1", "--json"], cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    summary = json.loads(r.stdout)
    assert summary["status"] == "FINISHED" and "1 of the trainings for their chi* adversaries alone" in r.stderr
    assert (summary["trainings_done"], summary["chi_only_trainings"], summary["evaluations_done"]) == (2, 1, 1)
    root = tmp_path / "sweeps_out" / "tc"
    record = json.loads((root / "sweep.json").read_text())
    assert record["train_chi"] is True
    assert [(t["key"], t["chi_only"], t["eval_modes"]) for t in record["trials"]] == [
        (chi_key, True, []), (key, False, ["none", "chi*"])]
    verify(root / "chi" / chi_key)
    final = Path(json.loads((root / "trials" / chi_key / "done.json").read_text())["checkpoint"])
    assert (root / "chi" / chi_key / "policy.pt").read_bytes() == (final / "policy.pt").read_bytes()
    origin = json.loads((root / "chi" / chi_key / "origin.json").read_text())  # a retrained source says so
    assert origin == {"trial": chi_key, "chi_only": True, "sweep": "tc",
                      "run_id": json.loads((root / "trials" / chi_key / "run.json").read_text())["mlflow_run_id"]}
    assert not (root / "eval" / chi_key).exists()
    assert json.loads((root / "eval" / key / "chistar.json").read_text())["perturb"] == f"adversary:{final}"
    mlflow.set_tracking_uri(f"sqlite:///{tmp_path / 'mlflow.db'}")
    tags = {r.data.tags["trial"]: r.data.tags for r in mlflow.search_runs(
        experiment_names=[record["experiment"]], output_format="list") if r.data.tags.get("rma3c.role") == "trial"}
    assert tags[chi_key].get("chi_only") == "true" and "chi_only" not in tags[key]
    rep = cli_in_process(["report", str(root), "--out", str(tmp_path / "report")], tmp_path)  # no Ray in it
    assert rep.returncode == 0, rep.stderr[-2000:]
    records = json.loads((tmp_path / "report" / "trials.json").read_text())
    assert [x["key"] for x in records["runs"]] == [key] and [x["key"] for x in records["planned"]] == [key]
    assert records["counts"]["expected"] == 1 and records["counts"]["extra_not_in_sweep_json"] == 0
    assert (records["counts"]["runs_found"], records["counts"]["chi_only_left_out"]) == (1, 1)
    assert "left out: 1 run(s) trained only for their chi" in (tmp_path / "report" / "report.md").read_text()
    assert records["counts"]["missing_or_unfinished"] == 0 and not records["missing_tests"]
    shutil.copytree(root / "chi" / chi_key, given / chi_key)
    r = subprocess.run(CLI + ["sweep", str(f), "--resume"], cwd=tmp_path, capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 2 and f"it trained chi* for {chi_key} itself, now it would for none" in r.stderr, r.stderr
    shutil.rmtree(given / chi_key)
    r = subprocess.run(CLI + ["sweep", str(f), "--resume"], cwd=tmp_path, capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]  # kept: without it the chunk would be refused (no group main)
    assert "nothing left to run" in r.stdout + r.stderr  # and, every job done, it started no Ray cluster


@pytest.mark.integration
def test_resume_needs_the_same_file_and_a_sweep(tmp_path):
    f = _write_sweep(tmp_path, name="rs")
    r = subprocess.run(CLI + ["sweep", str(f), "--resume"], cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "nothing to resume" in r.stderr


@pytest.mark.unit
def test_every_job_reserves_the_actors_it_starts_and_check_refuses_what_cannot_be_placed(tmp_path, capsys):
    """Issue #33 item 4: an evaluation's best-response trainer with ``br_settings: {num_env_runners: 1}`` started an
    env runner outside its job's placement group ("placement group bundle index 1 is invalid", on every attempt)
    after ``--check`` passed. The job now reserves it, and --check (as a run) refuses a job the cluster cannot
    hold instead of letting Tune wait for it."""
    from rma3c_ray.cli import main
    from rma3c_ray.orchestration.sweep.jobs import job_bundles

    br = {k: TINY[k] for k in ("warmup_steps", "buffer_size", "train_batch_size_per_learner", "steps_per_iteration")}
    f = _write_sweep(tmp_path, name="pg", algorithms=["rma3c"], train_modes=["none"], seeds=1,
                     eval={"modes": ["none", "best-response"], "episodes": 4, "runs": 1, "br_episodes": 12,
                           "br_settings": {**br, "gda_steps": 1, "num_env_runners": 1}})
    [t] = load_spec(f).trials
    assert job_bundles(t, 1.0, training=False) == [{"CPU": 1.0}, {"CPU": 1}]
    assert job_bundles(t, 1.0, training=True) == [{"CPU": 1.0}]  # TINY trains with env runners in the job's process
    assert main(["sweep", str(f), "--check", "--num-cpus", "2"]) == 0
    capsys.readouterr()
    assert main(["sweep", str(f), "--check", "--num-cpus", "1"]) == 2
    err = capsys.readouterr().err
    assert "cannot place eval:main.rma3c-cn-s0-none-d0.5 needs 2 CPUs (2 bundles, the largest 1)" in err, err
    assert err.count("\n") == 1


@pytest.mark.unit
def test_a_clean_training_is_shared_across_budgets_and_threat_models():
    """MADDPG under none at two budgets and two threat models is one training; RMA3C (its own adversary reads d)
    and a baseline under noise are not shared; a chunk without the owner trains its trials itself."""
    spec = select_chunk(parse_spec(base(seeds=1, train_modes=["none", "noise"], d=[0.25, 0.5],
                                        groups=[{"name": "abs"},
                                                {"name": "std", "settings": {"perturb_scope": "informative",
                                                                             "d_units": "std"}}])))
    by = {t.key: t.trained_by for t in spec.trials}
    owner = "abs.maddpg-cn-s0-none-d0.25"
    assert by[owner] == "" and {k for k, v in by.items() if v} == {
        "abs.maddpg-cn-s0-none-d0.5", "std.maddpg-cn-s0-none-d0.25", "std.maddpg-cn-s0-none-d0.5"}
    assert set(v for v in by.values() if v) == {owner}
    assert not any(by[k] for k in by if "rma3c" in k or "-noise-" in k)
    alone = select_chunk(parse_spec(base(seeds=1, train_modes=["none"], d=[0.25, 0.5],
                                         groups=[{"name": "abs"}, {"name": "std"}])), groups=["std"])
    assert [t.trained_by for t in alone.trials if t.algo == "maddpg"] == ["", "std.maddpg-cn-s0-none-d0.25"]


@pytest.mark.integration
def test_a_shared_training_is_trained_once_and_tested_under_each_groups_threat_model(tmp_path):
    """Two groups (d 0.25 absolute; d 0.5 per-coordinate std, comm channel left out) of one clean MADDPG: one
    training job; both trials get a FINISHED run with the training's curve and params of their own threat
    model; each is tested under its own (the noise tests differ, the clean ones agree); the report has both."""
    from mlflow.tracking import MlflowClient

    f = _write_sweep(tmp_path, name="share", seeds=1, algorithms=["maddpg"], train_modes=["none"], d=0.25,
                     eval={"modes": ["none", "noise"], "episodes": 16, "runs": 1},
                     groups=[{"name": "abs"}, {"name": "std", "d": 0.5,
                                                "settings": {"perturb_scope": "informative", "d_units": "std"}}])
    r = subprocess.run(CLI + ["sweep", str(f), "--num-cpus", "1", "--json"], cwd=tmp_path, capture_output=True,
                       text=True, timeout=600)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    assert "1 share another group's identical training" in r.stdout + r.stderr
    root = tmp_path / "sweeps_out" / "share"
    a, b = "abs.maddpg-cn-s0-none-d0.25", "std.maddpg-cn-s0-none-d0.5"
    done_a, done_b = (json.loads((root / "trials" / k / "done.json").read_text()) for k in (a, b))
    assert done_b["trained_by"] == a and done_b["checkpoint"] == done_a["checkpoint"]
    assert not (root / "trials" / b / "checkpoints").exists()  # nothing trained there
    client = MlflowClient(f"sqlite:///{tmp_path / 'mlflow.db'}")
    ra, rb = client.get_run(done_a["run_id"]), client.get_run(done_b["run_id"])
    assert rb.info.status == "FINISHED" and rb.data.tags["trained_by_run"] == ra.info.run_id
    assert (rb.data.params["d"], rb.data.params["perturb_scope"], rb.data.params["d_units"]) == \
        ("0.5", "informative", "std")
    assert (ra.data.params["d"], ra.data.params["perturb_scope"]) == ("0.25", "all")
    curve = [(m.step, m.value) for m in client.get_metric_history(ra.info.run_id, "episode_return_mean")]
    assert curve and [(m.step, m.value) for m in client.get_metric_history(rb.info.run_id,
                                                                            "episode_return_mean")] == curve
    ev = {k: {m: json.loads((root / "eval" / k / f"{m}.json").read_text())["mean"] for m in ("none", "noise")}
          for k in (a, b)}
    assert ev[a]["none"] == pytest.approx(ev[b]["none"])  # one policy, the same clean test seeds
    assert ev[a]["noise"] != pytest.approx(ev[b]["noise"])  # each under its own budget and threat model
    assert rb.data.metrics["test/noise/mean"] == pytest.approx(ev[b]["noise"])
    rep = subprocess.run(CLI + ["report", str(root), "--out", str(tmp_path / "rep"), "--tracking-uri",
                                f"sqlite:///{tmp_path / 'mlflow.db'}"], cwd=tmp_path, capture_output=True,
                         text=True, timeout=300)
    assert rep.returncode == 0, rep.stderr[-2000:]
    rows = json.loads((tmp_path / "rep" / "trials.json").read_text())["runs"]
    assert {(x["group"], x["d_units"]) for x in rows} == {("abs", "abs"), ("std", "std")}


@pytest.mark.integration
def test_a_shared_training_is_adopted_through_mlflow_without_a_shared_filesystem(tmp_path):
    """--no-shared-fs keeps the sweep's record in MLflow tags: the adopting trial's run gets the done record (in
    its DONE tag, pointing at the training's model URI), the training's metric history and its own params, and
    the training's tests stay with the training's run; a second call adopts nothing more."""
    from mlflow.tracking import MlflowClient

    from rma3c_ray.orchestration.sweep.jobs import adopt_training
    from rma3c_ray.orchestration.sweep.state import DONE_TAG, MlflowSweepState

    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    client = MlflowClient(uri)
    exp = client.create_experiment("s")
    parent = client.create_run(exp, tags={"rma3c.role": "sweep"}).info.run_id
    spec = select_chunk(parse_spec({"name": "s", "algorithms": ["maddpg"], "tasks": ["cn"], "seeds": [0],
                                    "train_modes": ["none"], "episodes": 1100, "d": [0.25, 0.5]}))
    owner, shared = spec.trials
    assert shared.trained_by == owner.key
    src = client.create_run(exp, tags={"mlflow.parentRunId": parent, "trial": owner.key, "group": "default",
                                       "algo": "maddpg", "task": "cn", "seed": "0", "rma3c.role": "trial",
                                       "model/policy": "models:/m-1", "rma3c.eval/none": "{}"}).info.run_id
    for step in (1, 2, 3):
        client.log_metric(src, "episode_return_mean", -600.0 + step, step=step)
    client.log_metric(src, "test/none/mean", -500.0)
    record = {"run_id": src, "checkpoint": "models:/m-1", "started": 1.0, "ended": 2.0}
    client.set_tag(src, DONE_TAG, json.dumps(record))
    sd = MlflowSweepState(client, exp, parent)
    ctx = {"tracking_uri": uri, "no_shared_fs": True}
    adopt_training(sd, shared, ctx)
    sd.refresh()
    got = sd.done(shared.key)
    assert got["trained_by"] == owner.key and got["checkpoint"] == "models:/m-1" and got["run_id"] != src
    run = client.get_run(got["run_id"])
    assert run.info.status == "FINISHED" and run.data.tags["trial"] == shared.key and run.data.params["d"] == "0.5"
    assert [m.value for m in client.get_metric_history(run.info.run_id, "episode_return_mean")] == [-599, -598, -597]
    assert "test/none/mean" not in run.data.metrics and "rma3c.eval/none" not in run.data.tags
    adopt_training(sd, shared, ctx)
    sd.refresh()
    assert len(sd.runs()[shared.key]) == 1
