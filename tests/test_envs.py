"""Environments: API compliance, paper rewards against independent computations, perturbation semantics."""

from __future__ import annotations

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test
from scipy.stats import truncnorm

from rma3c_ray.envs import (
    TASKS,
    AdversaryPerturbation,
    NoisePerturbation,
    is_admissible,
    make_env,
    parse_perturb,
    project_linf,
)
from rma3c_ray.envs.rollout import idle_action, idle_returns, random_action
from rma3c_ray.errors import UserError

pytestmark = pytest.mark.unit

ALL_TASKS = list(TASKS)


def _shift_adversary(agent, obs):
    # proposes a shift larger than the budget, so projection must clip it
    return np.full_like(obs, 3.0)


PERTURBATIONS = {
    "none": {},
    "noise": {"perturb": "noise"},
    "adversary": {"perturb": "adversary", "adversary": _shift_adversary, "d": 0.5},
}


@pytest.mark.parametrize("task", ALL_TASKS)
@pytest.mark.parametrize("mode", list(PERTURBATIONS))
def test_parallel_api(task, mode):
    parallel_api_test(make_env(task, **PERTURBATIONS[mode]), num_cycles=60)


@pytest.mark.parametrize("task", ALL_TASKS)
@pytest.mark.parametrize("mode", list(PERTURBATIONS))
def test_rllib_env_check(task, mode):
    from ray.rllib.utils.pre_checks.env import check_multiagent_environments

    from rma3c_ray.envs.rllib_env import RLlibMPEEnv

    env = RLlibMPEEnv({"task": task, **PERTURBATIONS[mode]})
    check_multiagent_environments(env)
    obs, _ = env.reset(seed=1)
    for a, o in obs.items():
        assert env.observation_spaces[a].contains(o)
    steps = 0
    while True:
        _, _, terms, truncs, _ = env.step({a: env.action_spaces[a].sample() for a in env.agents})
        steps += 1
        if truncs["__all__"] or terms["__all__"]:
            break
    assert steps == 25


def _rollout(env, seed, n_steps=25, action_seed=123):
    rng = np.random.default_rng(action_seed)
    obs, infos = env.reset(seed=seed)
    traj = [(obs, None, infos)]
    for _ in range(n_steps):
        acts = {a: random_action(env.action_space(a), rng) for a in env.agents}
        obs, rew, _, _, infos = env.step(acts)
        traj.append((obs, rew, infos))
    return traj


# ---------------------------------------------------------------- rewards ---------------------------------
def _dist(p, q):
    return float(np.sqrt(np.sum(np.square(np.asarray(p) - np.asarray(q)))))


def _original_rewards(task, world):
    """Original MPE rewards, written out per agent with plain loops as in openai/multiagent-particle-envs,
    then shared (summed and given to everyone) for the collaborative scenarios."""
    agents = world.agents
    if task.startswith("cn"):
        per = []
        for ag in agents:
            r = 0.0
            for lm in world.landmarks:
                r -= min(_dist(a.state.p_pos, lm.state.p_pos) for a in agents)
            for a in agents:  # counts ag itself: distance 0 < 2 * size
                if _dist(a.state.p_pos, ag.state.p_pos) < a.size + ag.size:
                    r -= 1
            per.append(r)
        return [sum(per)] * len(agents)
    if task == "et":
        per = [-float(np.sum(np.square(a.goal_a.state.p_pos - a.goal_b.state.p_pos))) for a in agents]
        return [sum(per)] * len(agents)
    good = [a for a in agents if not a.adversary]
    advs = [a for a in agents if a.adversary]
    if task == "ka":
        return [min(_dist(g.state.p_pos, g.goal_a.state.p_pos) for g in good)
                - _dist(a.state.p_pos, a.goal_a.state.p_pos) if a.adversary
                else -_dist(a.state.p_pos, a.goal_a.state.p_pos) for a in agents]
    if task == "pd":
        good_r = (-min(_dist(g.state.p_pos, g.goal_a.state.p_pos) for g in good)
                  + sum(_dist(a.state.p_pos, a.goal_a.state.p_pos) for a in advs))
        return [-_dist(a.state.p_pos, a.goal_a.state.p_pos) ** 2 if a.adversary else good_r for a in agents]
    raise AssertionError(task)


@pytest.mark.parametrize("task", ALL_TASKS)
def test_paper_rewards_match_original_formulas(task):
    env = make_env(task)
    rng = np.random.default_rng(0)
    for ep in range(3):
        env.reset(seed=ep)
        while env.agents:
            _, rew, _, _, _ = env.step({a: random_action(env.action_space(a), rng) for a in env.agents})
            expected = _original_rewards(task, env.unwrapped.world)
            got = [rew[a] for a in env.possible_agents]
            np.testing.assert_allclose(got, expected, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("task", ALL_TASKS)
def test_a_team_that_stands_still_stays_put_and_earns_its_start_reward_each_step(task):
    """idle_action: no force on a team that starts at rest and apart (agents that start overlapping are pushed
    apart by the contact force, so those starts are left out), so every agent stays where reset put it and each
    of the 25 steps pays the start state's paper reward: return = 25 x (sum over agents at the start)."""
    env = make_env(task)
    checked = 0
    for seed in range(40):
        env.reset(seed=seed)
        world = env.unwrapped.world
        ags = world.agents
        if min((_dist(a.state.p_pos, b.state.p_pos) - a.size - b.size for i, a in enumerate(ags)
                for b in ags[i + 1:]), default=1.0) < 0.05:
            continue
        start = [a.state.p_pos.copy() for a in ags]
        r0 = sum(_original_rewards(task, world))
        total = 0.0
        while env.agents:
            _, rew, _, _, _ = env.step({a: idle_action(env.action_space(a)) for a in env.agents})
            total += sum(rew.values())
        assert all(np.allclose(a.state.p_pos, p, rtol=0, atol=1e-12) for a, p in zip(ags, start))
        assert total == pytest.approx(25 * r0, abs=1e-6)
        assert idle_returns(task, episodes=1, seed=seed)[0] == pytest.approx(total, abs=1e-9)
        checked += 1
        if checked == 2:
            break
    assert checked == 2, "fewer than 2 of 40 starts with the agents apart"


def test_cn_paper_reward_from_mpe2_terms_and_collisions():
    """Shared original CN reward = N*g - N - 2*C, rebuilt from mpe2's own scenario terms."""
    env = make_env("cn")
    rng = np.random.default_rng(1)
    scenario, world = env.unwrapped.scenario, env.unwrapped.world
    saw_collision = False
    for ep in range(20):
        env.reset(seed=100 + ep)
        while env.agents:
            _, rew, _, _, _ = env.step({a: random_action(env.action_space(a), rng) for a in env.agents})
            n = len(world.agents)
            g = scenario.global_reward(world)
            pairs = sum(scenario.is_collision(world.agents[i], world.agents[j])
                        for i in range(n) for j in range(i + 1, n))
            saw_collision |= pairs > 0
            for a in env.possible_agents:
                assert rew[a] == pytest.approx(n * g - n - 2 * pairs, abs=1e-9)
    assert saw_collision, "no collision in 20 random episodes: the collision term went untested"


def test_mpe2_reward_mode_keeps_mpe2_rewards():
    import mpe2.simple_spread_v3 as ss

    ours = make_env("cn", reward_mode="mpe2")
    ref = ss.parallel_env(N=3, max_cycles=25, continuous_actions=True)
    ours_traj = _rollout(ours, seed=7)
    rng = np.random.default_rng(123)
    ref.reset(seed=7)
    for obs, rew, _ in ours_traj[1:]:
        acts = {a: random_action(ref.action_space(a), rng) for a in ref.agents}
        ref_obs, ref_rew, _, _, _ = ref.step(acts)
        for a in ref_rew:
            assert rew[a] == pytest.approx(ref_rew[a], abs=1e-9)
            np.testing.assert_allclose(obs[a], ref_obs[a], rtol=1e-6)


@pytest.mark.parametrize("task", ALL_TASKS)
def test_discrete_action_mode(task):
    env = make_env(task, action_mode="discrete")
    parallel_api_test(env, num_cycles=30)
    assert all(hasattr(env.action_space(a), "n") for a in env.possible_agents)


# ---------------------------------------------------------------- seeding ---------------------------------
@pytest.mark.parametrize("mode", ["none", "noise"])
def test_seeded_episodes_reproduce(mode):
    t1 = _rollout(make_env("cn", **PERTURBATIONS[mode]), seed=5)
    t2 = _rollout(make_env("cn", **PERTURBATIONS[mode]), seed=5)
    t3 = _rollout(make_env("cn", **PERTURBATIONS[mode]), seed=6)
    for (o1, r1, _), (o2, r2, _) in zip(t1, t2):
        for a in o1:
            np.testing.assert_array_equal(o1[a], o2[a])
        assert r1 == r2
    assert not np.array_equal(t1[0][0]["agent_0"], t3[0][0]["agent_0"])


# ---------------------------------------------------------------- perturbation ----------------------------
def test_project_linf_by_hand():
    o = np.array([0.0, 1.0, -2.0], dtype=np.float32)
    rho = np.array([0.3, 3.0, -2.9])
    out = project_linf(o, rho, 0.5)
    np.testing.assert_allclose(out, [0.3, 1.5, -2.5], rtol=1e-6)
    assert out.dtype == np.float32
    assert is_admissible(o, out, 0.5)
    assert not is_admissible(o, rho, 0.5)
    assert is_admissible(o, o, 0.0)  # the true state is always admissible
    np.testing.assert_array_equal(project_linf(o, rho, 0.0), o)  # d = 0: no perturbation possible
    inside = np.array([0.1, 0.9, -2.2])
    np.testing.assert_allclose(project_linf(o, inside, 0.5), inside, rtol=1e-6)  # admissible points stay


def test_true_obs_in_info_and_perturbed_obs_in_ball():
    d = 0.5
    clean = _rollout(make_env("cn"), seed=3)
    noisy = _rollout(make_env("cn", perturb="noise", d=d), seed=3)
    adv = _rollout(make_env("cn", **PERTURBATIONS["adversary"]), seed=3)
    for (o_c, _, _), (o_n, _, i_n), (o_a, _, i_a) in zip(clean, noisy, adv):
        for a in o_c:
            # true observations are those of the unperturbed env (same seed, same actions)
            np.testing.assert_array_equal(i_n[a]["true_obs"], o_c[a])
            np.testing.assert_array_equal(i_a[a]["true_obs"], o_c[a])
            assert is_admissible(o_c[a], o_n[a], d) and not np.array_equal(o_n[a], o_c[a])
            # the adversary proposed +3 everywhere: projection puts it on the ball's corner
            np.testing.assert_allclose(o_a[a], o_c[a] + 0.5, rtol=1e-6)
            assert i_a[a]["perturbed"]


def test_noise_is_the_truncated_normal():
    p = NoisePerturbation(d=1.0, std=0.5, low=-1.0, high=1.0)
    p.reset(0)
    x = p.sample(200_000)
    ref = truncnorm(-2.0, 2.0, loc=0.0, scale=0.5)
    assert x.min() >= -1.0 and x.max() <= 1.0
    assert x.mean() == pytest.approx(0.0, abs=0.01)
    assert x.std() == pytest.approx(ref.std(), rel=0.01)
    # scaling by d
    p2 = NoisePerturbation(d=0.2)
    p2.reset(0)
    obs = {"a": np.zeros(10000, np.float32)}
    out = p2(obs, ["a"])["a"]
    assert np.abs(out).max() <= 0.2 + 1e-6
    assert out.std() == pytest.approx(0.2 * ref.std(), rel=0.05)


def test_noise_stream_is_the_inverse_cdf_of_one_uniform_draw():
    # the numpy sampler's seeded stream: rng.uniform(Phi(l/std), Phi(u/std)) mapped by std * Phi^-1, clipped
    from scipy.special import ndtr, ndtri

    from rma3c_ray.perturbation import TruncatedNormal

    p = NoisePerturbation(d=1.0, std=0.4, low=-0.9, high=1.5)
    p.reset(7)
    rng = np.random.default_rng([7, 0x5EED])
    expect = np.clip(0.4 * ndtri(rng.uniform(ndtr(-0.9 / 0.4), ndtr(1.5 / 0.4), 1000)), -0.9, 1.5)
    np.testing.assert_array_equal(p.sample(1000), expect)
    assert p.noise == TruncatedNormal(0.4, -0.9, 1.5) and not p.noise.inside_unit_ball


def test_an_adversary_with_deltas_perturbs_all_agents_in_one_call():
    class Batched:
        calls = 0

        def __call__(self, agent, o):
            raise AssertionError("the per-agent form is not used when deltas exists")

        def deltas(self, obs, agents):
            Batched.calls += 1
            return {a: np.full_like(obs[a], 0.1 * i) for i, a in enumerate(agents)}

    env = make_env("cn", perturb=AdversaryPerturbation(Batched(), d=1.0))
    obs, infos = env.reset(seed=0)
    assert Batched.calls == 1
    for i, a in enumerate(env.possible_agents):
        np.testing.assert_allclose(obs[a] - infos[a]["true_obs"], 0.1 * i, atol=1e-6)


def test_only_selected_agents_are_perturbed():
    env = make_env("cn", perturb="noise", perturbed_agents=["agent_1"])
    obs, infos = env.reset(seed=0)
    assert np.array_equal(obs["agent_0"], infos["agent_0"]["true_obs"])
    assert not np.array_equal(obs["agent_1"], infos["agent_1"]["true_obs"])
    assert infos["agent_1"]["perturbed"] and not infos["agent_0"]["perturbed"]


def test_adversary_mapping_per_agent():
    table = {f"agent_{i}": (lambda o, k=i: np.full_like(o, 0.1 * k)) for i in range(3)}
    env = make_env("cn", perturb=AdversaryPerturbation(table, d=1.0))
    obs, infos = env.reset(seed=0)
    for i in range(3):
        a = f"agent_{i}"
        np.testing.assert_allclose(obs[a] - infos[a]["true_obs"], 0.1 * i, atol=1e-6)


# ---------------------------------------------------------------- bad input -------------------------------
@pytest.mark.parametrize("kwargs, match", [
    ({"name": "nope"}, "unknown task"),
    ({"name": "cn", "perturb": "noise", "d": -1.0}, "budget d"),
    ({"name": "cn", "perturb": "noise", "d": float("nan")}, "budget d"),
    ({"name": "cn", "perturb": "noise", "d": True}, "budget d"),
    ({"name": "cn", "perturb": "noise", "noise_std": 0.0}, "std"),
    ({"name": "cn", "perturb": "noise", "noise_low": 1.0, "noise_high": -1.0}, "low < high"),
    ({"name": "cn", "perturb": "gauss"}, "unknown perturbation"),
    ({"name": "cn", "perturb": "adversary"}, "needs an adversary"),
    ({"name": "cn", "reward_mode": "shaped"}, "reward mode"),
    ({"name": "cn", "action_mode": "cont"}, "action mode"),
    ({"name": "cn", "max_cycles": 0}, "max_cycles"),
    ({"name": "et", "n_agents": 4}, "fixed number of agents"),
    ({"name": "cn", "n_agents": 1}, "n_agents"),
    ({"name": "cn", "perturbed_agents": ["agent_9"]}, "unknown agent"),
    ({"name": "cn", "bogus_option": 1}, "bad option"),
])
def test_bad_env_options_raise_user_errors(kwargs, match):
    with pytest.raises(UserError, match=match):
        make_env(**kwargs)


def test_bad_seed():
    with pytest.raises(UserError, match="seed"):
        make_env("cn").reset(seed="abc")


def test_cn_agent_count_option():
    assert len(make_env("cn", n_agents=5).possible_agents) == 5
    assert make_env("cn6").observation_space("agent_0").shape == (36,)


@pytest.mark.parametrize("text, ok", [
    ("none", True), ("noise", True), ("adversary:runs/x/ckpt", True), ("adversary", False),
    ("noise:3", False), ("", False), ("chi", False),
])
def test_parse_perturb(text, ok):
    if ok:
        assert str(parse_perturb(text)) == text
    else:
        with pytest.raises(UserError):
            parse_perturb(text)


def test_paper_mode_uses_the_original_integration_order():
    """Original MPE: v <- v(1-damping) + F/m dt, then p <- p + v dt. mpe2 moves p with the OLD v first."""
    act = np.array([0.0, 0.0, 1.0, 0.0, 0.0], np.float32)  # full force along +x: u = 5 * (a[2] - a[1])
    for physics, moved in (("original", True), ("mpe2", False)):
        env = make_env("ka", physics=physics)  # 2 agents far apart: no contact forces at reset (checked)
        env.reset(seed=3)
        world = env.unwrapped.world
        a = world.agents[1]
        p0, v0 = a.state.p_pos.copy(), a.state.p_vel.copy()
        assert np.all(v0 == 0)
        if np.linalg.norm(world.agents[0].state.p_pos - p0) < 0.5:
            pytest.skip("agents start in contact for this seed")
        env.step({n: (act if n == a.name else np.zeros(5, np.float32)) for n in env.possible_agents})
        v1 = (1 - world.damping) * v0 + np.array([5.0, 0.0]) / a.mass * world.dt
        expected = p0 + (v1 if moved else v0) * world.dt
        np.testing.assert_allclose(a.state.p_pos, expected, atol=1e-12)
        np.testing.assert_allclose(a.state.p_vel, v1, atol=1e-12)
    assert make_env("cn").unwrapped.physics == "original"
    assert make_env("cn", reward_mode="mpe2").unwrapped.physics == "mpe2"
    with pytest.raises(UserError, match="physics"):
        make_env("cn", physics="newton")
