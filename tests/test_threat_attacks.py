"""The threat model (``envs.threat``: perturb_scope, d_units, attacked_agents) and the per-state attack suite
(``perturbation.attacks``: random-vertex, mad, critic): each does what it says, on real rollouts, real networks
and (for the return-level checks) the demo's trained MADDPG policies."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from rma3c_ray.envs import TASKS, make_env
from rma3c_ray.envs.rollout import random_action, random_team_observations
from rma3c_ray.envs.threat import REFERENCE_STD_FILE, budget_scale, measure_reference_std, uninformative_coords
from rma3c_ray.errors import UserError

REPO = Path(__file__).resolve().parents[1]
# cn (3 agents): the others' communication, silent agents (envs/threat.py, TaskSpec.uninformative)
CN_COMM = list(range(14, 18))


def _rollout_obs(task: str, episodes: int = 20, seed: int = 0) -> dict[str, np.ndarray]:
    return random_team_observations(task, episodes, seed)


@pytest.mark.unit
@pytest.mark.parametrize("task", list(TASKS))
def test_uninformative_coordinates_are_the_constant_ones(task):
    """The declared layout (``TaskSpec.uninformative``) is exactly the set of coordinates that never change."""
    obs = _rollout_obs(task)
    agents = list(obs)
    for a, dead in zip(agents, uninformative_coords(task, agents)):
        constant = np.flatnonzero(np.ptp(obs[a], axis=0) < 1e-6).tolist()
        assert dead == constant, (task, a)
    if task == "cn":
        assert uninformative_coords("cn", agents) == [CN_COMM] * 3


@pytest.mark.unit
def test_reference_std_file_is_what_its_command_measures():
    doc = json.loads(REFERENCE_STD_FILE.read_text())
    assert "python -m rma3c_ray.envs.threat --write" in doc["made_by"]
    assert set(doc["tasks"]) == set(TASKS)
    fresh = measure_reference_std("cn", episodes=200)
    for a, std in doc["tasks"]["cn"].items():
        std, f = np.asarray(std), np.asarray(fresh[a])
        assert (std[CN_COMM] == 0).all() and (std[:14] > 0.1).all()
        np.testing.assert_allclose(f[:14], std[:14], rtol=0.2)  # 200 vs 1000 episodes of the same process


@pytest.mark.unit
def test_budget_scale_combines_scope_units_and_agents():
    agents, dims = ["agent_0", "agent_1", "agent_2"], [18] * 3
    assert all((b == 1).all() for b in budget_scale("cn", agents, dims))
    inf = budget_scale("cn", agents, dims, "informative")
    assert all((b[CN_COMM] == 0).all() and (b[:14] == 1).all() for b in inf)
    std = budget_scale("cn", agents, dims, "all", "std")
    ref = json.loads(REFERENCE_STD_FILE.read_text())["tasks"]["cn"]
    assert all(np.array_equal(b, ref[a]) for b, a in zip(std, agents))
    one = budget_scale("cn", agents, dims, "informative", "std", [1])
    assert (one[0] == 0).all() and (one[2] == 0).all() and np.array_equal(one[1][:14], ref["agent_1"][:14])
    for bad, msg in [(dict(scope="some"), "perturb_scope"), (dict(units="sd"), "d_units"),
                     (dict(attacked_agents=[3]), "agents 0..2"), (dict(attacked_agents=[]), "non-empty")]:
        kw = {"scope": "all", "units": "abs", **bad}
        with pytest.raises(UserError, match=msg):
            budget_scale("cn", agents, dims, kw["scope"], kw["units"], kw.get("attacked_agents"))


@pytest.mark.unit
@pytest.mark.parametrize("units", ["abs", "std"])
def test_env_side_noise_stays_in_the_scaled_box_and_off_the_comm_channel(units):
    agents = ["agent_0", "agent_1", "agent_2"]
    scale = dict(zip(agents, budget_scale("cn", agents, [18] * 3, "informative", units)))
    env = make_env("cn", perturb="noise", d=0.5, noise_std=2.0, budget_scale=scale)  # wide noise: often clipped
    obs, infos = env.reset(seed=0)
    moved = np.zeros(18, bool)
    for _ in range(25):
        for a in agents:
            delta = obs[a] - infos[a]["true_obs"]
            assert (np.abs(delta) <= 0.5 * scale[a] + 1e-6).all()
            assert (delta[CN_COMM] == 0).all()
            moved |= np.abs(delta) > 1e-6
        obs, _, _, _, infos = env.step({a: random_action(env.action_space(a), np.random.default_rng(0))
                                        for a in agents})
    assert moved[:14].all()  # every informative coordinate is perturbed


def _config(algo="rma3c", **settings):
    from rma3c_ray.runs.settings import build_config

    return build_config(algo, "cn", 0, "none", {"hidden": [16, 16], **settings})


@pytest.mark.unit
def test_own_adversary_and_w_n_follow_the_threat_model():
    """RMA3C's own adversary (``JointNets.perturb``) and the w/ N torch perturber under informative + std: never
    the comm channel, every coordinate within d * std; the paper's threat model still moves the comm channel."""
    from rma3c_ray.algorithms.common.perturbers import build_perturber
    from rma3c_ray.algorithms.core import JointNets

    ref = np.stack(list(json.loads(REFERENCE_STD_FILE.read_text())["tasks"]["cn"].values()))[:, None]  # (3, 1, 18)
    obs = torch.as_tensor(np.stack([v[:64] for v in _rollout_obs("cn", 3).values()]), dtype=torch.float32)
    for scope, units in [("informative", "std"), ("all", "abs")]:
        cfg = _config(perturb_scope=scope, d_units=units, d=0.5)
        nets = JointNets([18] * 3, 5, (16, 16), adversary=True, budget_scale=cfg.budget_scale())
        with torch.no_grad():
            nets.adversaries.biases[-1].fill_(3.0)  # saturated: the move is the whole radius
            rho = nets.perturb(obs, 0.5)
        delta = (rho - obs).abs()
        bound = torch.as_tensor(0.5 * (ref if units == "std" else np.ones_like(ref)), dtype=torch.float32)
        assert (delta <= bound + 1e-6).all()
        assert (delta[:, :, CN_COMM] == 0).all() == (scope == "informative")
        np.testing.assert_allclose(delta[:, :, :14].amax(1), bound[:, 0, :14] * np.tanh(3.0), rtol=0.05)
    wn = _config("maddpg", perturb_scope="informative", d_units="std", d=0.5)
    wn.train_perturb = "noise"
    nets = JointNets([18] * 3, 5, (16, 16), budget_scale=wn.budget_scale())
    rho = build_perturber(wn, nets)(nets, obs, generator=torch.Generator().manual_seed(0))
    assert ((rho - obs)[:, :, CN_COMM] == 0).all()
    assert ((rho - obs).abs() <= torch.as_tensor(0.5 * ref, dtype=torch.float32) + 1e-6).all()


@pytest.mark.unit
def test_paper_threat_model_is_unchanged():
    """all + abs + every agent: no scale in the config (the networks' budget is the padding mask itself)."""
    from rma3c_ray.algorithms.core import JointNets

    assert _config().budget_scale() is None
    nets = JointNets([18, 10], 5, (8,), adversary=True)
    assert torch.equal(nets.budget, nets.obs_mask) and "budget" not in nets.state_dict()


# --------------------------------------------------------------------------------------------- attacks
def _policy_nets(seed=0):
    from rma3c_ray.algorithms.core import JointNets

    torch.manual_seed(seed)
    return JointNets([18] * 3, 5, (32, 32))


def _kl(nets, obs, rho):
    lp, lq = torch.log_softmax(nets.actors(obs), -1), torch.log_softmax(nets.actors(rho), -1)
    return float((lp.exp() * (lp - lq)).sum(-1).mean())


@pytest.mark.unit
def test_attacks_stay_admissible_and_mad_and_critic_beat_random_corners():
    """Every attack lies in the box d * b; random-vertex on its corners; mad finds a larger KL than random corners
    and than its own random start; critic finds a lower Q than random corners (same budget, same states)."""
    from rma3c_ray.algorithms.common.perturbers import padded_budget
    from rma3c_ray.perturbation.attacks import make_attack

    nets = _policy_nets()
    obs = torch.as_tensor(np.stack([v[:200] for v in _rollout_obs("cn", 10).values()]), dtype=torch.float32)
    cfg = _config("maddpg", perturb_scope="informative", d_units="std")
    budget = padded_budget([18] * 3, cfg.budget_scale())
    d = 0.5

    def q(o, joint):  # one joint action per critic (n, B, n, A), as the attack passes it
        return nets.critics(nets.critic_input(nets.flat_obs(o), joint), frozen=True).squeeze(-1)

    def own_q(rho):  # mean over agents of Q_i with agent i acting on rho_i, the others on o (the attack's target)
        with torch.no_grad():
            clean, pert = torch.softmax(nets.actors(obs), -1), torch.softmax(nets.actors(rho), -1)
            qs = []
            for i in range(3):
                joint = clean.clone()
                joint[i] = pert[i]
                qs.append(q(obs, joint.transpose(0, 1).unsqueeze(0).expand(3, -1, -1, -1))[i])
            return float(torch.stack(qs).mean())

    g = torch.Generator().manual_seed(0)
    out = {}
    for name in ("random-vertex", "mad", "critic"):
        atk = make_attack(name, d, budget, actor_logits=lambda x: nets.actors(x, frozen=True), critic=q, generator=g)
        with torch.no_grad():  # as the env runner calls it (``JointModule.act`` runs without gradients)
            rho = atk(None, obs)
        delta = (rho - obs).abs()
        assert (delta <= d * budget + 1e-6).all() and (delta[:, :, CN_COMM] == 0).all()
        out[name] = rho
    np.testing.assert_allclose((out["random-vertex"] - obs).abs(), (d * budget).expand_as(obs), atol=1e-6)
    start = obs + (2 * torch.rand(obs.shape, generator=torch.Generator().manual_seed(1)) - 1) * d * budget
    with torch.no_grad():
        kl = {k: _kl(nets, obs, v) for k, v in out.items()}
        assert kl["mad"] > 1.5 * max(kl["random-vertex"], _kl(nets, obs, start))
    qs = {k: own_q(v) for k, v in out.items()}
    assert qs["critic"] < qs["random-vertex"] and qs["critic"] < qs["mad"] and qs["critic"] < own_q(obs)
    with pytest.raises(UserError, match="critics"):
        make_attack("critic", d, budget, actor_logits=nets.actors, critic=None)
    with pytest.raises(UserError, match="unknown attack"):
        make_attack("fgsm", d, budget)


@pytest.mark.integration
def test_attack_suite_on_a_trained_maddpg(trained):
    """The demo's MADDPG (trained w/ N at d = 0.25, seed 0, 3000 episodes; the demo trains no clean one), tested
    at the paper's d = 1: the critic attack lowers the return far more than the truncated-normal noise and random
    corners of the same ball; with the comm channel left out it still bites; attacking agent 0 alone is far
    weaker (on a clean-trained MADDPG, 300 episodes: critic -933.6, noise -592.2, random corners -600.8, critic
    informative -921.9, agent 0 alone -652.1; standard errors 5-9). mad's own objective
    is checked on fixed states above (on this task it barely moves the return: docs/results/README.md, attack
    strength). Same seeds,
    300 episodes each."""
    from rma3c_ray.orchestration.evaluation import evaluate

    ck = trained[("maddpg", "noise", 0)]["checkpoint"]
    r = {p: evaluate(ck, p, 300, seed=7, d=1.0) for p in ("none", "noise", "random-vertex", "critic")}
    r["critic-inf"] = evaluate(ck, "critic", 300, seed=7, d=1.0, threat={"perturb_scope": "informative"})
    r["critic-one"] = evaluate(ck, "critic", 300, seed=7, d=1.0, threat={"attacked_agents": [0]})
    mean = {k: v.mean() for k, v in r.items()}
    se = {k: v.std() / np.sqrt(len(v)) for k, v in r.items()}
    print({k: round(float(v), 1) for k, v in mean.items()})
    for ref in ("noise", "random-vertex"):
        assert mean["critic"] < mean[ref] - 4 * np.hypot(se["critic"], se[ref])
    assert mean["critic-inf"] < mean["noise"] - 3 * np.hypot(se["critic-inf"], se["noise"])
    assert mean["critic"] < mean["critic-one"] - 3 * np.hypot(se["critic"], se["critic-one"])


@pytest.mark.integration
def test_evaluate_cli_runs_the_suite_and_refuses_what_a_policy_cannot(trained, tmp_path):
    from conftest import cli_in_process

    ck = trained[("maddpg", "noise", 0)]["checkpoint"]
    r = cli_in_process(["evaluate", "--checkpoint", ck, "--perturb", "mad", "--episodes", "16", "--runs", "1",
                        "--attack-steps", "3", "--perturb-scope", "informative", "--d-units", "std", "--d", "0.1",
                        "--json"], tmp_path)
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout)
    assert res["attack"] == {"steps": 3, "step_size": 0.25} and res["episodes"] == 16
    assert res["threat"] == {"perturb_scope": "informative", "d_units": "std", "attacked_agents": "all"}
    for args, msg in [(["--perturb", "critic", "--attack-steps", "0"], "--attack-steps"),
                      (["--perturb", "mad", "--attacked-agents", "0,x"], "--attacked-agents"),
                      (["--perturb", "mad", "--attacked-agents", "5"], "agents 0..2"),
                      (["--perturb", "best-response", "--br-restarts", "0"], "--br-restarts")]:
        r = cli_in_process(["evaluate", "--checkpoint", ck, "--episodes", "4", "--runs", "1", *args], tmp_path)
        assert r.returncode != 0 and msg in r.stderr and "Traceback" not in r.stderr, (args, r.stderr)


@pytest.mark.unit
def test_the_strongest_restart_is_chosen_on_episodes_no_test_plays():
    """Best-response restarts are ranked on selection episodes (seed + SELECT_SEED_OFFSET) and only the chosen one
    is tested: its index is the argmin of those selection means, and they are not the test episodes' means (three
    fresh random adversaries stand in for trained ones: same interface, seconds instead of minutes)."""
    from rma3c_ray.orchestration.evaluation import SELECT_SEED_OFFSET, evaluate, strongest_adversary

    ck = str(REPO / "docs" / "results" / "attacks" / "maddpg-cn-s0-3000.policy.pt")  # a committed clean MADDPG
    advs = ["random:1", "random:2", "random:3"]
    chosen, means = strongest_adversary(ck, advs, episodes=24, seed=5)
    again = [evaluate(ck, f"adversary:{a}", 24, seed=5 + SELECT_SEED_OFFSET).mean() for a in advs]
    test = [evaluate(ck, f"adversary:{a}", 24, seed=5).mean() for a in advs]
    np.testing.assert_allclose(means, again)
    assert chosen == int(np.argmin(again)) and not np.allclose(means, test)


@pytest.mark.unit
def test_unattacked_agents_add_no_nan_and_the_exported_adversary_keeps_the_threat_model():
    """An agent outside attacked_agents has no perturbable coordinate: its saturation penalty is 0 (was 0/0 = NaN,
    which poisoned its adversary). The exported policy's adversary (the MLflow model's ``perturbed``) moves only
    what the run's threat model lets it move."""
    from rma3c_ray.algorithms.core import JointNets
    from rma3c_ray.algorithms.core.losses import saturation_penalty
    from rma3c_ray.algorithms.maddpg.inference import JointPolicy

    cfg = _config(attacked_agents=[0])
    nets = JointNets([18] * 3, 5, (8,), adversary=True, budget_scale=cfg.budget_scale())
    pen = saturation_penalty(torch.ones(3, 4, 18), nets.perturbable)
    assert torch.isfinite(pen).all() and pen.tolist() == [1.0, 0.0, 0.0]
    nets = JointNets([18] * 3, 5, (8,), adversary=True)
    blob = {"state_dict": {f"nets.{k}": v for k, v in nets.state_dict().items()},
            "meta": {"task": "cn", "obs_dims": [18] * 3, "agents": ["agent_0", "agent_1", "agent_2"],
                     "settings": {"hidden": [8], "d": 1.0, "perturb_scope": "informative"}}}
    obs = [np.random.default_rng(i).normal(size=(5, 18)).astype(np.float32) for i in range(3)]
    rho = JointPolicy(blob).perturbed(obs)
    assert all(np.array_equal(r[:, CN_COMM], o[:, CN_COMM]) and not np.allclose(r[:, :14], o[:, :14])
               for r, o in zip(rho, obs))
