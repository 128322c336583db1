"""MAPPO (rma3c_ray.algorithms.mappo) on a real local Ray cluster: losses and GAE against hand-computed values,
the centralized value's input (the TRUE joint observation, learner only), every cooperative task, the
perturbation modes, config errors, a checkpoint round trip with resumed training, and a learning test."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch

from rma3c_ray.algorithms.mappo import MAPPOConfig
from rma3c_ray.algorithms.mappo.losses import clipped_value_loss, gae, huber, ppo_clip_loss
from rma3c_ray.algorithms.mappo.module import CENTRAL_OBS, CRITIC_ID, POLICY_ID, ValueNorm
from rma3c_ray.errors import UserError

pytestmark = pytest.mark.usefixtures("ray_local")

TINY = {"steps_per_iteration": 100, "num_envs_per_env_runner": 2, "hidden": (16,), "num_epochs": 2}


def mappo_config(task: str = "cn", perturb: str = "none", seed: int = 0, **settings) -> MAPPOConfig:
    """What ``rma3c_ray.runs.settings.build_config`` does for mappo, on the tiny budget."""
    cfg = MAPPOConfig()
    cfg.task, cfg.train_perturb, cfg.seed = task, perturb, seed
    for k, v in {**TINY, **settings}.items():
        assert k in vars(cfg), k
        setattr(cfg, k, v)
    cfg.validate()
    return cfg


def _local_learner_call(algo, fn):
    out = list(algo.learner_group.foreach_learner(fn))
    return out[0].get() if hasattr(out[0], "get") else out[0]


def _expected_rows(episodes, agents):
    """RLlib's learner row layout, rebuilt by hand from the episodes: per multi-agent episode, per agent, the
    chunk's timesteps 0..len (the last one is the bootstrap row). For each row: the agent's own (perturbed)
    observation, the agent's index, the concatenation of all agents' TRUE observations (infos) and of all
    agents' perturbed observations at that timestep."""
    obs, idx, central, perturbed = [], [], [], []
    for ep in episodes:
        for a in ep.agent_ids:
            sa = ep.agent_episodes[a]
            for t in range(len(sa) + 1):
                obs.append(sa.get_observations(t))
                idx.append(agents.index(a))
                central.append(np.concatenate([ep.agent_episodes[b].get_infos(t)["true_obs"] for b in agents]))
                perturbed.append(np.concatenate([ep.agent_episodes[b].get_observations(t) for b in agents]))
    return np.array(obs), np.array(idx), np.array(central), np.array(perturbed)


# ---------------------------------------------------------------------------------- pure functions
@pytest.mark.integration
def test_gae_hand_computed():
    # 3 real steps + the bootstrap row; gamma 0.9, lambda 0.5, V = [0.5, 1.0, -1.0] and V(s_3) = 2.0
    # delta = [1 + .9*1 - .5, 0 + .9*(-1) - 1, 2 + .9*2 + 1] = [1.4, -1.9, 4.8]
    # A_2 = 4.8, A_1 = -1.9 + .45*4.8 = 0.26, A_0 = 1.4 + .45*0.26 = 1.517; targets = A + V
    r, v = [1.0, 0.0, 2.0, 0.0], [0.5, 1.0, -1.0, 2.0]
    adv, tgt = gae(r, v, [0, 0, 0, 0], [0, 0, 1, 0], gamma=0.9, lambda_=0.5)
    np.testing.assert_allclose(adv[:3], [1.517, 0.26, 4.8], atol=1e-5)
    np.testing.assert_allclose(tgt[:3], [2.017, 1.26, 3.8], atol=1e-5)
    # terminated instead of truncated: no bootstrap, delta_2 = 2 + 1 = 3, A_1 = -1.9 + 1.35, A_0 = 1.4 - .45*.55
    adv, _ = gae(r, v, [0, 0, 1, 0], [0, 0, 0, 0], gamma=0.9, lambda_=0.5)
    np.testing.assert_allclose(adv[:3], [1.1525, -0.55, 3.0], atol=1e-5)
    # two chunks back to back: the second does not leak into the first
    adv2, _ = gae(r + [5.0, 0.0], v + [3.0, 1.0], [0] * 6, [0, 0, 1, 0, 1, 0], gamma=0.9, lambda_=0.5)
    np.testing.assert_allclose(adv2[:3], [1.517, 0.26, 4.8], atol=1e-5)
    np.testing.assert_allclose(adv2[4], 5.0 + 0.9 * 1.0 - 3.0, atol=1e-5)


@pytest.mark.integration
def test_losses_hand_computed():
    # Huber, delta 10: e^2/2 inside, 10 (|e| - 5) outside, symmetric (marlbenchmark's is 0 below -delta)
    np.testing.assert_allclose(huber(torch.tensor([0.5, -3.0, 12.0, -12.0]), 10.0), [0.125, 4.5, 70.0, 70.0])
    # value clipping 0.2: V 1.0 from V_old 0.0 -> V_clip 0.2; target 2: max(huber(1.0), huber(1.8)) = 1.62
    v, old, tgt = torch.tensor([1.0, 0.1]), torch.tensor([0.0, 0.0]), torch.tensor([2.0, -1.0])
    assert clipped_value_loss(v, old, tgt, clip=0.2, delta=10.0).item() == pytest.approx((1.62 + 0.605) / 2)
    mask = torch.tensor([True, False])
    assert clipped_value_loss(v, old, tgt, clip=0.2, delta=10.0, mask=mask).item() == pytest.approx(1.62)
    # PPO clip 0.2: ratios 1.5, 0.5; A = +1 -> min(1.5, 1.2), min(0.5, 0.8); A = -1 -> -1.5, -0.8
    ratio = torch.tensor([1.5, 0.5])
    assert ppo_clip_loss(ratio, torch.tensor([1.0, 1.0]), 0.2).item() == pytest.approx(-0.85)
    assert ppo_clip_loss(ratio, torch.tensor([-1.0, -1.0]), 0.2).item() == pytest.approx(1.15)


@pytest.mark.integration
def test_value_norm_hand_computed():
    vn = ValueNorm(beta=0.5)
    vn.update(torch.tensor([1.0, 3.0]))  # mean 1 / 0.5 = 2, mean sq 2.5 / 0.5 = 5 -> var 1
    m, var = vn.mean_var()
    assert (m.item(), var.item()) == pytest.approx((2.0, 1.0))
    assert vn.normalize(torch.tensor(4.0)).item() == pytest.approx(2.0)
    vn.update(torch.tensor([5.0]))  # rm 3, rmsq 13.75, debias .75 -> mean 4, var 18.333 - 16
    m, var = vn.mean_var()
    assert (m.item(), var.item()) == pytest.approx((4.0, 55.0 / 3 - 16.0), rel=1e-5)
    assert vn.denormalize(vn.normalize(torch.tensor(-7.0))).item() == pytest.approx(-7.0, rel=1e-5)


# ---------------------------------------------------------------------------------- config
@pytest.mark.integration
def test_defaults_are_marlbenchmark_mpe():
    cfg = MAPPOConfig()
    assert (cfg.actor_lr, cfg.critic_lr, cfg.gamma, cfg.lambda_, cfg.clip_param, cfg.num_epochs, cfg.num_mini_batch,
            cfg.entropy_coeff, cfg.grad_clip, cfg.hidden, cfg.episode_len) == (7e-4, 7e-4, 0.99, 0.95, 0.2, 10, 1, 0.01,
                                                                              10.0, (64,), 25)
    assert (cfg.huber_delta, cfg.vf_clip_param, cfg.use_valuenorm, cfg.use_kl_loss) == (10.0, 0.2, True, False)
    assert cfg.algo_name == "mappo" and cfg.has_adversary is False and cfg.steps_per_iteration == 3200


@pytest.mark.integration
def test_competitive_tasks_are_refused():
    for task in ("ka", "pd"):
        with pytest.raises(UserError, match=rf"^mappo supports cooperative tasks only \(cn, cn4, cn6, et\), as in "
                                            rf"the paper; got '{task}'$"):
            mappo_config(task)


@pytest.mark.integration
def test_bad_configs_are_user_errors(tmp_path):
    for settings, needle in [
        ({"actor_lr": -1}, "actor_lr must be a finite number > 0"),
        ({"critic_lr": 0}, "critic_lr"),
        ({"gamma": 1.5}, r"gamma must be a number in \[0, 1\) \(marlbenchmark: 0\.99\)"),
        ({"lambda_": 2.0}, "lambda_"),
        ({"clip_param": 0}, "clip_param"),
        ({"num_epochs": 0}, "num_epochs"),
        ({"num_mini_batch": 0}, "num_mini_batch"),
        ({"entropy_coeff": -0.1}, "entropy_coeff"),
        ({"grad_clip": 0}, "grad_clip"),
        ({"d": -0.5}, "budget d"),
        ({"hidden": ()}, "hidden"),
        ({"reward_mode": "mpe2"}, "reward_mode"),
        ({"steps_per_iteration": 0}, "steps_per_iteration"),
        ({"num_learners": 2}, "num_learners"),
    ]:
        with pytest.raises(UserError, match=needle):
            mappo_config(**settings)
    with pytest.raises(UserError, match="unknown perturbation"):
        mappo_config(perturb="bogus")
    with pytest.raises(UserError, match="no exported policy"):
        mappo_config(perturb=f"adversary:{tmp_path / 'missing'}")
    with pytest.raises(UserError, match="unknown task"):
        mappo_config("nope")


@pytest.mark.integration
def test_registered_for_the_cli():
    from rma3c_ray.algorithms import ALGORITHMS
    from rma3c_ray.runs.settings import build_config

    spec = ALGORITHMS["mappo"]
    assert spec.on_policy and spec.cooperative_only and spec.config_class() is MAPPOConfig
    cfg = build_config("mappo", "et", 3, "noise", {"steps_per_iteration": 100, "hidden": [32]})
    assert (cfg.task, cfg.seed, cfg.train_perturb, cfg.hidden) == ("et", 3, "noise", (32,))
    with pytest.raises(UserError, match="cooperative tasks only"):
        build_config("mappo", "ka", 0, "none", {})


# ---------------------------------------------------------------------------------- on Ray
@pytest.mark.integration
@pytest.mark.parametrize("task", ["cn", "cn4", "cn6", "et"])
def test_smoke_every_cooperative_task(task):
    cfg = mappo_config(task)
    algo = cfg.build_algo()
    try:
        for _ in range(2):
            fam = algo.train()["family"]
        n = len(cfg.task_info()["agents"])
        assert fam["env_steps"] == 100 and fam["env_steps_lifetime"] == 200 and fam["episodes_lifetime"] == 8
        assert fam["updates_lifetime"] == 4 and fam["env_steps_per_s"] > 0
        for k in ("loss/policy_loss", "loss/value_loss", "loss/actor_loss", "loss/critic_loss", "entropy",
                  "episode_return_mean", "vf_explained_var"):
            assert np.isfinite(fam[k]), k
        assert len([k for k in fam if k.startswith("agent_return/")]) == n
        # shared team reward: every agent's return is the same, their sum is the episode return
        assert sum(fam[f"agent_return/{a}"] for a in cfg.task_info()["agents"]) == pytest.approx(
            fam["episode_return_mean"]
        )
        assert algo.counters["episodes"] == 8 and algo.counters["env_steps"] == 200
    finally:
        algo.stop()


@pytest.mark.integration
def test_same_seed_same_first_iterations():
    runs = []
    for _ in range(2):
        algo = mappo_config(seed=3, perturb="noise").build_algo()
        try:
            runs.append([algo.train()["family"] for _ in range(2)][-1])
        finally:
            algo.stop()
    keys = [k for k in runs[0] if k.startswith(("episode_return", "agent_return", "loss/", "entropy"))]
    assert len(keys) >= 8
    for k in keys:
        assert runs[0][k] == runs[1][k], k


@pytest.mark.integration
def test_central_value_sees_true_joint_obs_and_stays_on_the_learner():
    """Under w/ N the actor's observations are perturbed; the value input of every row is nonetheless the
    concatenation of ALL agents' TRUE observations at that row's timestep. The critic exists on the learner
    only: the (remote) env runner builds the actor alone, and the weights RLlib ships to env runners hold no
    critic parameter."""
    cfg = mappo_config(perturb="noise", num_env_runners=1)
    agents, d = cfg.task_info()["agents"], cfg.d
    algo = cfg.build_algo()
    try:
        group = algo.env_runner_group
        assert group.foreach_env_runner(lambda r: sorted(r.module.keys()), local_env_runner=False) == [[POLICY_ID]]
        assert group.foreach_env_runner(lambda r: [type(c).__name__ for c in r._env_to_module.connectors],
                                        local_env_runner=False)[0].count("AddCentralObs") == 0
        shipped = algo.learner_group.get_state(components="learner/rl_module", inference_only=True)
        shipped = shipped["learner"]["rl_module"]
        assert shipped[CRITIC_ID] == {} and len(shipped[POLICY_ID]) > 0
        # a real sample from the remote env runner (two finished episodes and two 5-step chunks)
        episodes = group.foreach_env_runner(lambda r: r.sample(num_timesteps=60), local_env_runner=False)[0]
        for ep in episodes:
            for sa in ep.agent_episodes.values():
                assert set(sa.extra_model_outputs) <= {"action_dist_inputs", "action_logp", "weights_seq_no"}
        obs, idx, central, perturbed = _expected_rows(episodes, agents)

        def run(learner):
            pipe = learner._learner_connector
            names = [type(c).__name__ for c in pipe.connectors]
            assert "GeneralAdvantageEstimation" not in names and names.index("AddCentralObs") == 1
            batch = pipe(rl_module=learner.module, batch={}, episodes=copy.deepcopy(episodes), shared_data={},
                         metrics=learner.metrics)
            return {k: v.cpu().numpy() for k, v in batch[POLICY_ID].items()}

        b = _local_learner_call(algo, run)
        np.testing.assert_array_equal(b["obs"], obs)  # our row layout is RLlib's
        np.testing.assert_array_equal(b[CENTRAL_OBS], central)  # the value input: true joint observation
        assert b[CENTRAL_OBS].shape[1] == sum(cfg.task_info()["obs_dims"])
        dim = cfg.task_info()["obs_dims"][0]
        own = np.stack([central[r, i * dim:(i + 1) * dim] for r, i in enumerate(idx)])
        gap = np.abs(b["obs"] - own)
        assert gap.max() <= d + 1e-5 and (gap > 1e-3).mean() > 0.9  # the actor saw a perturbed copy of its own
        assert np.abs(b[CENTRAL_OBS] - perturbed).max() > 0.1  # ... and the critic not the perturbed ones
        # a training iteration through the remote runner; afterwards it acts with the learner's new actor
        fam = algo.train()["family"]
        assert fam["env_steps"] == 100 and np.isfinite(fam["loss/value_loss"])
        remote = group.foreach_env_runner(lambda r: r.module.get_state(), local_env_runner=False)[0]
        actor = algo.learner_group.get_state(components=f"learner/rl_module/{POLICY_ID}")["learner"]["rl_module"]
        assert list(remote) == [POLICY_ID]
        for k, v in remote[POLICY_ID].items():
            np.testing.assert_array_equal(v, actor[POLICY_ID][k], err_msg=k)
    finally:
        algo.stop()


@pytest.mark.integration
def test_gae_uses_the_central_value():
    """End to end on sampled episodes (finished episodes and chunks cut mid-episode): advantages and value targets
    equal a hand-written GAE loop over V = ValueNorm.denormalize(central_vf(true joint obs))."""
    gamma, lam, m, s = 0.9, 0.8, -5.0, 2.0
    cfg = mappo_config(gamma=gamma, lambda_=lam)
    agents = cfg.task_info()["agents"]
    algo = cfg.build_algo()
    try:
        episodes = algo.env_runner_group.local_env_runner.sample(num_timesteps=60)
        _, _, central, _ = _expected_rows(episodes, agents)
        rewards, finished = [], []
        for ep in episodes:
            for a in ep.agent_ids:
                n = len(ep.agent_episodes[a])
                rewards += list(ep.agent_episodes[a].get_rewards()) + [None]  # None: the bootstrap row
                finished += [False] * (n - 1) + [ep.is_done, False]
        assert any(finished) and not all(ep.is_done for ep in episodes)  # both kinds of chunk end are covered

        def run(learner):
            critic = learner.module[CRITIC_ID].unwrapped()
            vn = critic.value_norm  # a non-trivial normaliser: mean m, std s
            vn.debiasing_term.fill_(1.0)
            vn.running_mean.fill_(m)
            vn.running_mean_sq.fill_(s * s + m * m)
            batch = learner._learner_connector(rl_module=learner.module, batch={}, episodes=copy.deepcopy(episodes),
                                               shared_data={}, metrics=learner.metrics)[POLICY_ID]
            with torch.no_grad():
                v_norm = critic.compute_values({CENTRAL_OBS: torch.as_tensor(central)}).numpy()
            return {k: v.cpu().numpy() for k, v in batch.items()}, v_norm

        b, v_norm = _local_learner_call(algo, run)
        values = m + s * v_norm
        adv = np.zeros(len(rewards))
        running = 0.0
        for t in reversed(range(len(rewards))):
            if rewards[t] is None:  # bootstrap row: nothing to learn, ends the recursion of the chunk before it
                running = 0.0
                continue
            # a finished episode ends at the 25-step limit with no bootstrap (marlbenchmark; RLlib marks it
            # terminated), a chunk cut mid-episode bootstraps from V of its last observation
            delta = rewards[t] + gamma * (0.0 if finished[t] else values[t + 1]) - values[t]
            running = delta + gamma * lam * running
            adv[t] = running
        real = np.array([r is not None for r in rewards])
        np.testing.assert_array_equal(b["loss_mask"], real)
        np.testing.assert_array_equal(b["terminateds"], finished)
        np.testing.assert_allclose(b["vf_preds"], v_norm, rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(b["value_targets"][real], (adv + values)[real], rtol=1e-4, atol=1e-3)
        std_adv = (adv[real] - adv[real].mean()) / (adv[real].std() + 1e-5)
        np.testing.assert_allclose(b["advantages"][real], std_adv, rtol=1e-4, atol=1e-4)
    finally:
        algo.stop()


@pytest.mark.integration
def test_perturbation_modes_noise_and_chi_star(tmp_path):
    from rma3c_ray.algorithms.core import StackedMLP
    from rma3c_ray.perturbation.chi_star import load_adversaries
    from rma3c_ray.algorithms.mappo.perturb import FrozenChiStar
    from tests.conftest import tiny_config

    rma3c = tiny_config("rma3c")
    algo = rma3c.build_algo()
    try:
        algo.train()
        algo.train()
        ckpt = str(tmp_path / "rma3c")
        algo.save_to_path(ckpt)
    finally:
        algo.stop()
    cfg = mappo_config(perturb=f"adversary:{ckpt}", d=0.3)
    info = cfg.task_info()
    # the env-side chi* is the checkpoint's StackedMLP: o + d * tanh(chi*(o)), agent by agent
    blob = load_adversaries(ckpt, {"obs_dims": info["obs_dims"]})
    net = StackedMLP(len(info["agents"]), max(info["obs_dims"]), max(info["obs_dims"]),
                     tuple(blob["meta"]["settings"]["hidden"]), in_dims=info["obs_dims"], out_dims=info["obs_dims"])
    net.load_state_dict(blob["state_dict"])
    chi = FrozenChiStar.from_checkpoint(ckpt, info, 0.3)
    x = torch.randn(len(info["agents"]), 4, max(info["obs_dims"]))
    ref = 0.3 * torch.tanh(net(x)).detach().numpy()
    for i, a in enumerate(info["agents"]):
        for k in range(4):
            np.testing.assert_allclose(chi(a, x[i, k].numpy()), ref[i, k], rtol=1e-5, atol=1e-6)
    for perturb, kind in [("noise", "NoisePerturbation"), (f"adversary:{ckpt}", "AdversaryPerturbation")]:
        cfg = mappo_config(perturb=perturb, d=0.3)
        algo = cfg.build_algo()
        try:
            runner = algo.env_runner_group.local_env_runner
            env = runner.env.unwrapped.envs[0].unwrapped
            assert type(env.par_env.perturbation).__name__ == kind
            fam = algo.train()["family"]
            assert np.isfinite(fam["loss/value_loss"]) and fam["episodes_lifetime"] == 4
            episodes = runner.sample(num_timesteps=50)
            for ep in episodes:
                for a, sa in ep.agent_episodes.items():
                    seen = np.array(sa.get_observations(slice(0, len(sa) + 1)))
                    true = np.array([i["true_obs"] for i in sa.get_infos(slice(0, len(sa) + 1))])
                    assert 0 < np.abs(seen - true).max() <= 0.3 + 1e-5
                    if kind == "AdversaryPerturbation":  # exactly chi*, applied before the actor sees it
                        np.testing.assert_allclose(seen, true + np.stack([chi(a, o) for o in true]), atol=1e-5)
        finally:
            algo.stop()
    with pytest.raises(UserError, match="observation sizes"):
        mappo_config("cn4", perturb=f"adversary:{ckpt}")


@pytest.mark.integration
def test_checkpoint_round_trip_and_resume(tmp_path):
    from ray.rllib.core import COMPONENT_LEARNER, COMPONENT_OPTIMIZER, COMPONENT_RL_MODULE

    def learner_state(a):
        s = a.learner_group.get_state(components=[f"{COMPONENT_LEARNER}/{COMPONENT_RL_MODULE}",
                                                  f"{COMPONENT_LEARNER}/{COMPONENT_OPTIMIZER}"])[COMPONENT_LEARNER]
        return s[COMPONENT_RL_MODULE], s[COMPONENT_OPTIMIZER]

    algo = mappo_config().build_algo()
    for _ in range(3):
        algo.train()
    path = tmp_path / "ckpt"
    algo.save_to_path(str(path))
    modules, optim = learner_state(algo)
    counters, it = dict(algo.counters), algo.iteration
    algo.stop()
    assert (path / "policy.pt").is_file() and (path / "family_state.json").is_file()
    from rma3c_ray.orchestration.evaluation import evaluate, policy_runner, train_best_response

    for perturb in ("none", "noise"):  # the exported actor alone, under a test perturbation
        rets = evaluate(str(path), perturb, episodes=4, num_envs=2)
        assert rets.shape == (4,) and np.isfinite(rets).all()
    runner = policy_runner(str(path), num_envs=2)  # the registry routes a MAPPO policy to MAPPO's runner
    try:
        assert type(runner).__name__ == "MAPPOEnvRunner"
    finally:
        runner.stop()
    assert modules[CRITIC_ID]["value_norm.debiasing_term"] > 0  # the normaliser has state worth keeping

    with pytest.raises(UserError, match="best-response is not available for MAPPO"):  # said, not a traceback
        train_best_response(str(path), str(tmp_path / "br"), episodes=4)

    algo2 = mappo_config().build_algo()
    try:
        algo2.restore_from_path(str(path))
        modules2, optim2 = learner_state(algo2)
        for mid in (POLICY_ID, CRITIC_ID):
            assert modules[mid].keys() == modules2[mid].keys()
            for k in modules[mid]:
                np.testing.assert_array_equal(modules[mid][k], modules2[mid][k], err_msg=f"{mid}/{k}")
        assert optim.keys() == optim2.keys()
        for name in optim:
            for pid, st in optim[name]["state"]["state"].items():
                for k, v in st.items():
                    np.testing.assert_array_equal(v, optim2[name]["state"]["state"][pid][k], err_msg=f"{name}/{k}")
        assert algo2.iteration == it and algo2.counters == counters
        runner_state = algo2.env_runner_group.local_env_runner.module.get_state()
        assert list(runner_state) == [POLICY_ID]
        for k, v in runner_state[POLICY_ID].items():  # the env runner acts with the restored actor
            np.testing.assert_array_equal(v, modules[POLICY_ID][k], err_msg=k)
        fam = algo2.train()["family"]
        assert algo2.iteration == it + 1
        assert fam["env_steps_lifetime"] == counters["env_steps"] + fam["env_steps"]
        assert fam["episodes_lifetime"] == counters["episodes"] + 4
        assert fam["updates_lifetime"] == counters["updates"] + fam["updates"]
    finally:
        algo2.stop()
    other = mappo_config("cn4").build_algo()
    try:
        with pytest.raises(UserError, match="from task 'cn'"):
            other.restore_from_path(str(path))
        import shutil

        from rma3c_ray.errors import CheckpointError

        bad = tmp_path / "incomplete"
        shutil.copytree(path, bad)
        (bad / "family_state.json").unlink()
        with pytest.raises(CheckpointError, match="incomplete"):
            other.restore_from_path(str(bad))
    finally:
        other.stop()


@pytest.mark.integration
def test_crashed_env_runner_is_restarted_with_the_current_actor():
    import os
    import signal
    import time

    from tests.conftest import train_until

    algo = mappo_config(num_env_runners=1).build_algo()
    try:
        algo.train()
        group = algo.env_runner_group
        pid = group.foreach_env_runner(lambda r: __import__("os").getpid(), local_env_runner=False)[0]
        os.kill(pid, signal.SIGKILL)
        time.sleep(1.0)  # the kill lands before the next sample
        fam = train_until(algo, lambda r: r["family"]["env_runner_restarts"] and r["family"]["env_steps"] > 0)["family"]
        assert fam["env_runner_restarts"] == 1 and fam["env_steps"] == 100
        assert group.foreach_env_runner(lambda r: __import__("os").getpid(), local_env_runner=False)[0] != pid
        remote = group.foreach_env_runner(lambda r: r.module.get_state(), local_env_runner=False)[0][POLICY_ID]
        actor = algo.learner_group.get_state(components=f"learner/rl_module/{POLICY_ID}")["learner"]["rl_module"]
        for k, v in remote.items():
            np.testing.assert_array_equal(v, actor[POLICY_ID][k], err_msg=k)
    finally:
        algo.stop()


@pytest.mark.integration
def test_non_finite_loss_stops_training_with_a_clear_error():
    from rma3c_ray.errors import NumericalFault

    algo = mappo_config(actor_lr=1e30, critic_lr=1e30).build_algo()
    try:
        with pytest.raises(NumericalFault, match="non-finite"):
            for _ in range(10):
                algo.train()
    finally:
        algo.stop()


# learning: default settings, 20 iterations x 3200 env steps = 64,000 env steps (2,560 episodes); the mean
# return of the last two iterations (256 episodes) must beat a uniform random discrete policy by >= 50
LEARN_ITERS, LEARN_MARGIN = 20, 50.0


@pytest.mark.learning
def test_learning_on_cn_beats_random():
    from rma3c_ray.envs.rollout import random_returns

    random_mean = float(random_returns("cn", episodes=200, action_mode="discrete").mean())  # about -711
    cfg = MAPPOConfig()
    cfg.task, cfg.seed = "cn", 0
    cfg.validate()
    algo = cfg.build_algo()
    try:
        rets = [algo.train()["family"]["episode_return_mean"] for _ in range(LEARN_ITERS)]
        assert algo.counters["env_steps"] == LEARN_ITERS * 3200
    finally:
        algo.stop()
    final = float(np.mean(rets[-2:]))
    print(f"mappo cn: random {random_mean:.1f}, returns {[round(r, 1) for r in rets]}, final {final:.1f}")
    assert final > random_mean + LEARN_MARGIN, (random_mean, rets)
