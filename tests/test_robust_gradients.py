"""Issue #31 item 6: the composed robust steps of RMA3C (``robust_actor_step``, ``penalised_adversary_step`` and
the alternating GDA iteration of ``RobustRMA3CUpdate``) against the same losses written out here, by gradient;
and that one small step lowers the penalty it adds.

The pure terms (``anchored_actor_loss``, ``smoothness_penalty``, ``saturation_penalty``) have hand-worked values in
test_robust.py; what those cannot see is how a step composes them: a flipped sign, a detached side or a squared
weight changes the update and no value of a pure term. So every expected loss below is written from the formulas
(docs/algorithms.md, ``rma3c/robust.py``), not from the code's loss functions: the actor's
    (1 - k) L(Q(o, GS(pi(rho)))) + k L(Q(o, GS(pi(o)))) + w_s mean_b ||softmax pi(o) - softmax pi(rho_s)||^2,
L(q) = -mean q + reg mean logits^2 (paper eq. (61) with openai/maddpg's regulariser), the smoothness term SA-DDPG's
(Zhang et al., NeurIPS 2020) with both sides live; the adversary's
    mean Q(o, GS(pi(o + d tanh chi(o)))) + w_c mean chi(o)^2    (Algorithm 1, "GDA_Optimizer", plus the penalty).
Pure torch, float64, small nets with fixed seeds; no Ray. Weights are never 1 (a squared weight would hide)."""

from __future__ import annotations

import pytest
import torch

from rma3c_ray.algorithms.core import JointNets, OwnActionCritic, prepare_batch
from rma3c_ray.algorithms.rma3c.robust import penalised_adversary_step, robust_actor_step
from rma3c_ray.algorithms.rma3c.robust import RobustRMA3CUpdate
from rma3c_ray.algorithms.rma3c.settings import RMA3CSettings

pytestmark = pytest.mark.unit

F64 = torch.float64
OBS_DIMS = (5, 3)  # agent 1 has 2 padded coordinates: the penalties must ignore them
ACT, B, D, REG = 4, 16, 1.0, 0.1  # D: the paper's d on cn


def _gen(seed):
    return torch.Generator().manual_seed(seed)


def _setup(seed=0, chi_scale=1.0):
    """Nets, prepared batch and the frozen-critic helper the steps take. ``chi_scale`` multiplies the adversary's
    output layer (a large one puts chi where tanh saturates, as the trained adversaries on cn do)."""
    nets = JointNets(list(OBS_DIMS), ACT, hidden=(8,), adversary=True, generator=_gen(seed), dtype=F64)
    with torch.no_grad():
        nets.adversaries.weights[-1].mul_(chi_scale)
        nets.adversaries.biases[-1].mul_(chi_scale)
    g, n = _gen(seed + 100), nets.n
    mask = nets.obs_mask.squeeze(1)
    a = torch.rand(B, n, ACT, generator=g, dtype=F64)
    batch = {"obs": torch.randn(B, n, nets.obs_max, generator=g, dtype=F64) * mask,
             "next_obs": torch.randn(B, n, nets.obs_max, generator=g, dtype=F64) * mask,
             "actions": a / a.sum(-1, keepdim=True), "rewards": torch.randn(B, n, generator=g, dtype=F64),
             "dones": torch.zeros(B, dtype=F64)}
    p = prepare_batch(nets, batch)
    return nets, p, OwnActionCritic(nets, p)


# ---- the formulas, written independently of losses.py / update.py ------------------------------------------
def _uniform(g, n):
    """The step's Gumbel draw: U(0, 1) of shape (n, B, A), clamped away from 0 and 1 (``sample_uniform``)."""
    return torch.rand((n, B, ACT), generator=g, dtype=F64).clamp(1e-10, 1 - torch.finfo(F64).eps)


def _gs(logits, u):
    return torch.softmax(logits - torch.log(-torch.log(u)), dim=-1)


def _q_mean(nets, p, a):
    """Per agent mean_b Q_i(o, a_i, a_-i from the buffer) with the full critic (not ``OwnActionCritic``'s
    shortcut), frozen: the gradient reaches a only. a (n, B, A) -> (n,)."""
    n = nets.n
    flat = torch.cat([p.obs[i, :, :k] for i, k in enumerate(OBS_DIMS)], dim=-1)  # (B, sum obs_dims)
    joint = torch.stack([torch.cat([p.actions[:, :i], a[i].unsqueeze(1), p.actions[:, i + 1:]], dim=1)
                         for i in range(n)])  # (n, B, n, A): critic i sees agent i's fresh action
    x = torch.cat([flat.expand(n, -1, -1), joint.flatten(2)], dim=-1)
    return nets.critics(x, frozen=True).mean(dim=(1, 2))


def _smooth(logits_a, logits_b):
    """SA-DDPG's regulariser on action probabilities: per agent mean_b ||p_a - p_b||_2^2."""
    return (torch.softmax(logits_a, -1) - torch.softmax(logits_b, -1)).pow(2).sum(-1).mean(-1)


def _worst_by_hand(nets, obs, rho, steps):
    """SA-DDPG's inner max by PGD (Madry et al. 2018): from the adversary's delta, ``steps`` sign steps of size
    2.5 d / steps on ||p(o) - p(o + delta)||^2, clamped to [-d, d], padding kept 0; no graph to the actor."""
    p_clean = torch.softmax(nets.actors(obs), -1).detach()
    delta = (rho - obs).detach()
    for _ in range(steps):
        delta.requires_grad_(True)
        dist = (p_clean - torch.softmax(nets.actors(obs + delta, frozen=True), -1)).pow(2).sum()
        (g,) = torch.autograd.grad(dist, delta)
        delta = ((delta + 2.5 * D / steps * g.sign()).clamp(-D, D) * nets.obs_mask).detach()
    return obs + delta


def _actor_objective(nets, p, rho, g, k, w_s, steps=0):
    """The robust actor's total loss (summed over agents: their parameters are disjoint). Draws rho's Gumbel
    noise first, then o's only when k > 0, as the step documents."""
    u_r = _uniform(g, nets.n)
    u_c = _uniform(g, nets.n) if k > 0 else None
    l_r, l_c = nets.actors(rho), nets.actors(p.obs)
    pert = -_q_mean(nets, p, _gs(l_r, u_r)) + REG * l_r.pow(2).mean(dim=(1, 2))
    clean = -_q_mean(nets, p, _gs(l_c, u_c)) + REG * l_c.pow(2).mean(dim=(1, 2)) if k > 0 else 0.0
    l_s = l_r if steps == 0 else nets.actors(_worst_by_hand(nets, p.obs, rho, steps))
    return ((1 - k) * pert + k * clean + w_s * _smooth(l_c, l_s)).sum()


def _saturation(chi):
    """Per agent mean chi^2 over the batch and the agent's real coordinates only."""
    return torch.stack([chi[i, :, :k].pow(2).mean() for i, k in enumerate(OBS_DIMS)])


def _adversary_objective(nets, p, g, w_c):
    chi = nets.adversaries(p.obs)
    rho = p.obs + D * torch.tanh(chi) * nets.obs_mask
    a = _gs(nets.actors(rho, frozen=True), _uniform(g, nets.n))
    return (_q_mean(nets, p, a) + w_c * _saturation(chi)).sum()


def _grads(loss, net):
    return torch.autograd.grad(loss, list(net.parameters()))


def _flat(ts):
    return torch.cat([t.flatten() for t in ts])


def _sgd(net, lr=0.0):  # lr 0: the step leaves the weights, its .grad is the gradient it applied
    return torch.optim.SGD(net.parameters(), lr=lr)


# ---- the actor step against the hand-composed loss -----------------------------------------------------------
ACTOR_CASES = {  # k, w_s, smooth_pgd_steps
    "smooth": (0.0, 2.0, 0),            # smoothness against the adversary's own rho
    "smooth-pgd": (0.0, 0.5, 2),        # against the worst point of the ball (SA-DDPG's inner max)
    "anchor+smooth": (0.25, 3.0, 0),
    "anchor+smooth-pgd": (0.5, 1.5, 3),
}


@pytest.mark.parametrize("case", list(ACTOR_CASES))
def test_robust_actor_step_gradient_is_the_hand_composed_loss(case):
    k, w_s, steps = ACTOR_CASES[case]
    nets, p, own = _setup(chi_scale=3.0)
    rho = nets.perturb(p.obs, D).detach()
    want = _flat(_grads(_actor_objective(nets, p, rho, _gen(7), k, w_s, steps), nets.actors))
    # the smoothness term is a sizeable part of the gradient, so a wrong sign/weight/cut cannot hide in rtol
    without = _flat(_grads(_actor_objective(nets, p, rho, _gen(7), k, 0.0, steps), nets.actors))
    assert (want - without).norm() > 0.1 * want.norm()
    cfg = RMA3CSettings(d=D, clean_anchor=k, smooth_weight=w_s, smooth_pgd_steps=steps, logits_reg=REG,
                       grad_clip=None)
    m = robust_actor_step(nets, _sgd(nets.actors), p, cfg, rho, own, _gen(7))
    got = _flat([w.grad for w in nets.actors.parameters()])
    torch.testing.assert_close(got, want, rtol=1e-9, atol=1e-12)
    assert all(w.grad is None for w in nets.adversaries.parameters())  # rho is the adversary's, frozen
    assert all(w.grad is None for w in nets.critics.parameters())
    total = _actor_objective(nets, p, rho, _gen(7), k, w_s, steps).detach() / nets.n  # reported: agents' mean
    assert m["actor_loss"].item() == pytest.approx(total.item(), rel=1e-9)


def test_smoothness_gradient_reaches_the_policy_through_both_sides():
    """SA-DDPG differentiates ||pi(o) - pi(rho)||^2 in theta through pi(o) and pi(rho) alike. The smoothness
    part of the step's gradient (w_s on, minus off) must be the full derivative, not the pi(rho) side's alone."""
    nets, p, own = _setup(seed=3)
    rho = nets.perturb(p.obs, D).detach()
    w_s = 2.0

    def step_grad(w):
        robust_actor_step(nets, _sgd(nets.actors), p, RMA3CSettings(d=D, smooth_weight=w, logits_reg=REG,
                                                                  grad_clip=None), rho, own, _gen(1))
        return _flat([t.grad for t in nets.actors.parameters()])

    smooth_part = step_grad(w_s) - step_grad(0.0)  # same Gumbel draw (rho's) in both
    both = _flat(_grads(w_s * _smooth(nets.actors(p.obs), nets.actors(rho)).sum(), nets.actors))
    rho_side = _flat(_grads(w_s * _smooth(nets.actors(p.obs).detach(), nets.actors(rho)).sum(), nets.actors))
    torch.testing.assert_close(smooth_part, both, rtol=1e-7, atol=1e-12)
    assert (both - rho_side).norm() > 0.1 * both.norm()  # the clean side's share is not negligible here


# ---- the adversary step against the hand-composed loss -------------------------------------------------------
@pytest.mark.parametrize("w_c", [0.3, 2.0])
def test_penalised_adversary_step_gradient_is_the_hand_composed_loss(w_c):
    nets, p, own = _setup(seed=1, chi_scale=3.0)
    want = _flat(_grads(_adversary_objective(nets, p, _gen(9), w_c), nets.adversaries))
    without = _flat(_grads(_adversary_objective(nets, p, _gen(9), 0.0), nets.adversaries))
    assert (want - without).norm() > 0.05 * want.norm()
    cfg = RMA3CSettings(d=D, saturation_weight=w_c, grad_clip=None)
    m = penalised_adversary_step(nets, _sgd(nets.adversaries), p, cfg, own, _gen(9), nets.adversaries(p.obs_in))
    got = _flat([w.grad for w in nets.adversaries.parameters()])
    torch.testing.assert_close(got, want, rtol=1e-9, atol=1e-12)
    assert all(w.grad is None for w in nets.actors.parameters())  # actor frozen: the gradient only passes through
    padded = nets.adversaries.weights[-1].grad[1, :, OBS_DIMS[1]:]  # agent 1's padded outputs learn nothing
    assert torch.count_nonzero(padded) == 0
    with torch.no_grad():
        pen = _saturation(nets.adversaries(p.obs)).mean()
    assert m["adversary_preact_sq"].item() == pytest.approx(pen.item(), rel=1e-12)


# ---- the rule's alternating GDA iteration: actor first, then the adversary against the updated actor -------
def test_robust_gda_iteration_is_the_two_hand_composed_steps_in_order():
    """One ``RobustRMA3CUpdate.gda_step`` with every term on, plain SGD: the actor descends its composed loss at
    (theta_0, chi_0); the adversary then descends its penalised loss at (theta_1, chi_0), its Gumbel draw the
    third of the iteration (after rho's and o's)."""
    k, w_s, steps, w_c, lr_a, lr_c = 0.25, 2.0, 2, 0.5, 0.05, 0.02
    nets, p, own = _setup(seed=2, chi_scale=2.0)
    g = _gen(11)
    rho0 = nets.perturb(p.obs, D).detach()
    g_actor = _grads(_actor_objective(nets, p, rho0, g, k, w_s, steps), nets.actors)
    theta1 = [w.detach() - lr_a * gw for w, gw in zip(nets.actors.parameters(), g_actor)]
    ref = JointNets(list(OBS_DIMS), ACT, hidden=(8,), adversary=True, dtype=F64)  # the nets with theta_1
    ref.load_state_dict(nets.state_dict())
    with torch.no_grad():
        for w, t in zip(ref.actors.parameters(), theta1):
            w.copy_(t)
    g_adv = _grads(_adversary_objective(ref, p, g, w_c), ref.adversaries)
    chi1 = [w.detach() - lr_c * gw for w, gw in zip(nets.adversaries.parameters(), g_adv)]

    cfg = RMA3CSettings(d=D, clean_anchor=k, smooth_weight=w_s, smooth_pgd_steps=steps, saturation_weight=w_c,
                       logits_reg=REG, grad_clip=None)
    opts = {"actor": _sgd(nets.actors, lr_a), "adversary": _sgd(nets.adversaries, lr_c)}
    RobustRMA3CUpdate(cfg).gda_step(nets, opts, p, own, _gen(11))
    torch.testing.assert_close(_flat(nets.actors.parameters()).detach(), _flat(theta1), rtol=1e-9, atol=1e-12)
    torch.testing.assert_close(_flat(nets.adversaries.parameters()).detach(), _flat(chi1), rtol=1e-9, atol=1e-12)


# ---- one small step lowers the penalty it adds --------------------------------------------------------------
def test_one_actor_step_with_smooth_weight_lowers_the_smoothness_term():
    """Gradient descent on Q-loss + w_s smoothness, small lr, w_s large enough that the term leads: on the same
    batch and rho the policy moves less under the perturbation, for every agent (and it moves the other way
    without the term's ``+``)."""
    nets, p, own = _setup(seed=4)
    rho = nets.perturb(p.obs, D).detach()
    with torch.no_grad():
        before = _smooth(nets.actors(p.obs), nets.actors(rho))
    cfg = RMA3CSettings(d=D, smooth_weight=20.0, logits_reg=REG, grad_clip=None)
    m = robust_actor_step(nets, _sgd(nets.actors, 1e-3), p, cfg, rho, own, _gen(5))
    with torch.no_grad():
        after = _smooth(nets.actors(p.obs), nets.actors(rho))
    assert m["actor_smoothness"].item() == pytest.approx(before.mean().item(), rel=1e-12)
    assert (after < before).all(), (before, after)


def test_one_adversary_step_with_saturation_weight_lowers_the_saturation_penalty():
    """The same for the adversary: with |chi| large (tanh near saturation, the Q gradient through it small), one
    small descent step on mean Q + w_c mean chi^2 brings every agent's chi^2 down on that batch."""
    nets, p, own = _setup(seed=5, chi_scale=4.0)
    with torch.no_grad():
        before = _saturation(nets.adversaries(p.obs))
    cfg = RMA3CSettings(d=D, saturation_weight=0.5, grad_clip=None)
    m = penalised_adversary_step(nets, _sgd(nets.adversaries, 1e-3), p, cfg, own, _gen(6),
                                 nets.adversaries(p.obs_in))
    with torch.no_grad():
        after = _saturation(nets.adversaries(p.obs))
    assert m["adversary_preact_sq"].item() == pytest.approx(before.mean().item(), rel=1e-12)
    assert (after < before).all(), (before, after)
