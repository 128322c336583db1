"""The algorithm family on a real local Ray cluster: smoke over the registry x tasks, checkpoints with the
replay buffer, resume, determinism, training perturbation modes, env-runner restarts."""

from __future__ import annotations

import os
import signal
import time

import numpy as np
import pytest
import torch

from rma3c_ray.algorithms import ALGORITHMS
from rma3c_ray.envs import TASKS
from rma3c_ray.errors import UserError
from tests.conftest import tiny_config, train_until

COOPERATIVE = [t for t, spec in TASKS.items() if spec.cooperative]
OFF_POLICY = [n for n, spec in ALGORITHMS.items() if not spec.on_policy]  # the replay-buffer family

pytestmark = [pytest.mark.usefixtures("ray_local"), pytest.mark.integration]


def _module_state(algo):
    from ray.rllib.core import COMPONENT_LEARNER, COMPONENT_RL_MODULE

    return algo.learner_group.get_state(components=COMPONENT_LEARNER + "/" + COMPONENT_RL_MODULE)[
        COMPONENT_LEARNER][COMPONENT_RL_MODULE]["joint"]


@pytest.mark.parametrize("algo_name", list(ALGORITHMS))
@pytest.mark.parametrize("task", list(TASKS))
def test_smoke_every_algorithm_on_every_task(algo_name, task):
    spec = ALGORITHMS[algo_name]
    if spec.cooperative_only and task not in COOPERATIVE:
        with pytest.raises(UserError, match="cooperative tasks only"):
            tiny_config(algo_name, task)
        return
    cfg = tiny_config(algo_name, task)
    algo = cfg.build_algo()
    try:
        for _ in range(3):
            fam = algo.train()["family"]
        losses = {k: v for k, v in fam.items() if k.startswith("loss/")}
        assert losses and all(np.isfinite(v) for v in losses.values()), fam
        assert ("loss/adversary_loss" in losses) == spec.has_adversary
        assert np.isfinite(fam["episode_return_mean"]) and fam["episodes_lifetime"] > 0
        n_agents = len(cfg.task_info()["agents"])
        assert len([k for k in fam if k.startswith("agent_return/")]) == n_agents
    finally:
        algo.stop()


@pytest.mark.parametrize("algo_name", list(ALGORITHMS))
def test_config_and_algorithm_name_each_other(algo_name):
    """RLlib links them both ways (the config's algo_class, the algorithm's get_default_config)."""
    spec = ALGORITHMS[algo_name]
    algo_cls = spec.algo_class()
    assert spec.make_config().algo_class is algo_cls
    assert type(algo_cls.get_default_config()) is spec.config_class()


def test_checkpoint_round_trip_and_resume(tmp_path):
    cfg = tiny_config("rma3c")
    algo = cfg.build_algo()
    for _ in range(3):
        algo.train()
    path = tmp_path / "ckpt"
    algo.save_to_path(str(path))
    state, buf, it = (
        _module_state(algo),
        {k: v[: len(algo.buffer)].copy() for k, v in algo.buffer.data.items()},
        algo.iteration,
    )
    counters = dict(algo.counters)
    algo.stop()
    from rma3c_ray.orchestration.evaluation import evaluate, policy_runner

    runner = policy_runner(str(path), num_envs=2)  # the family's runner, without RMA3C's own adversary
    try:
        assert type(runner).__name__ == "JointEnvRunner" and runner.module.nets.adversaries is None
    finally:
        runner.stop()
    rets = evaluate(str(path), "noise", episodes=3, num_envs=2)
    assert rets.shape == (3,) and np.isfinite(rets).all()

    algo2 = tiny_config("rma3c").build_algo()
    try:
        algo2.restore_from_path(str(path))
        state2 = _module_state(algo2)
        assert state.keys() == state2.keys()
        for k in state:
            np.testing.assert_array_equal(state[k], state2[k], err_msg=k)
        assert len(algo2.buffer) == len(buf["obs"])
        for k, v in buf.items():
            np.testing.assert_array_equal(algo2.buffer.data[k][: len(algo2.buffer)], v, err_msg=k)
        assert algo2.iteration == it and algo2.counters == counters
        # the env runners act with the restored actors and adversaries
        runner = algo2.env_runner_group.local_env_runner
        for k, v in runner.module.get_state().items():
            np.testing.assert_array_equal(v, state[k], err_msg=k)
        fam = algo2.train()["family"]
        assert algo2.iteration == it + 1
        assert fam["env_steps_lifetime"] == counters["env_steps"] + fam["env_steps"]
        assert fam["updates"] > 0  # the restored buffer is past warm-up: it learns right away
    finally:
        algo2.stop()


def test_run_dir_saves_rotate_only_checkpoints_and_a_resave_never_leaves_latest_dangling(tmp_path):
    """A second save of the same iteration (the end of a run whose last iteration was also a periodic one) used
    to delete the checkpoint ``latest`` names before writing its replacement, so a kill in between left nothing
    to resume; and the rotation deleted everything else in checkpoints/, e.g. evaluate's best-response adversary."""
    from rma3c_ray.runs.rundir import RunDir

    rd = RunDir(tmp_path)
    algo = tiny_config("maddpg").build_algo()
    try:
        algo.train()
        first = rd.save(algo)
        br = rd.ckpts / f"best_response_{first.name}"
        br.mkdir()
        again = rd.save(algo)  # same iteration
        assert again == first and rd.latest() == first and (first / "policy.pt").is_file()
        assert not list(rd.ckpts.glob("*.old")) and not list(rd.ckpts.glob("*.tmp"))
        # a re-save cut off between setting the complete one aside and renaming the new one into place
        first.rename(first.with_name(first.name + ".old"))
        assert rd.latest() == first.with_name(first.name + ".old")
        first.with_name(first.name + ".old").rename(first)
        for _ in range(3):
            algo.train()
            rd.save(algo, keep=2)
        kept = sorted(p.name for p in rd.ckpts.iterdir())
        assert kept == [br.name, "ckpt_000003", "ckpt_000004"], kept
    finally:
        algo.stop()


def test_restore_refuses_checkpoint_from_another_task(tmp_path):
    algo = tiny_config("maddpg", "cn").build_algo()
    algo.train()
    algo.save_to_path(str(tmp_path / "c"))
    algo.stop()
    other = tiny_config("maddpg", "ka").build_algo()
    try:
        with pytest.raises(UserError, match="from task 'cn'"):
            other.restore_from_path(str(tmp_path / "c"))
    finally:
        other.stop()


def _first_iteration(algo_name: str, **settings) -> tuple[dict, bool]:
    """The family metrics of a fresh tiny run's first iteration (seed 3), and whether its learner was local."""
    algo = tiny_config(algo_name, seed=3, steps_per_iteration=400, **settings).build_algo()
    try:
        return algo.train()["family"], algo.learner_group.is_local
    finally:
        algo.stop()


@pytest.mark.parametrize("algo_name", OFF_POLICY)
def test_same_seed_same_first_iterations(algo_name):
    (a, _), (b, _) = _first_iteration(algo_name), _first_iteration(algo_name)
    assert a["updates"] > 0
    keys = [k for k in a if k.startswith(("episode_return", "agent_return", "loss/", "q_mean"))]
    assert keys
    for k in keys:
        assert a[k] == b[k], k


def test_a_remote_learner_actor_makes_the_same_updates_as_the_local_learner():
    """num_learners=1 puts the learner in its own Ray actor (RLlib's LearnerGroup; the way to a GPU learner):
    same seed, same first iterations as the learner in the driver, to the bit."""
    (local, is_local), (remote, remote_is_local) = (_first_iteration("rma3c", num_learners=n) for n in (0, 1))
    assert is_local and not remote_is_local
    assert local["updates"] > 0
    keys = [k for k in local if k.startswith(("episode_return", "loss/", "q_mean", "adversary"))]
    assert any(k.startswith("loss/adversary") for k in keys), keys
    assert {k: remote[k] for k in keys} == {k: local[k] for k in keys}


def test_baseline_trained_with_noise_and_with_chi_star(tmp_path):
    rma3c = tiny_config("rma3c").build_algo()
    rma3c.train()
    rma3c.train()
    ckpt = tmp_path / "rma3c"
    rma3c.save_to_path(str(ckpt))
    rma3c.stop()
    assert (ckpt / "policy.pt").is_file()
    for perturb in ("noise", f"adversary:{ckpt}"):
        algo = tiny_config("maddpg", perturb=perturb).build_algo()
        try:
            for _ in range(2):
                fam = algo.train()["family"]
            assert fam["updates"] > 0 and np.isfinite(fam["loss/critic_loss"])
            runner = algo.env_runner_group.local_env_runner
            assert runner.perturber is not None and runner.perturber.mode == perturb.split(":")[0]
            # the env runner's agents act on perturbed observations, inside the budget
            obs = torch.zeros(3, 5, runner.obs_max)
            seen = runner.perturber(runner.module.nets, obs)
            assert 0 < seen.abs().max() <= rma3c.config.d + 1e-6
        finally:
            algo.stop()
    with pytest.raises(UserError, match="observation sizes"):
        tiny_config("maddpg", "ka", perturb=f"adversary:{ckpt}").build_algo()


def test_bad_configs_are_user_errors():
    for settings, needle in [
        ({"actor_lr": -1}, "actor_lr"),
        ({"gamma": 1.5}, "gamma"),
        ({"d": -0.1}, "budget d"),
        ({"warmup_steps": 10}, "warmup_steps"),
        ({"bogus": 1}, "unknown maddpg setting"),
        ({"gda_steps": 0}, "unknown maddpg setting"),
        ({"grad_clip_per": "layer"}, "grad_clip_per"),
    ]:
        with pytest.raises(UserError, match=needle):
            tiny_config("maddpg", **settings)
    with pytest.raises(UserError, match="gda_steps"):
        tiny_config("rma3c", gda_steps=0)
    with pytest.raises(UserError, match="trains its own adversary"):
        tiny_config("rma3c", perturb="noise")
    with pytest.raises(UserError, match="unknown algorithm"):
        tiny_config("dqn")


def test_crashed_env_runner_is_restarted(tmp_path):
    algo = tiny_config("maddpg", num_env_runners=1).build_algo()
    try:
        algo.train()
        pid = algo.env_runner_group.foreach_env_runner(lambda r: r.get_pid(), local_env_runner=False)[0]
        os.kill(pid, signal.SIGKILL)
        time.sleep(1.0)  # the kill lands before the next sample
        res = train_until(algo, lambda r: r["family"]["env_runner_restarts"] and r["family"]["env_steps"] > 0)
        assert res["family"]["env_runner_restarts"] >= 1
        new_pid = algo.env_runner_group.foreach_env_runner(lambda r: r.get_pid(), local_env_runner=False)[0]
        assert new_pid != pid
        fam = algo.train()["family"]
        assert fam["env_steps"] > 0 and fam["updates"] > 0
        algo.save_to_path(str(tmp_path / "after_crash"))
        assert (tmp_path / "after_crash" / "replay_buffer.npz").is_file()
    finally:
        algo.stop()


def test_corrupted_or_incomplete_checkpoints_are_refused_before_loading(tmp_path):
    from rma3c_ray.errors import CheckpointError

    algo = tiny_config("maddpg").build_algo()
    try:
        algo.train()
        good = tmp_path / "good"
        algo.save_to_path(str(good))
        algo.restore_from_path(str(good))  # a valid checkpoint loads
        import shutil

        for name, damage in [
            ("flipped", lambda p: _flip_byte(p / "learner_group" / "learner" / "state.pkl")),
            ("truncated", lambda p: _truncate(p / "replay_buffer.npz")),
            ("no_manifest", lambda p: (p / "MANIFEST.json").unlink()),
            ("missing_file", lambda p: (p / "policy.pt").unlink()),
            ("planted", lambda p: (p / "learner_group" / "planted.pkl").write_bytes(b"cos\nsystem\n(S'id'\ntR.")),
        ]:
            bad = tmp_path / name
            shutil.copytree(good, bad)
            damage(bad)
            with pytest.raises(CheckpointError):
                algo.restore_from_path(str(bad))
    finally:
        algo.stop()


def _flip_byte(p):
    b = bytearray(p.read_bytes())
    b[len(b) // 2] ^= 0xFF
    p.write_bytes(bytes(b))


def _truncate(p):
    p.write_bytes(p.read_bytes()[: p.stat().st_size // 2])


def test_nan_in_a_loss_stops_training_with_a_clear_error():
    from rma3c_ray.errors import NumericalFault

    algo = tiny_config("maddpg", critic_lr=1e30, actor_lr=1e30).build_algo()
    try:
        with pytest.raises(NumericalFault, match="non-finite"):
            for _ in range(20):
                algo.train()
    finally:
        algo.stop()


def test_nan_in_the_observations_stops_training_with_a_clear_error(tmp_path):
    """A broken adversary (NaN weights, as a real policy file) drives the world to NaN: the env runner stops the
    run with NumericalFault instead of filling the buffer with NaN."""
    from rma3c_ray.perturbation.chi_star import ADVERSARY_PREFIX, load_policy, save_policy
    from rma3c_ray.checkpoints import write_manifest
    from rma3c_ray.errors import NumericalFault

    rma3c = tiny_config("rma3c").build_algo()
    rma3c.train()
    ckpt = tmp_path / "rma3c"
    rma3c.save_to_path(str(ckpt))
    rma3c.stop()
    blob = load_policy(str(ckpt))
    sd = {k: (torch.full_like(v, float("nan")) if k.startswith(ADVERSARY_PREFIX) else v)
          for k, v in blob["state_dict"].items()}
    assert any(k.startswith(ADVERSARY_PREFIX) for k in sd)
    save_policy(ckpt / "policy.pt", sd, blob["meta"])
    write_manifest(ckpt)
    algo = tiny_config("maddpg", perturb=f"adversary:{ckpt}").build_algo()
    try:
        with pytest.raises(NumericalFault, match="non-finite observation"):
            algo.train()
    finally:
        algo.stop()


def test_a_file_swapped_after_the_check_is_never_loaded_and_another_runs_checkpoint_is_refused(tmp_path,
                                                                                               monkeypatch):
    """Issue #34 items 1-2, with signing on. A pickle swapped into the checkpoint right after verification
    (the hook sits between the check and the load) ran on ``--resume``; and run S2's signed checkpoint copied
    into run S (under S's name for another iteration, or its own) was resumed from."""
    import json
    import shutil

    from rma3c_ray import checkpoints
    from rma3c_ray.errors import CheckpointError
    from rma3c_ray.runs.loop import _restore
    from rma3c_ray.runs.rundir import RunDir

    monkeypatch.setenv(checkpoints.KEY_ENV, "k" * 32)
    runs = {}
    for name in ("S", "S2"):
        rd = RunDir(tmp_path / name)
        rd.root.mkdir()
        rd.write_meta({"mlflow_run_id": f"run-{name}"})
        runs[name] = rd
    algo = tiny_config("maddpg").build_algo()
    other = tiny_config("maddpg").build_algo()
    try:
        algo.train()
        own = runs["S"].save(algo)  # S's ckpt_000001
        algo.train()
        foreign = runs["S2"].save(algo)  # S2's ckpt_000002
        marker = tmp_path / "pwned"
        planted = f"cos\nsystem\n(S'touch {marker}'\ntR.".encode()
        swapped = []

        def swap(original):
            (original / "learner_group" / "learner" / "state.pkl").write_bytes(planted)
            swapped.append(original)

        monkeypatch.setattr(checkpoints, "AFTER_VERIFY", swap)
        r = _restore(other, runs["S"])  # the resume's own code path
        assert swapped == [own] and r.path == str(own) and not marker.exists()
        assert other.counters["env_steps"] > 0  # it restored what was checked (the fresh one has sampled none)
        monkeypatch.setattr(checkpoints, "AFTER_VERIFY", None)
        with pytest.raises(CheckpointError, match="does not match its sha256"):  # the swap was real
            _restore(other, runs["S"])
        assert not marker.exists()

        shutil.rmtree(own)
        for as_name in ("ckpt_000007", "ckpt_000002"):  # another iteration's name; S2's own iteration
            shutil.copytree(foreign, runs["S"].ckpts / as_name)
            (runs["S"].root / "latest").write_text(as_name)
            with pytest.raises(CheckpointError, match=r"belongs to run run-S2 at iteration 2, not to this run "
                                                      r"\(run-S\)") as e:
                _restore(other, runs["S"])
            assert "\n" not in str(e.value)
        # a manifest's binding rewritten without the key breaks its signature
        forged = runs["S"].ckpts / "ckpt_000002"
        m = json.loads((forged / checkpoints.MANIFEST).read_text())
        m["bind"]["run"] = "run-S"
        (forged / checkpoints.MANIFEST).write_text(json.dumps(m))
        with pytest.raises(CheckpointError, match="wrongly signed"):
            _restore(other, runs["S"])
    finally:
        algo.stop()
        other.stop()
