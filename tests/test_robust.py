"""Issue #14: the robust variants of RMA3C (pure losses against hand-worked values, the rule they switch on, their
settings) and the authors' protocol (random chi*, noise-then-adversary, the ``authors`` preset). Pure torch and
config tests, plus one short training with every variant on (a real local Ray cluster)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from rma3c_ray.algorithms.common.perturbers import (RANDOM_CHI_HIDDEN, build_perturber, chi_star_state,
                                                    random_adversary_state)
from rma3c_ray.algorithms.core import JointNets, StackedMLP
from rma3c_ray.algorithms.core.losses import (actor_loss, anchored_actor_loss, linf_pgd_step, saturation_penalty,
                                              smoothness_penalty)
from rma3c_ray.algorithms.core.update import make_optimizers
from rma3c_ray.algorithms.rma3c.robust import RobustRMA3CUpdate
from rma3c_ray.algorithms.rma3c.settings import RMA3CSettings
from rma3c_ray.algorithms.rma3c.update_rule import RMA3CUpdate
from rma3c_ray.errors import UserError
from rma3c_ray.perturbation import parse_perturb, ramped_budget
from rma3c_ray.perturbation.torch_perturber import ChiStarPerturber, NoisePerturber, NoiseThenPerturber
from rma3c_ray.runs.settings import build_config, config_params

from conftest import tiny_config


# ---- pure losses, by hand ----------------------------------------------------------------------------------
@pytest.mark.unit
def test_anchored_actor_loss_by_hand():
    # one agent: Q on rho 2, on o 4; logits^2 means 1 (rho) and 2 (o); k = 0.25, reg = 0.1
    # 0.75 * (-2 + 0.1 * 1) + 0.25 * (-4 + 0.1 * 2) = -1.425 - 0.95 = -2.375
    q_r, q_c = torch.tensor([[[2.0]]]), torch.tensor([[[4.0]]])
    l_r, l_c = torch.tensor([[[1.0, -1.0]]]), torch.tensor([[[2.0, 0.0]]])
    out = anchored_actor_loss(q_r, q_c, l_r, l_c, k=0.25, reg=0.1)
    assert out.shape == (1,) and out.item() == pytest.approx(-2.375)
    # k = 0 is the paper's actor loss on rho, k = 1 the loss on o
    assert anchored_actor_loss(q_r, q_c, l_r, l_c, 0.0, 0.1).item() == pytest.approx(actor_loss(q_r, l_r, 0.1).item())
    assert anchored_actor_loss(q_r, q_c, l_r, l_c, 1.0, 0.1).item() == pytest.approx(-4 + 0.2)


@pytest.mark.unit
def test_smoothness_penalty_by_hand():
    # sample 0: softmax(0, 0) = (.5, .5) vs softmax(ln 3, 0) = (.75, .25): (.25^2 + .25^2) = 0.125; sample 1: equal
    clean = torch.tensor([[[0.0, 0.0], [1.0, 2.0]]])
    pert = torch.tensor([[[math.log(3.0), 0.0], [1.0, 2.0]]])
    assert smoothness_penalty(clean, pert).item() == pytest.approx(0.0625)
    assert smoothness_penalty(clean, clean).item() == 0.0


@pytest.mark.unit
def test_saturation_penalty_by_hand():
    # one agent, 2 real coordinates of 3 (the third is padding), batch of 2: (1 + 4 + 9 + 0) / (2 * 2) = 3.5
    chi = torch.tensor([[[1.0, 2.0, 5.0], [3.0, 0.0, 7.0]]])
    mask = torch.tensor([[[1.0, 1.0, 0.0]]])
    assert saturation_penalty(chi, mask).item() == pytest.approx(3.5)


@pytest.mark.unit
def test_linf_pgd_step_by_hand():
    # d = 1, step 0.75: 0.5 + 0.75 -> 1 (clamped), -0.5 - 0.75 -> -1 (clamped), 0.1 + 0.75 = 0.85, a zero
    # gradient stays at 0.2, the padded coordinate stays 0 whatever its gradient
    delta = torch.tensor([[[0.5, -0.5, 0.1, 0.2, 0.0]]])
    grad = torch.tensor([[[3.0, -0.1, 2.0, 0.0, 5.0]]])
    mask = torch.tensor([[[1.0, 1.0, 1.0, 1.0, 0.0]]])
    out = linf_pgd_step(delta, grad, 0.75, 1.0, mask)
    assert torch.allclose(out, torch.tensor([[[1.0, -1.0, 0.85, 0.2, 0.0]]]))


@pytest.mark.unit
def test_worst_smoothness_obs_stays_in_the_ball_and_moves_the_policy_more_than_the_adversary():
    from rma3c_ray.algorithms.rma3c.robust import worst_smoothness_obs

    torch.manual_seed(0)
    nets = JointNets([6, 4], 5, hidden=(16, 16), adversary=True)  # agent 1 has 2 padded coordinates
    obs = torch.randn(2, 64, 6) * nets.obs_mask
    d = 0.5
    rho = nets.perturb(obs, d)
    before = [p.detach().clone() for p in nets.actors.parameters()]
    worst = worst_smoothness_obs(nets, obs, rho, d, steps=3)
    delta = worst - obs
    assert not worst.requires_grad and delta.abs().max() <= d + 1e-6
    assert torch.count_nonzero(delta * (1 - nets.obs_mask)) == 0  # padding untouched
    assert all(p.grad is None for p in nets.actors.parameters())  # no parameter gradient left behind
    assert all(torch.equal(a, b) for a, b in zip(before, nets.actors.parameters()))
    with torch.no_grad():
        logits_o = nets.actors(obs)
        moved = smoothness_penalty(logits_o, nets.actors(worst))
        by_adversary = smoothness_penalty(logits_o, nets.actors(rho))
    assert (moved > by_adversary).all(), (moved, by_adversary)


@pytest.mark.unit
def test_worst_critic_obs_stays_in_the_box_and_lowers_the_critic_below_the_adversarys_move():
    from rma3c_ray.algorithms.core.update import OwnActionCritic, prepare_batch
    from rma3c_ray.algorithms.rma3c.robust import worst_critic_obs

    torch.manual_seed(0)
    nets = JointNets([6, 4], 5, hidden=(16, 16), adversary=True)  # agent 1 has 2 padded coordinates
    B = 64
    obs = torch.randn(B, 2, 6) * nets.obs_mask.squeeze(1)
    batch = {"obs": obs, "next_obs": torch.randn(B, 2, 6), "actions": torch.softmax(torch.randn(B, 2, 5), -1),
             "rewards": torch.randn(B, 2), "dones": torch.zeros(B)}
    p = prepare_batch(nets, batch)
    own = OwnActionCritic(nets, p)
    d = 0.5
    rho = nets.perturb(p.obs, d)
    before = [x.detach().clone() for x in nets.parameters()]
    worst = worst_critic_obs(nets, own, p.obs, rho, d, steps=3)
    delta = worst - p.obs
    assert not worst.requires_grad and delta.abs().max() <= d + 1e-6
    assert torch.count_nonzero(delta * (1 - nets.obs_mask)) == 0  # padding untouched
    assert all(x.grad is None for x in nets.parameters())  # no parameter gradient left behind
    assert all(torch.equal(a, b) for a, b in zip(before, nets.parameters()))

    def q(x):  # per agent, the mean over the batch of Q_i(o, softmax pi_i(x_i), a_-i)
        with torch.no_grad():
            return own(torch.softmax(nets.actors(x), -1)).mean(dim=(1, 2))

    assert (q(worst) < q(rho)).all() and (q(worst) < q(p.obs)).all(), (q(worst), q(rho), q(p.obs))


@pytest.mark.unit
def test_critic_pgd_trains_the_actor_on_the_paper_loss_at_the_critics_worst_point():
    """The composed step by hand: with critic_pgd_steps K the actor's GDA step is the paper's actor step taken at
    worst_critic_obs(rho), not at the adversary's rho (the mutation "PGD computed but not used" fails here)."""
    from rma3c_ray.algorithms.core.update import OwnActionCritic, prepare_batch
    from rma3c_ray.algorithms.rma3c.robust import worst_critic_obs

    def one_actor_step(rule, use_pgd):
        nets, opts, batch = _nets_and_batch()
        p = prepare_batch(nets, batch)
        own = OwnActionCritic(nets, p)
        rho = nets.perturb(p.obs, rule.cfg.d).detach()
        if use_pgd:
            rho = worst_critic_obs(nets, own, p.obs, rho, rule.cfg.d, 2)
        step = RMA3CUpdate.actor_gda if use_pgd else type(rule).actor_gda
        step(rule, nets, opts["actor"], p, own, rho, torch.Generator().manual_seed(5))
        return torch.cat([x.detach().flatten() for x in nets.actors.parameters()])

    by_rule = one_actor_step(RobustRMA3CUpdate(critic_pgd_steps=2), use_pgd=False)
    by_hand = one_actor_step(RMA3CUpdate(), use_pgd=True)
    at_adversary = one_actor_step(RMA3CUpdate(), use_pgd=False)
    assert torch.equal(by_rule, by_hand) and not torch.equal(by_rule, at_adversary)


@pytest.mark.unit
def test_ramped_budget_by_hand():
    assert ramped_budget(1.0, 250, 1000) == pytest.approx(0.25)
    assert ramped_budget(2.0, 0, 1000) == 0.0
    assert ramped_budget(1.0, 5000, 1000) == 1.0
    assert ramped_budget(0.5, 0, 0) == 0.5  # no ramp


# ---- the rule the variants switch on -----------------------------------------------------------------------
def _nets_and_batch():
    """Two agents' seeded networks, their optimizers and a seeded batch of 32 (the rule tests' common start)."""
    torch.manual_seed(0)
    nets = JointNets([6, 6], 5, hidden=(16, 16), adversary=True)
    opts = make_optimizers(nets)
    g = torch.Generator().manual_seed(1)
    B = 32
    batch = {"obs": torch.randn(B, 2, 6, generator=g), "next_obs": torch.randn(B, 2, 6, generator=g),
             "actions": torch.softmax(torch.randn(B, 2, 5, generator=g), -1), "rewards": torch.randn(B, 2, generator=g),
             "dones": torch.zeros(B)}
    return nets, opts, batch


def _round(rule_cls, **kw):
    nets, opts, batch = _nets_and_batch()
    m = rule_cls(gda_steps=3, **kw).round(nets, opts, batch, generator=torch.Generator().manual_seed(5))
    return torch.cat([p.detach().flatten() for p in nets.parameters()]), m


@pytest.mark.unit
def test_robust_rule_with_zero_weights_is_the_papers_rule_bit_for_bit():
    base, m0 = _round(RMA3CUpdate)
    same, m1 = _round(RobustRMA3CUpdate)
    assert torch.equal(base, same) and m0 == m1


@pytest.mark.unit
@pytest.mark.parametrize("kw,metric", [({"clean_anchor": 0.5}, "actor_clean_q_mean"),
                                       ({"smooth_weight": 2.0}, "actor_smoothness"),
                                       ({"smooth_weight": 2.0, "smooth_pgd_steps": 2}, "actor_smoothness"),
                                       ({"saturation_weight": 0.1}, "adversary_preact_sq"),
                                       ({"critic_pgd_steps": 2}, "actor_q_mean")])
def test_each_robust_term_changes_the_update_and_reports_itself(kw, metric):
    base, _ = _round(RMA3CUpdate)
    moved, m = _round(RobustRMA3CUpdate, **kw)
    assert metric in m and math.isfinite(m[metric])
    assert not torch.equal(base, moved)


@pytest.mark.unit
def test_pgd_moves_the_smoothness_term_off_the_adversarys_point():
    smooth, m_adv = _round(RobustRMA3CUpdate, smooth_weight=2.0)
    pgd, m = _round(RobustRMA3CUpdate, smooth_weight=2.0, smooth_pgd_steps=2)
    assert not torch.equal(smooth, pgd)
    assert m["actor_smoothness"] > m_adv["actor_smoothness"]  # the worst case of the ball is farther


@pytest.mark.unit
def test_clean_anchor_one_trains_the_actor_on_true_observations_only():
    """k = 1: the actor's gradient is MADDPG's on o; the adversary does not reach the actor's loss at all."""
    torch.manual_seed(0)
    nets = JointNets([4], 3, hidden=(8,), adversary=True)
    p_obs = torch.randn(1, 16, 4)
    from rma3c_ray.algorithms.core.update import OwnActionCritic, PreparedBatch
    from rma3c_ray.algorithms.rma3c.robust import robust_actor_step
    p = PreparedBatch(p_obs, p_obs[0], torch.softmax(torch.randn(16, 1, 3), -1), torch.zeros(1, 16, 1), p_obs,
                      p_obs[0], torch.zeros(1, 16, 1), p_obs)
    own = OwnActionCritic(nets, p)
    opt = torch.optim.SGD(nets.actors.parameters(), lr=0.0)  # lr 0: read the gradients, keep the weights
    rho_a, rho_b = p_obs + 0.5, p_obs - 0.5
    grads = []
    for rho in (rho_a, rho_b):
        robust_actor_step(nets, opt, p, RMA3CSettings(clean_anchor=1.0, grad_clip=None), rho, own,
                          torch.Generator().manual_seed(3))
        grads.append(torch.cat([q.grad.flatten() for q in nets.actors.parameters()]))
    # the same Gumbel draws reach o in both calls (rho's draw comes first and only feeds a zero-weight term)
    assert torch.allclose(grads[0], grads[1])


@pytest.mark.unit
def test_the_learner_runs_one_rule_whose_hooks_alone_decide_each_term():
    """One dispatch: RMA3C's learner always runs the robust rule (with zero weights it is the paper's, bit for
    bit: above); only a term that is on needs alternating GDA."""
    from rma3c_ray.algorithms.rma3c.learner import RMA3CTorchLearner

    assert RMA3CTorchLearner.UPDATE_RULE is RobustRMA3CUpdate
    nets = JointNets([6, 6], 5, hidden=(8,), adversary=True)
    RobustRMA3CUpdate(simultaneous_gda=True).check(nets, None)  # the paper's simultaneous GDA: allowed
    with pytest.raises(ValueError, match="alternating GDA"):
        RobustRMA3CUpdate(simultaneous_gda=True, saturation_weight=0.1).check(nets, None)


# ---- settings ----------------------------------------------------------------------------------------------
@pytest.mark.unit
@pytest.mark.parametrize("settings,msg", [
    ({"clean_anchor": 1.5}, "clean_anchor must be a number in [0, 1]"),
    ({"smooth_weight": -1}, "smooth_weight must be a finite number >= 0"),
    ({"saturation_weight": float("inf")}, "saturation_weight must be a finite number >= 0"),
    ({"adversary_env_fraction": 0.3}, "must be a whole number of env copies, e.g. 0.25, 0.5, 0.75, 1"),
    ({"adversary_env_fraction": 0}, "adversary_env_fraction must be a number in (0, 1]"),
    ({"d_ramp_episodes": 1.5}, "d_ramp_episodes must be an integer >= 0"),
    ({"smooth_weight": 1.0, "smooth_pgd_steps": -1}, "smooth_pgd_steps must be an integer >= 0"),
    ({"smooth_pgd_steps": 3}, "smooth_pgd_steps needs smooth_weight > 0"),
    ({"clean_anchor": 0.5, "simultaneous_gda": True}, "need alternating GDA"),
    ({"critic_pgd_steps": 2, "simultaneous_gda": True}, "need alternating GDA"),
    ({"critic_pgd_steps": -1}, "critic_pgd_steps must be an integer >= 0"),
    ({"init": "xavier"}, "init must be one of torch, glorot"),
    ({"preset": "theirs"}, "unknown preset 'theirs'; choose one of: none, authors"),
    ({"noise_in_rollouts": "no"}, "noise_in_rollouts must be true or false"),
])
def test_bad_variant_settings_are_one_line_errors(settings, msg):
    with pytest.raises(UserError) as e:
        build_config("rma3c", "cn", 0, "none", settings)
    assert msg in str(e.value) and "\n" not in str(e.value)


@pytest.mark.unit
def test_variant_settings_default_to_the_paper_and_are_logged_as_params():
    cfg = build_config("rma3c", "cn", 0, "none", {})
    assert (cfg.clean_anchor, cfg.smooth_weight, cfg.smooth_pgd_steps, cfg.saturation_weight,
            cfg.adversary_env_fraction, cfg.d_ramp_episodes, cfg.preset, cfg.init) == \
        (0.0, 0.0, 0, 0.0, 1.0, 0, "none", "torch")
    params = config_params(build_config("rma3c", "cn", 0, "none", {"clean_anchor": 0.5, "d_ramp_episodes": 100}))
    assert params["clean_anchor"] == "0.5" and params["d_ramp_episodes"] == "100" and params["preset"] == "none"


@pytest.mark.unit
def test_authors_preset_sets_their_settings_and_a_given_setting_wins():
    cfg = build_config("rma3c", "cn", 0, "none", {"preset": "authors"})
    assert (cfg.adversary_lr, cfg.grad_clip_per, cfg.init, cfg.noise_std, cfg.noise_in_rollouts) == \
        (0.01, "tensor", "glorot", 1.0, False)
    assert config_params(cfg)["preset"] == "authors"
    cfg = build_config("rma3c", "cn", 0, "none", {"adversary_lr": 0.002, "preset": "authors"})
    assert cfg.adversary_lr == 0.002 and cfg.init == "glorot"
    maddpg = build_config("maddpg", "cn", 0, "noise", {"preset": "authors"})  # only the settings MADDPG has
    assert maddpg.init == "glorot" and not hasattr(maddpg, "adversary_lr")


@pytest.mark.unit
def test_glorot_init_is_tf_glorot_uniform_with_zero_biases():
    net = StackedMLP(2, 10, 4, (64,), in_dims=[10, 6], generator=torch.Generator().manual_seed(0), init="glorot")
    assert all(torch.count_nonzero(b) == 0 for b in net.biases)
    w0 = net.weights[0]
    for i, fan_in in enumerate((10, 6)):
        bound = math.sqrt(6.0 / (fan_in + 64))
        real = w0[i, :fan_in]
        assert real.abs().max() <= bound and real.abs().max() > 0.8 * bound  # uniform on the full range
        assert torch.count_nonzero(w0[i, fan_in:]) == 0  # padded rows stay zero


@pytest.mark.unit
def test_noise_in_rollouts_false_leaves_the_env_runner_clean_and_the_learner_noisy():
    cfg = tiny_config("maddpg", perturb="noise", noise_in_rollouts=False)
    nets = JointNets([18, 18, 18], 5, hidden=(16, 16))
    assert build_perturber(cfg, nets, rollouts=True) is None
    assert isinstance(build_perturber(cfg, nets), NoisePerturber)


@pytest.mark.unit
def test_adversary_env_fraction_perturbs_only_the_first_env_copies():
    from rma3c_ray.algorithms.maddpg.module import JointModule, module_spec_kwargs
    from ray.rllib.core.rl_module.rl_module import RLModuleSpec

    module = RLModuleSpec(**module_spec_kwargs([4, 4], 3, (8,), True)).build()
    obs = torch.randn(2, 4, 4)
    mask = (torch.arange(4) < 2).view(1, -1, 1)
    _, seen = module.act(obs, d=1.0, own_mask=mask, generator=torch.Generator().manual_seed(0))
    assert not torch.equal(seen[:, :2], obs[:, :2]) and torch.equal(seen[:, 2:], obs[:, 2:])
    assert isinstance(module, JointModule)


# ---- the authors' protocol: random chi*, noise then adversary -----------------------------------------------
@pytest.mark.unit
def test_random_chi_star_is_seeded_glorot_and_leaves_the_global_rng_alone():
    assert parse_perturb("adversary:random").random_seed == 0
    assert parse_perturb("adversary:random:7").random_seed == 7
    assert parse_perturb("adversary:/a/random").random_seed is None
    with pytest.raises(UserError, match="integer seed"):
        parse_perturb("adversary:random:x")
    torch.manual_seed(123)
    before = torch.rand(1)
    torch.manual_seed(123)
    a = random_adversary_state([18, 18, 18], 7)
    assert torch.equal(torch.rand(1), before)  # no draw from the global stream
    b = random_adversary_state([18, 18, 18], 7)
    c = random_adversary_state([18, 18, 18], 8)
    assert all(torch.equal(a[k], b[k]) for k in a) and not torch.equal(a["weights.0"], c["weights.0"])
    assert a["weights.1"].shape == (3, *RANDOM_CHI_HIDDEN) and torch.count_nonzero(a["biases.0"]) == 0
    info = {"obs_dims": [18, 18, 18]}
    assert all(torch.equal(chi_star_state("random:7", info)[k], a[k]) for k in a)


@pytest.mark.unit
def test_noise_then_adversary_is_noise_first_then_chi_on_the_noised_observation():
    cfg = tiny_config("maddpg", perturb="noise+adversary:random:3", noise_std=1.0)
    nets = JointNets([18, 18, 18], 5, hidden=(16, 16))
    composed = build_perturber(cfg, nets)
    assert isinstance(composed, NoiseThenPerturber)
    obs = torch.randn(3, 8, 18)
    got = composed(nets, obs, generator=torch.Generator().manual_seed(4))
    noised = composed.noise(nets, obs, generator=torch.Generator().manual_seed(4))
    chi = composed.adversary
    assert isinstance(chi, ChiStarPerturber)
    want = noised + 1.0 * torch.tanh(chi.adversary(noised)) * chi.obs_mask
    assert torch.allclose(got, want)
    assert (got - obs).abs().max() <= 2.0 + 1e-6  # noise (<= d) plus the adversary (<= d)


# ---- one short training with every variant on (real local Ray) ------------------------------------------------
@pytest.mark.integration
@pytest.mark.usefixtures("ray_local")
def test_every_variant_on_trains_and_the_budget_ramps():
    cfg = tiny_config("rma3c", clean_anchor=0.5, smooth_weight=1.0, smooth_pgd_steps=2, saturation_weight=0.1,
                      critic_pgd_steps=2, adversary_env_fraction=0.5, d_ramp_episodes=32, preset="authors")
    algo = cfg.build_algo()
    try:
        ds, metrics = [], {}
        for _ in range(5):
            fam = algo.train()["family"]
            ds.append(fam["d"])
            metrics.update(fam)
        learner = algo.learner_group._learner
        assert type(learner.update_rule) is RobustRMA3CUpdate
        assert ds == [0.0, 0.25, 0.5, 0.75, 1.0]  # 8 episodes per iteration (200 steps, 25-step episodes)
        assert learner.update_cfg.d == 1.0 and algo.env_runner.d == 1.0
        assert algo.env_runner.own_mask.flatten().tolist() == [True, False]
        for k in ("actor_clean_q_mean", "actor_smoothness", "adversary_preact_sq"):
            assert np.isfinite(metrics[k])
    finally:
        algo.stop()


# ---- sweeps and reports of the protocol ---------------------------------------------------------------------
def _spec(**top):
    from rma3c_ray.orchestration.sweep.spec import parse_spec

    data = {"name": "x", "algorithms": ["rma3c"], "tasks": ["cn"], "seeds": 2, "episodes": 1100, **top}
    return parse_spec(data, "x.yaml")


@pytest.mark.unit
def test_sweep_chi_group_points_every_variant_at_the_paper_runs_adversary():
    spec = _spec(chi_group="paper", eval={"modes": ["none", "own", "noise+own", "chi*", "noise+chi*"]},
                 groups=[{"name": "paper", "algorithms": ["maddpg", "rma3c"]},
                         {"name": "v", "algo_settings": {"rma3c": {"clean_anchor": 0.5}}}])
    v = spec.trial("v.rma3c-cn-s1-none-d1")
    assert v.chi_key == "paper.rma3c-cn-s1-none-d1" and v.needs_chi
    assert spec.trial("paper.rma3c-cn-s1-none-d1").chi_key == "paper.rma3c-cn-s1-none-d1"  # its own: chi* = own
    maddpg = spec.trial("paper.maddpg-cn-s0-none-d1")
    assert "own" not in maddpg.eval_modes and "noise+chi*" in maddpg.eval_modes  # no adversary of its own
    assert any("own-adversary tests of maddpg" in what for what, _ in spec.skipped)


@pytest.mark.unit
def test_sweep_refuses_a_chi_group_without_rma3c_and_names_the_field():
    with pytest.raises(UserError) as e:
        _spec(algorithms=["maddpg"], chi_group="base", eval={"modes": ["chi*"]},
              groups=[{"name": "base"}, {"name": "other"}])
    assert "groups[1].chi_group" in str(e.value) or "groups[0].chi_group" in str(e.value)
    assert "add rma3c to group 'base'" in str(e.value) and "\n" not in str(e.value)


@pytest.mark.unit
def test_sweep_random_chi_train_mode_needs_no_rma3c_run():
    spec = _spec(algorithms=["maddpg"], train_modes=["chi*-random"], eval={"modes": ["none", "chi*-random"]})
    t = spec.trial("main.maddpg-cn-s1-chirandom-d1")
    assert t.depends_on is None and not t.needs_chi


@pytest.mark.unit
def test_robustness_table_and_frontier_plot_with_the_random_reference(tmp_path):
    from rma3c_ray.orchestration.report import cells, robustness
    from rma3c_ray.orchestration.report.data import TrialResult
    from rma3c_ray.orchestration.report.plots import robustness_frontier

    trials = []
    for group, algo, clean, br in (("paper", "maddpg", -490, -1270), ("paper", "rma3c", -686, -722),
                                   ("variant", "rma3c", -520, -900)):
        for seed in range(3):
            m = {"test/none/mean": clean - seed, "test/best_response/mean": br - 2 * seed,
                 "test/none/std_episodes": 5.0, "test/best_response/std_episodes": 5.0}
            if algo == "rma3c":
                m["test/own/mean"] = clean + 10
            trials.append(TrialResult(key=f"{group}{algo}{seed}", run_id="r", group=group, algo=algo, task="cn",
                                seed=seed, train_mode="none", d=1.0, metrics=m))
    grid = cells.Grid.build(trials)
    md = robustness.robustness_md(grid)
    assert "| group | task | d | method | clean | own adversary | best response |" in md
    assert md.count("\n| variant | CN | 1 | RMA3C |") == 1
    assert "-521.00 ± 1.00" in md  # the variant's clean mean over 3 seeds (-520, -521, -522), std 1
    csv_text = robustness.robustness_csv(grid)
    assert csv_text.splitlines()[0].startswith("group,task,d,method,none mean,none std_seeds,none n")
    files = robustness_frontier(grid, tmp_path, random={"cn": -684.0})
    assert [f.name for f in files] == ["frontier_cn.png"] and files[0].stat().st_size > 5000
    from matplotlib.image import imread

    plain = imread(files[0])
    (tmp_path / "still").mkdir()
    marked = imread(robustness_frontier(grid, tmp_path / "still", random={"cn": -684.0}, still={"cn": -660.0})[0])
    assert plain.shape == marked.shape and (plain != marked).any()  # the stand-still point and its legend entry


@pytest.mark.unit
def test_the_report_keeps_only_the_sweeps_own_tests(tmp_path):
    """A test logged by hand on a trial's run (``evaluate``, 50 episodes) used to land in the sweep's tables next
    to the sweep's own 2 x 400-episode tests."""
    from mlflow.tracking import MlflowClient

    from rma3c_ray.orchestration.report.data import _trial_from_run

    client = MlflowClient(f"sqlite:///{tmp_path / 'm.db'}")
    exp = client.create_experiment("e")
    run = client.create_run(exp, tags={"algo": "rma3c", "task": "cn", "seed": "0", "d": "1", "group": "g"})
    for k, v in (("test/none/mean", -600.0), ("test/noise_own/mean", -650.0), ("train/return_last1000", -640.0)):
        client.log_metric(run.info.run_id, k, v)
    t = _trial_from_run(client.get_run(run.info.run_id), "g.rma3c", {"eval_modes": ["none", "best-response"]})
    assert t.test("none")["mean"] == -600.0 and t.test("noise_own") is None
    assert t.metrics["train/return_last1000"] == -640.0


@pytest.mark.unit
def test_the_smoothness_pgd_step_is_its_setting_times_d_over_the_steps():
    """smooth_pgd_step s: one PGD step moves each coordinate of delta by at most s d / steps from where it
    starts (the adversary's move), and stays in the ball; a larger s walks farther."""
    from rma3c_ray.algorithms.rma3c.robust import worst_smoothness_obs

    torch.manual_seed(0)
    nets = JointNets([6, 6], 5, hidden=(16,), adversary=True)
    obs = torch.randn(2, 32, 6)
    rho = obs + 0.1 * torch.rand_like(obs) - 0.05
    d = 0.5
    moved = {}
    for s in (0.2, 2.5):
        out = worst_smoothness_obs(nets, obs, rho, d, steps=1, step_scale=s)
        moved[s] = (out - rho).abs().max().item()
        assert moved[s] <= s * d + 1e-6 and (out - obs).abs().max().item() <= d + 1e-6
    assert moved[0.2] < moved[2.5]
    assert RMA3CSettings().smooth_pgd_step == 2.5  # the default is the step the term always used
