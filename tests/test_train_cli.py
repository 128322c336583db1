"""``rma3c-ray train`` end to end: MLflow read back with MLflow's client, resume, bad input.

The refusals run as subprocesses side by side (each is the CLI's start-up and one line); the long
train/resume/evaluate chain runs its commands in this process on one Ray cluster (``cli_in_process``), which
spares a cluster start and an interpreter per command."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import cli_in_process, own_ray_cluster, side_by_side
from rma3c_ray.algorithms import ALGORITHMS

CLI = [sys.executable, "-m", "rma3c_ray.cli"]

TINY_SETS = ["--set", "warmup_steps=256", "--set", "buffer_size=5000", "--set", "train_batch_size_per_learner=64",
             "--set", "steps_per_iteration=200", "--set", "train_every=50", "--set", "gda_steps=2",
             "--set", "hidden=[16, 16]"]


def run(args, cwd, timeout=300):
    return subprocess.run([sys.executable, "-m", "rma3c_ray.cli", *args], cwd=cwd, capture_output=True, text=True,
                          timeout=timeout)


@pytest.mark.integration
def test_train_logs_to_mlflow_and_resumes(tmp_path, ray_per_test):
    run = cli_in_process
    args = ["train", "--algo", "rma3c", "--env", "cn", "--episodes", "40", "--seed", "2", "--checkpoint-every", "1",
            "--num-cpus", "2", *TINY_SETS]
    out = run([*args, "--snapshots"], tmp_path)  # its run directory also travels through MLflow (checked last)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "iter 1 | episodes 8/40" in out.stdout  # progress lines
    first = json.loads(out.stdout.strip().splitlines()[-1])
    # a baseline w/ chi* from this run's directory trains against a copy in its own run directory: the RMA3C
    # run resumed below rotates away the checkpoint it started from, and the baseline still resumes
    chi = ["train", "--algo", "maddpg", "--env", "cn", "--episodes", "16", "--num-cpus", "2", *TINY_SETS[:10],
           "--perturb", "adversary:runs/rma3c-cn-s2-none"]
    b = run([*chi, "--json"], tmp_path)
    assert b.returncode == 0, b.stderr[-1500:]
    # --json: stdout is the result alone, the progress lines go to stderr
    assert len(b.stdout.strip().splitlines()) == 1 and json.loads(b.stdout)["episodes"] == 16, b.stdout[-1500:]
    assert "| episodes 16/16" in b.stderr
    assert "warning" not in b.stderr  # 16 episodes pass the 256-step warm-up (11 episodes; tests/test_models.py
    #                                 trains 8 and checks the warning)
    base_dir = tmp_path / "runs/maddpg-cn-s0-adversary"
    meta = json.loads((base_dir / "run.json").read_text())
    assert meta["perturb"] == f"adversary:{base_dir / 'chi_star'}"
    assert meta["perturb_source"] == first["checkpoint"]
    copied = (base_dir / "chi_star/policy.pt").read_bytes()
    assert copied == (tmp_path / "runs/rma3c-cn-s2-none/checkpoints" / Path(first["checkpoint"]).name /
                      "policy.pt").read_bytes()
    # resume with a larger budget, restating the run's own settings, from another directory: same MLflow run
    # (the run's own store: it used to open ./mlflow.db there and die on a traceback), iterations continue
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    out2 = run([*args[:6], "80", *args[7:], "--resume", "--out", str(tmp_path / "runs")], elsewhere)
    assert out2.returncode == 0, out2.stderr[-2000:]
    assert list(elsewhere.iterdir()) == []
    assert json.loads((tmp_path / "runs/rma3c-cn-s2-none/run.json").read_text())["episodes"] == 80  # the new budget
    assert not Path(first["checkpoint"]).exists()  # rotated away
    b = run([*chi[:6], "24", *chi[7:], "--resume"], tmp_path)  # the same source named again: its own run
    assert b.returncode == 0, b.stderr[-1500:]
    assert json.loads(b.stdout.strip().splitlines()[-1])["episodes"] == 24
    assert (base_dir / "chi_star/policy.pt").read_bytes() == copied
    # against a fresh frozen adversary (the authors' "w/ chi*" baselines): nothing to copy, the seed rebuilds it;
    # named as such, and it resumes (it used to fail at the start, reading "random:3" as a policy file)
    rnd = [*chi[:-1], "adversary:random:3", "--seed", "1"]
    b = run(rnd, tmp_path)
    assert b.returncode == 0, b.stderr[-1500:]
    rnd_dir = tmp_path / "runs/maddpg-cn-s1-adversary-random"
    meta = json.loads((rnd_dir / "run.json").read_text())
    assert meta["perturb"] == "adversary:random:3" and "perturb_source" not in meta
    assert not (rnd_dir / "chi_star").exists()
    b = run([*rnd[:6], "24", *rnd[7:], "--resume"], tmp_path)
    assert b.returncode == 0 and json.loads(b.stdout.strip().splitlines()[-1])["episodes"] == 24, b.stderr[-1500:]
    # a resume that would change the run (each used to be dropped silently): one line each, the run untouched
    resume80 = [*args[:6], "80", *args[7:], "--resume", "--name", "rma3c-cn-s2-none"]  # the run's own, budget 80
    assert resume80[7:9] == ["--seed", "2"]
    run_json = (tmp_path / "runs/rma3c-cn-s2-none/run.json").read_text()
    chi_run_id = json.loads(b.stdout.strip().splitlines()[-1])["run_id"]  # trained without --snapshots
    changes = [([*resume80, "--set", "actor_lr=0.5"], "cannot change actor_lr=0.5 (the run: its default)"),
               ([*resume80, "--experiment", "other"], "cannot change --experiment other (the run: rma3c-ray)"),
               ([*resume80[:8], "3", *resume80[9:]], "--seed 3 (the run: 2)"),
               ([*resume80, "--perturb", "noise"], "--perturb noise (the run: none)"),
               ([*args, "--resume"], "--episodes 40 (the run: 80; a resume may raise the budget)"),
               ([*args, "--from-run", first["run_id"]], "--from-run continues a run: give it with --resume"),
               ([*args, "--resume", "--from-run", chi_run_id, "--out", "m2"],
                "has no run-directory snapshot (train with --snapshots")]
    for changed, needle in changes:
        bad = cli_in_process(changed, tmp_path)
        assert bad.returncode == 2 and needle in bad.stderr and bad.stderr.count("\n") == 1, (changed, bad.stderr)
    assert (tmp_path / "runs/rma3c-cn-s2-none/run.json").read_text() == run_json
    second = json.loads(out2.stdout.strip().splitlines()[-1])
    assert second["run_id"] == first["run_id"] and second["resumed_from"]
    assert second["iterations"] == 2 * first["iterations"]
    # its run directory as chi*'s source: the latest checkpoint, fixed once in the driver
    ev = run(["evaluate", "--run-dir", "runs/rma3c-cn-s2-none", "--perturb", "adversary:runs/rma3c-cn-s2-none",
              "--episodes", "4", "--runs", "1", "--json"], tmp_path)
    assert ev.returncode == 0, ev.stderr[-1500:]
    res = json.loads(ev.stdout[ev.stdout.index("{"):])
    assert res["perturb"] == f"adversary:{second['checkpoint']}"
    # the authors' "RMA3C w/ N": noise, then the policy's own adversary; logged as test/noise_own
    ev = run(["evaluate", "--run-dir", "runs/rma3c-cn-s2-none", "--perturb", "noise+own", "--episodes", "4",
              "--runs", "1", "--json"], tmp_path)
    assert ev.returncode == 0, ev.stderr[-1500:]
    own = json.loads(ev.stdout[ev.stdout.index("{"):])
    assert own["perturb"] == "noise+own" and own["checkpoint"] == second["checkpoint"]

    from mlflow.tracking import MlflowClient

    client = MlflowClient(f"sqlite:///{tmp_path / 'mlflow.db'}")
    exp = client.get_experiment_by_name("rma3c-ray")
    assert exp.tags["mlflow.experimentKind"] == "custom_model_development"  # the UI opens it on its runs
    rnd_runs = client.search_runs([exp.experiment_id], "tags.train_mode = 'adversary:random:3'")
    assert [x.info.run_name for x in rnd_runs] == ["maddpg-cn-s1-adversary-random"]
    runs = client.search_runs([exp.experiment_id], "tags.algo = 'rma3c'")
    assert len(runs) == 1
    r = runs[0]
    assert r.info.status == "FINISHED"
    assert r.data.params["algo"] == "rma3c" and r.data.params["adversary_lr"] == "0.001"
    assert r.data.tags["task"] == "cn" and r.data.tags["train_mode"] == "none"
    hist = client.get_metric_history(r.info.run_id, "episode_return_mean")
    assert [m.step for m in hist] == list(range(1, second["iterations"] + 1))  # no gap, no duplicate
    assert r.data.metrics["test/noise_own/mean"] == pytest.approx(own["mean"])
    assert r.data.tags["test/noise_own/protocol"] == "1x4"
    for key in ("loss/critic_loss", "loss/actor_loss", "loss/adversary_loss", "env_steps_per_s",
                "agent_return/agent_0", "adversary_saturation", "adversary_spread"):
        assert key in r.data.metrics, key
    # policy.pt once in MLflow outside the snapshot: in the logged models, not again in a checkpoint/ artifact
    # (with --snapshots the snapshot holds the final checkpoint whole; without, checkpoint/ leaves policy.pt out)
    assert "checkpoint" not in {a.path for a in client.list_artifacts(r.info.run_id)}
    arts = {a.path for a in client.list_artifacts(chi_run_id, "checkpoint")}
    assert "checkpoint/learner_group" in arts and "checkpoint/MANIFEST.json" in arts
    assert "checkpoint/policy.pt" not in arts and "checkpoint/replay_buffer.npz" not in arts

    # another machine: this one's run directory is gone; --from-run rebuilds it from the MLflow run's snapshot
    # (sha256-checked, latest checkpoint with its replay buffer) and continues the same MLflow run
    assert len(client.list_artifacts(r.info.run_id, "state")) == 1  # one snapshot kept
    (tmp_path / "runs/rma3c-cn-s2-none").rename(tmp_path / "gone")
    m2 = tmp_path / "machine2"
    m2.mkdir()
    # its checkpoints are pickles from the store: refused without the signing key or --trust-store (issue #34)
    untrusted = run([*args[:6], "120", *args[7:], "--resume", "--from-run", r.info.run_id, "--out", "runs",
                     "--tracking-uri", f"sqlite:///{tmp_path / 'mlflow.db'}"], m2)
    assert untrusted.returncode == 2 and "--trust-store" in untrusted.stderr, untrusted.stderr
    assert untrusted.stderr.count("\n") == 1 and list(m2.iterdir()) == []
    out3 = run([*args[:6], "120", *args[7:], "--resume", "--from-run", r.info.run_id, "--out", "runs",
                "--tracking-uri", f"sqlite:///{tmp_path / 'mlflow.db'}", "--json", "--trust-store"], m2)
    assert out3.returncode == 0, out3.stderr[-2000:]
    third = json.loads(out3.stdout)
    assert third["run_id"] == r.info.run_id and third["run_dir"] == str(m2 / "runs/rma3c-cn-s2-none")
    assert Path(third["resumed_from"]).name == Path(second["checkpoint"]).name  # where the first machine stopped
    assert third["iterations"] == 3 * first["iterations"]
    hist = client.get_metric_history(r.info.run_id, "episode_return_mean")
    assert [m.step for m in hist] == list(range(1, third["iterations"] + 1))  # no gap, no duplicate
    meta2 = json.loads((m2 / "runs/rma3c-cn-s2-none/run.json").read_text())
    assert meta2["episodes"] == 120 and meta2["snapshots"] and meta2["mlflow_run_id"] == r.info.run_id
    assert client.get_run(r.info.run_id).data.tags["rma3c.state"].split()[1] == Path(third["checkpoint"]).name
    # as the README writes it: --resume --from-run RUN and its store alone (the run holds --algo, --env, --episodes)
    m3 = tmp_path / "machine3"
    m3.mkdir()
    out4 = run(["train", "--resume", "--from-run", r.info.run_id, "--tracking-uri",
                f"sqlite:///{tmp_path / 'mlflow.db'}", "--json", "--trust-store"], m3)
    assert out4.returncode == 0, out4.stderr[-2000:]
    fourth = json.loads(out4.stdout)
    assert fourth["run_id"] == r.info.run_id and fourth["iterations"] == third["iterations"]  # its budget was done
    bare = run(["train", "--resume", "--episodes", "40"], m3)
    assert bare.returncode == 2 and "train needs --algo, --env" in bare.stderr, bare.stderr


@pytest.mark.integration
def test_snapshot_every_uploads_every_kth_checkpoint_and_the_last(tmp_path, ray_per_test):
    """--snapshots --snapshot-every 2 with a checkpoint every iteration: a snapshot at checkpoints 2 and 4 and
    at the final one (5), each sized in the snapshot_bytes metric; the metrics of the checkpoints in between
    reach MLflow with the next upload, so none is missing and none is doubled; the tag names the last one."""
    from mlflow.tracking import MlflowClient

    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    r = cli_in_process(["train", "--algo", "maddpg", "--env", "cn", "--episodes", "40", "--checkpoint-every", "1",
                        "--snapshots", "--snapshot-every", "2", "--num-cpus", "2", "--tracking-uri", uri, "--json",
                        *TINY_SETS[:10]], tmp_path)
    assert r.returncode == 0, r.stderr[-2000:]
    res = json.loads(r.stdout)
    assert res["iterations"] == 5
    client = MlflowClient(uri)
    sizes = client.get_metric_history(res["run_id"], "snapshot_bytes")
    assert sorted(m.step for m in sizes) == [2, 4, 5] and all(m.value > 0 for m in sizes)
    assert [m.step for m in client.get_metric_history(res["run_id"], "episode_return_mean")] == [1, 2, 3, 4, 5]
    assert client.get_run(res["run_id"]).data.tags["rma3c.state"].split()[1] == "ckpt_000005"


@pytest.mark.unit
def test_adversary_collapse_note():
    from rma3c_ray.runs.loop import adversary_collapse_note

    assert adversary_collapse_note({"loss/critic_loss": 1.0}) is None  # baselines: no adversary metrics
    assert adversary_collapse_note({"adversary_spread": 0.3, "adversary_saturation": 1.0}) is None  # varies
    assert adversary_collapse_note({"adversary_spread": 0.01, "adversary_saturation": 0.5}) is None  # unsaturated
    note = adversary_collapse_note({"adversary_spread": 0.001, "adversary_saturation": 0.999})
    assert "constant shift" in note and "100% of coordinates saturated" in note and "\n" not in note


BAD_TRAIN_INPUT = [
    (["train", "--algo", "dqn", "--env", "cn", "--episodes", "5"], "unknown algorithm"),
    (["train", "--env", "cn", "--episodes", "5"], "train needs --algo (only --resume --from-run RUN takes them"),
    (["train", "--algo", "maddpg", "--env", "zz", "--episodes", "5"], "unknown task"),
    (["train", "--algo", "maddpg", "--env", "cn", "--episodes", "0"], "--episodes"),
    (["train", "--algo", "maddpg", "--env", "cn", "--episodes", "5", "--seed", "x1"], "--seed"),
    (["train", "--algo", "maddpg", "--env", "cn", "--episodes", "5", "--seed", "-1"], "a seed must lie in"),
    (["train", "--algo", "maddpg", "--env", "cn", "--episodes", "5", "--config", "keys.yaml"], "must be text"),
    (["train", "--algo", "maddpg", "--env", "cn", "--episodes", "5", "--perturb", "gauss"], "unknown perturbation"),
    (["train", "--algo", "maddpg", "--env", "cn", "--episodes", "5", "--set", "d=-1"], "budget d"),
    (["train", "--algo", "maddpg", "--env", "cn", "--episodes", "5", "--set", "nonsense"], "key=value"),
    (["train", "--algo", "maddpg", "--env", "cn", "--episodes", "5", "--set", "lrr=1"], "unknown maddpg setting"),
    (["train", "--algo", "rma3c", "--env", "cn", "--episodes", "5", "--set", "precision=fp16"], "precision must be"),
    (
        ["train", "--algo", "mappo", "--env", "cn", "--episodes", "5", "--set", "precision=bf16"],
        "unknown mappo setting",
    ),
    (["train", "--algo", "maddpg", "--env", "cn", "--episodes", "5", "--config", "missing.yaml"], "cannot read"),
    (
        ["train", "--algo", "maddpg", "--env", "cn", "--episodes", "5", "--perturb", "adversary:/nope"],
        "no exported policy",
    ),
    (["train", "--algo", "maddpg", "--env", "cn", "--episodes", "5", "--resume"], "nothing to resume"),
    (["train", "--algo", "maddpg", "--env", "cn", "--episodes", "5", "--snapshot-every", "0"], "--snapshot-every"),
    (["train", "--algo", "maddpg", "--env", "cn", "--episodes", "5", "--tracking-uri", "bogus://x"], "tracking URI"),
    (["train", "--algo", "maddpg", "--env", "cn", "--episodes", "5", "--out", "/dev/null/x"], "cannot write"),
    (["train", "--algo", "maddpg", "--env", "cn", "--episodes", "5", "--name", "../escape"], "--name must be"),
    (["train", "--algo", "maddpg", "--env", "cn", "--episodes", "5", "--name", "x\n"], "--name must be"),
]


@pytest.mark.integration
def test_train_bad_input(tmp_path):
    """Each bad input: one line naming it, exit 2, no run written, refused before a Ray cluster starts. The
    cases run in this process, each in its own directory (a fresh process's start-up adds nothing to a refusal:
    test_train_bad_yaml_config runs its two as subprocesses)."""
    import ray

    cases, dirs = BAD_TRAIN_INPUT, []
    for i in range(len(cases)):
        (tmp_path / f"c{i}").mkdir()
        (tmp_path / f"c{i}" / "keys.yaml").write_text("yes: 1\n")
        dirs.append(tmp_path / f"c{i}")
    results = [cli_in_process(args, d) for (args, _), d in zip(cases, dirs)]
    assert not ray.is_initialized()
    for (args, needle), out, d in zip(cases, results, dirs):
        assert out.returncode == 2, (args, out.stderr[-1500:])
        lines = out.stderr.strip().splitlines()
        assert "Traceback" not in out.stderr and len(lines) == 1 and needle in lines[0], (args, out.stderr[-1500:])
        assert not (d / "runs").exists() or not any((d / "runs").rglob("run.json")), args


@pytest.mark.integration
def test_train_bad_yaml_config(tmp_path):
    (tmp_path / "c.yaml").write_text("actor_lr: [1, 2\n")
    (tmp_path / "d.yaml").write_text("unknown_key: 3\n")
    train = CLI + ["train", "--algo", "maddpg", "--env", "cn", "--episodes", "5", "--config"]
    (bad_yaml, _), (bad_key, _) = side_by_side([train + ["c.yaml"], train + ["d.yaml"]], tmp_path, 240)
    assert bad_yaml.returncode == 2 and "not valid YAML" in bad_yaml.stderr and "Traceback" not in bad_yaml.stderr
    assert bad_key.returncode == 2 and "unknown maddpg setting 'unknown_key'" in bad_key.stderr


@pytest.mark.integration
def test_numerical_fault_marks_run_failed_and_keeps_last_checkpoint(tmp_path):
    args = ["train", "--algo", "maddpg", "--env", "cn", "--episodes", "400", "--checkpoint-every", "1",
            "--num-cpus", "2", *TINY_SETS[:10], "--set", "critic_lr=1e30", "--set", "actor_lr=1e30"]
    out = run(args, tmp_path)
    assert out.returncode == 1, out.stderr[-1500:]
    last = out.stderr.strip().splitlines()[-1]
    assert "numerical fault" in last and "non-finite" in last and "Traceback" not in out.stderr
    from mlflow.tracking import MlflowClient

    client = MlflowClient(f"sqlite:///{tmp_path / 'mlflow.db'}")
    r = client.search_runs([client.get_experiment_by_name("rma3c-ray").experiment_id])[0]
    assert r.info.status == "FAILED" and "NumericalFault" in r.data.tags["failure_reason"]
    from rma3c_ray.checkpoints import verify

    latest = (tmp_path / "runs" / "maddpg-cn-s0-none" / "latest").read_text().strip()
    verify(tmp_path / "runs" / "maddpg-cn-s0-none" / "checkpoints" / latest)  # the last good one is intact


@pytest.mark.integration
def test_evaluate_protocol_from_run_dir_logs_to_mlflow(tmp_path, ray_per_test):
    run = cli_in_process
    out = run(["train", "--algo", "maddpg", "--env", "cn", "--episodes", "24", "--num-cpus", "2", *TINY_SETS[:10]],
              tmp_path)
    assert out.returncode == 0, out.stderr[-1500:]
    ev = run(["evaluate", "--run-dir", "runs/maddpg-cn-s0-none", "--perturb", "noise", "--episodes", "16",
              "--runs", "2", "--json"], tmp_path)
    assert ev.returncode == 0, ev.stderr[-1500:]
    res = json.loads(ev.stdout)  # --json: stdout is the JSON alone, progress goes to stderr
    assert res["runs"] == 2 and len(res["run_means"]) == 2 and res["mean"] < 0
    assert res["run_means"][0] != res["run_means"][1]  # independent test runs
    shown = [line for line in ev.stderr.splitlines() if " done: mean " in line]  # progress, one line per run
    assert [line.split()[1] for line in shown] == ["1/2", "2/2"]
    assert sorted(float(line.split()[-1]) for line in shown) == sorted(round(m, 2) for m in res["run_means"])
    from mlflow.tracking import MlflowClient

    client = MlflowClient(f"sqlite:///{tmp_path / 'mlflow.db'}")
    r = client.search_runs([client.get_experiment_by_name("rma3c-ray").experiment_id])[0]
    assert r.data.metrics["test/noise/mean"] == pytest.approx(res["mean"])
    assert r.data.metrics["test/noise/episodes"] == 16 and r.data.tags["test/noise/protocol"] == "2x16"
    # a quick check under another protocol does not replace the recorded result (the report reads it)
    quick = run(["evaluate", "--run-dir", "runs/maddpg-cn-s0-none", "--perturb", "noise", "--episodes", "4",
                 "--runs", "1", "--d", "0.5"], tmp_path)
    assert quick.returncode == 0 and "not logged to MLflow run" in quick.stderr, quick.stderr[-1500:]
    assert "protocol (2x16; this one: 1x4 d=0.5)" in quick.stderr and "noise: mean" in quick.stdout
    assert client.get_run(r.info.run_id).data.metrics["test/noise/mean"] == pytest.approx(res["mean"])
    # refused before any work, one line each: a best-response budget of 0, one inside the
    # adversary's replay warm-up (it would test against an untrained one), a missing checkpoint, chi* from a run
    # without adversaries (refused in the driver: it was a remote traceback), an unknown MLflow run id
    ev_maddpg = CLI + ["evaluate", "--run-dir", "runs/maddpg-cn-s0-none"]
    refused = [(ev_maddpg + ["--perturb", "best-response", "--br-episodes", "0"], "--br-episodes must be positive"),
               (ev_maddpg + ["--perturb", "best-response", "--br-episodes", "500"],
                "a best-response adversary trained 500 episodes is untrained"),
               (CLI + ["evaluate", "--checkpoint", str(tmp_path / "nope")], "nope"),
               (ev_maddpg + ["--perturb", "adversary:runs/maddpg-cn-s0-none"], "has no adversaries"),
               (CLI + ["evaluate", "--run-id", "0" * 32], "no MLflow run")]
    for cmd, needle in refused:
        bad = cli_in_process(cmd[len(CLI):], tmp_path)
        assert bad.returncode == 2 and needle in bad.stderr and "Traceback" not in bad.stderr, (cmd, bad.stderr)
        assert len(bad.stderr.strip().splitlines()) == 1, (cmd, bad.stderr)
    # a store that does not hold the run: one line, exit 2, and the result is still printed (it was lost)
    other = run(["evaluate", "--run-dir", "runs/maddpg-cn-s0-none", "--episodes", "4", "--runs", "1", "--json",
                 "--tracking-uri", f"sqlite:///{tmp_path / 'other.db'}"], tmp_path)
    assert other.returncode == 2 and "not logged to MLflow" in other.stderr, other.stderr[-1500:]
    assert json.loads(other.stdout[other.stdout.index("{"):])["runs"] == 1
    # by MLflow run id: the run's final checkpoint; the result lands in that run
    ev = run(["evaluate", "--run-id", r.info.run_id, "--episodes", "8", "--runs", "2", "--json"], tmp_path)
    assert ev.returncode == 0, ev.stderr[-1500:]
    res = json.loads(ev.stdout[ev.stdout.index("{"):])
    assert client.get_run(r.info.run_id).data.metrics["test/none/mean"] == pytest.approx(res["mean"])


@pytest.mark.integration
def test_sigkill_driver_then_resume_continues_the_same_run(tmp_path):
    import os
    import signal
    import time

    # 160 episodes = 20 iterations: the kill comes at iteration 6 or later (polled every 0.2 s), the resume has
    # iterations left to run whatever the machine's speed
    args = ["train", "--algo", "maddpg", "--env", "cn", "--episodes", "160", "--seed", "4", "--checkpoint-every", "3",
            "--num-cpus", "2", *TINY_SETS[:10]]
    proc = subprocess.Popen([sys.executable, "-m", "rma3c_ray.cli", *args], cwd=tmp_path, stdout=subprocess.PIPE,
                            stderr=subprocess.DEVNULL, text=True, start_new_session=True)
    latest = tmp_path / "runs" / "maddpg-cn-s4-none" / "latest"
    deadline = time.time() + 120
    while time.time() < deadline and not (latest.exists() and latest.read_text().strip() >= "ckpt_000006"):
        time.sleep(0.2)
    os.killpg(proc.pid, signal.SIGKILL)  # the driver and its Ray workers, no chance to clean up
    proc.wait(timeout=30)
    assert latest.exists(), "no checkpoint before the kill"
    killed_at = int(latest.read_text().strip().split("_")[1])
    from mlflow.tracking import MlflowClient

    client = MlflowClient(f"sqlite:///{tmp_path / 'mlflow.db'}")
    exp_id = client.get_experiment_by_name("rma3c-ray").experiment_id
    (killed,) = client.search_runs([exp_id])
    assert killed.info.status == "RUNNING"  # SIGKILL: nobody could close it
    # the next command on the experiment notices the dead process and marks its run FAILED. It and the resume
    # run in this process, on one cluster started now that the killed one is gone (the kill was the process part)
    with own_ray_cluster(tmp_path):
        other = cli_in_process(["train", "--algo", "maddpg", "--env", "cn", "--episodes", "8", "--name", "other",
                                *TINY_SETS[:10]], tmp_path)
        assert other.returncode == 0, other.stderr[-1500:]
        killed = client.get_run(killed.info.run_id)
        assert killed.info.status == "FAILED" and "ended without closing the run" in killed.data.tags["failure_reason"]
        out = cli_in_process([*args, "--resume"], tmp_path)
    assert out.returncode == 0, out.stderr[-1500:]
    summary = json.loads(out.stdout.strip().splitlines()[-1])
    assert summary["resumed_from"].endswith(f"ckpt_{killed_at:06d}")
    assert f"iter {killed_at + 1} |" in out.stdout  # the iteration counter continues

    runs = client.search_runs([exp_id], "tags.mlflow.runName = 'maddpg-cn-s4-none'")
    assert len(runs) == 1 and runs[0].info.status == "FINISHED"  # no duplicate run, not left RUNNING
    assert "failure_reason" not in runs[0].data.tags  # resumed and finished: the old verdict is gone
    steps = [m.step for m in client.get_metric_history(runs[0].info.run_id, "episode_return_mean")]
    assert steps == list(range(1, summary["iterations"] + 1))  # each iteration once: no gap, no duplicate


@pytest.fixture
def small_disk(tmp_path):
    """A real 3 MiB file system (tmpfs, needs root as in CI): fills up after a few checkpoints."""
    mnt = tmp_path / "small"
    mnt.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=3m", "tmpfs", str(mnt)], capture_output=True).returncode:
        pytest.skip("cannot mount a tmpfs here (not root)")
    yield mnt
    subprocess.run(["umount", "-l", str(mnt)])


@pytest.mark.integration
def test_full_disk_stops_with_one_line_and_keeps_the_last_checkpoint(tmp_path, small_disk):
    """Here the disk fills while a checkpoint's policy.pt is written (torch's writer said only "basic_ios::clear:
    iostream error", which escaped as a traceback) or its replay buffer: either way one line, exit 2."""
    from mlflow.tracking import MlflowClient

    from rma3c_ray.checkpoints import verify

    sets = [a.replace("buffer_size=5000", "buffer_size=50000") for a in TINY_SETS]
    i = sets.index("gda_steps=2")
    del sets[i - 1:i + 1]  # maddpg has no GDA
    out = run(["train", "--algo", "maddpg", "--env", "cn", "--episodes", "400", "--checkpoint-every", "1",
               "--out", str(small_disk), "--num-cpus", "1", "--quiet", *sets], tmp_path, timeout=300)
    assert out.returncode == 2, out.stderr[-2000:]
    lines = out.stderr.strip().splitlines()
    assert "Traceback" not in out.stderr and "No space left on device" in lines[-1], out.stderr[-2000:]
    assert "the last complete checkpoint ckpt_" in lines[-1]
    run_dir = small_disk / "maddpg-cn-s0-none"
    latest = run_dir / "checkpoints" / (run_dir / "latest").read_text()
    verify(latest)  # the previous checkpoint is complete and matches its manifest
    assert not list((run_dir / "checkpoints").glob("*.tmp"))  # the half-written one was removed
    run_id = json.loads((run_dir / "run.json").read_text())["mlflow_run_id"]
    run_ = MlflowClient(f"sqlite:///{tmp_path / 'mlflow.db'}").get_run(run_id)
    assert run_.info.status == "FAILED" and "No space left" in run_.data.tags["failure_reason"]


@pytest.mark.integration
def test_a_live_run_refuses_a_second_resume_and_sigterm_stops_it_like_ctrl_c(tmp_path):
    """While a training runs, a second ``--resume`` of it is refused in one line (it used to train the same run a
    second time: the same checkpoints, every later metric logged twice). Then SIGTERM (kill, a scheduler, docker
    stop): one line, exit 130, the MLflow run KILLED, no stack dump (ray.init had replaced the handler with
    sys.exit: the run ended FAILED and the process aborted with a C++ stack)."""
    import signal

    args = ["train", "--algo", "maddpg", "--env", "cn", "--episodes", "4000", "--seed", "5", "--num-cpus", "1",
            *TINY_SETS[:10]]
    proc = subprocess.Popen([sys.executable, "-m", "rma3c_ray.cli", *args], cwd=tmp_path, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    first = proc.stdout.readline()  # the first progress line: Ray is up, the run is open
    assert "iter 1 |" in first, first
    second = run([*args, "--resume"], tmp_path)
    assert second.returncode == 2 and second.stderr.count("\n") == 1 and "is in use" in second.stderr, second.stderr
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err[-1500:]
    assert err.strip().splitlines()[-1] == "rma3c-ray: interrupted"
    assert "SIGTERM received" not in err and "Traceback" not in err, err[-1500:]
    from mlflow.tracking import MlflowClient

    client = MlflowClient(f"sqlite:///{tmp_path / 'mlflow.db'}")
    (r,) = client.search_runs([client.get_experiment_by_name("rma3c-ray").experiment_id])
    assert r.info.status == "KILLED"


@pytest.mark.unit
def test_run_dir_lock_is_exclusive_released_and_writes_nothing(tmp_path):
    from rma3c_ray.errors import UserError
    from rma3c_ray.runs.rundir import RunDir

    rd = RunDir(tmp_path)
    with rd.lock():
        with pytest.raises(UserError, match="in use"):
            rd.lock()
    rd.lock().release()  # free again once the block ends (a process that ends releases it too)
    with pytest.raises(RuntimeError, match="boom"):  # an error inside the block releases it as well
        with rd.lock():
            raise RuntimeError("boom")
    with rd.lock():
        pass
    assert list(tmp_path.iterdir()) == []


@pytest.mark.unit
@pytest.mark.parametrize("algo", list(ALGORITHMS))
def test_user_settings_are_declared_once_and_anything_else_is_refused(algo):
    """What ``--set`` may change is the config's declared ``user_settings()``: each exists, takes its own default
    back, is logged to MLflow, and covers the Optuna space. RLlib attributes the algorithm never reads (its generic
    ``lr``, MAPPO's derived batch size) used to be accepted and silently ignored; they are refused now, with the
    setting to use instead."""
    from rma3c_ray.errors import UserError
    from rma3c_ray.runs.settings import build_config, config_params

    cfg = build_config(algo, "cn", 0)
    declared = cfg.user_settings()
    assert len(set(declared)) == len(declared)
    build_config(algo, "cn", 0, "none", {k: getattr(cfg, k) for k in declared})  # every one settable
    params = config_params(cfg)
    assert set(declared) <= set(params) and params["algo"] == algo
    assert {name for name, *_ in ALGORITHMS[algo].search_space} <= set(declared)
    refused = {"lr": "actor_lr", "minibatch_size": "", "num_learners_x": ""}
    if ALGORITHMS[algo].on_policy:
        refused["train_batch_size_per_learner"] = "steps_per_iteration"
    else:
        refused["num_epochs"] = ""
    for key, hint in refused.items():
        with pytest.raises(UserError, match=f"setting '{key}'.*{hint}") as e:
            build_config(algo, "cn", 0, "none", {key: 1})
        assert "\n" not in str(e.value)
    for bad, needle in [({"num_learners": 2}, "one learner"), ({"num_env_runners": -1}, "num_env_runners"),
                        ({"num_gpus_per_learner": -1}, "num_gpus_per_learner"),
                        ({"restart_failed_env_runners": "yes"}, "true or false")]:
        with pytest.raises(UserError, match=needle):
            build_config(algo, "cn", 0, "none", bad)
