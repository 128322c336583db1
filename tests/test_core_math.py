"""The pure-PyTorch learner core (rma3c_ray.algorithms.core) and the update rules built on it (maddpg/, m3ddpg/,
rma3c/update_rule.py): losses against hand computations, finite-difference gradient checks, padding exactness,
frozen networks, the perturbation formula and noise, and the batched update against a per-agent reference loop."""

from __future__ import annotations

import copy
import dataclasses
import importlib.util
import math
from pathlib import Path

import numpy as np
import pytest
import torch
from torch import nn

from rma3c_ray.algorithms.core import (JointNets, OwnActionCritic, StackedMLP, UpdateConfig, actor_loss,
                                       adversary_loss, adversary_step, clip_grad_norm_per_agent_,
                                       clip_grad_norm_per_tensor_, critic_loss, grad_reverse, gumbel_softmax,
                                       m3ddpg_shift, make_optimizers, make_sequential, polyak_, prepare_batch,
                                       replace_own_action, sample_gumbel_softmax, simultaneous_gda_step, td_target)
from rma3c_ray.algorithms.m3ddpg.update_rule import M3DDPGUpdate
from rma3c_ray.algorithms.maddpg.update_rule import MADDPGUpdate
from rma3c_ray.algorithms.rma3c.settings import RMA3CSettings
from rma3c_ray.algorithms.rma3c.update_rule import RMA3CUpdate
from rma3c_ray.perturbation.torch_perturber import ChiStarPerturber, NoisePerturber, perturb_obs

pytestmark = pytest.mark.unit

_BENCH = Path(__file__).resolve().parents[1] / "benchmarks" / "bench_learner.py"
_spec = importlib.util.spec_from_file_location("bench_learner", _BENCH)
bench = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(bench)
ReferenceLearner = bench.ReferenceLearner

F64 = torch.float64
RULES = {r.name: r for r in (MADDPGUpdate, M3DDPGUpdate, RMA3CUpdate)}
ALGORITHMS = tuple(RULES)


def rule(algorithm: str = "rma3c", **settings) -> MADDPGUpdate:
    """The update rule of ``algorithm`` with those of ``settings`` its settings dataclass has (the tests give
    RMA3C's gda_steps and simultaneous_gda to every rule of a parametrized test)."""
    has = {f.name for f in dataclasses.fields(RULES[algorithm].SETTINGS)}
    return RULES[algorithm](**{k: v for k, v in settings.items() if k in has})


def perturber(mode, d, mask, generator=None, adversary=None):
    return NoisePerturber(d, mask, generator=generator) if mode == "noise" else ChiStarPerturber(d, mask, adversary)


def gen(seed):
    return torch.Generator().manual_seed(seed)


def small_nets(obs_dims=(3, 5, 4), act=4, adversary=True, hidden=(16, 16), seed=1, dtype=F64):
    return JointNets(list(obs_dims), act, hidden=hidden, adversary=adversary, generator=gen(seed), dtype=dtype)


def small_batch(nets, B=32, seed=2, done_per_agent=False):
    g = gen(seed)
    n, A, dt = nets.n, nets.act_dim, nets.dtype
    obs = torch.randn(B, n, nets.obs_max, generator=g, dtype=dt)
    nxt = torch.randn(B, n, nets.obs_max, generator=g, dtype=dt)
    mask = nets.obs_mask.squeeze(1).cpu()  # (n, obs_max): padded columns are zero in a real batch
    a = torch.rand(B, n, A, generator=g, dtype=dt)
    dshape = (B, n) if done_per_agent else (B,)
    return {"obs": obs * mask, "next_obs": nxt * mask, "actions": a / a.sum(-1, keepdim=True),
            "rewards": torch.randn(B, n, generator=g, dtype=dt),
            "dones": (torch.rand(dshape, generator=g) < 0.2).to(dt)}


# =============================================================================================================
# losses against hand computations
# =============================================================================================================
def test_gumbel_softmax_by_hand():
    # u = e^-1 => -log u = 1 => log(-log u) = 0: the sample is softmax(logits) = softmax([0, ln 2]) = [1/3, 2/3]
    u = torch.full((2,), math.exp(-1.0), dtype=F64)
    out = gumbel_softmax(torch.tensor([0.0, math.log(2.0)], dtype=F64), u)
    assert torch.allclose(out, torch.tensor([1 / 3, 2 / 3], dtype=F64), atol=1e-15)
    # u = (e^-e, e^-1) => log(-log u) = (1, 0) => softmax([0 - 1, 0 - 0]) = [1, e] / (1 + e)
    u = torch.tensor([math.exp(-math.e), math.exp(-1.0)], dtype=F64)
    out = gumbel_softmax(torch.zeros(2, dtype=F64), u)
    e = math.e
    assert torch.allclose(out, torch.tensor([1 / (1 + e), e / (1 + e)], dtype=F64), atol=1e-15)
    # batched (n, B, A) layout, CPU transposed-softmax path == torch.softmax over the last dim
    logits, u = torch.randn(3, 7, 5, dtype=F64), torch.rand(3, 7, 5, dtype=F64)
    ref = torch.softmax(logits - torch.log(-torch.log(u)), dim=-1)
    assert torch.allclose(gumbel_softmax(logits, u), ref, atol=1e-15)


def test_sample_gumbel_softmax_reproducible_and_finite():
    logits = torch.randn(3, 64, 5)
    a, b = sample_gumbel_softmax(logits, gen(0)), sample_gumbel_softmax(logits, gen(0))
    assert torch.equal(a, b)
    assert torch.allclose(a.sum(-1), torch.ones(3, 64), atol=1e-6) and (a >= 0).all()
    assert not torch.equal(a, sample_gumbel_softmax(logits, gen(1)))
    # the clamp makes u = 0 and u -> 1 harmless
    for u in (torch.zeros(5), torch.full((5,), 1.0 - 1e-7)):
        assert torch.isfinite(gumbel_softmax(torch.zeros(5), u.clamp(1e-10, 1 - torch.finfo(torch.float32).eps))).all()


def test_td_target_by_hand():
    # y = r + gamma (1 - done) q' : [1 + 0.9 * 1 * 10, 2 + 0.9 * 0 * 10] = [10, 2]
    y = td_target(torch.tensor([1.0, 2.0]), torch.tensor([0.0, 1.0]), torch.tensor([10.0, 10.0]), 0.9)
    assert torch.allclose(y, torch.tensor([10.0, 2.0]))


def test_critic_loss_by_hand():
    # agent 0: ((1-0)^2 + (2-0)^2) / 2 = 2.5 ; agent 1: ((0-1)^2 + (0-3)^2) / 2 = 5
    q = torch.tensor([[1.0, 2.0], [0.0, 0.0]]).unsqueeze(-1)
    y = torch.tensor([[0.0, 0.0], [1.0, 3.0]]).unsqueeze(-1)
    assert torch.allclose(critic_loss(q, y), torch.tensor([2.5, 5.0]))


def test_actor_and_adversary_loss_by_hand():
    # -mean(q) + reg mean(logits^2) = -(1 + 3)/2 + 0.1 * (1 + 1 + 0 + 4)/4 = -2 + 0.15 = -1.85
    q = torch.tensor([[1.0, 3.0]]).unsqueeze(-1)
    logits = torch.tensor([[[1.0, 1.0], [0.0, 2.0]]])
    assert torch.allclose(actor_loss(q, logits, reg=0.1), torch.tensor([-1.85]))
    assert torch.allclose(actor_loss(q, logits, reg=0.0), torch.tensor([-2.0]))
    # adversary: +mean(q) per agent
    assert torch.allclose(adversary_loss(torch.tensor([[1.0, 3.0], [-2.0, 0.0]])), torch.tensor([2.0, -1.0]))


def test_replace_own_action_layout():
    B, n, A = 2, 3, 2
    buf = torch.arange(B * n * A, dtype=torch.float32).view(B, n, A)  # buffer: values 0..11
    new = -1.0 - torch.arange(n * B * A, dtype=torch.float32).view(n, B, A)  # fresh: negative
    out = replace_own_action(buf, new)
    assert out.shape == (n, B, n, A)
    for i in range(n):
        for j in range(n):
            expect = new[i] if i == j else buf[:, j]
            assert torch.equal(out[i, :, j], expect)
    # gradient reaches only the own slot
    new = new.clone().requires_grad_(True)
    replace_own_action(buf, new).sum().backward()
    assert torch.equal(new.grad, torch.ones_like(new))


def test_m3ddpg_shift_by_hand():
    n, B, A = 2, 1, 2
    a = torch.zeros(n, B, n, A)
    g = torch.zeros(n, B, n, A)
    g[0, 0, 1] = torch.tensor([3.0, 4.0])   # critic 0, agent 1: normalised (0.6, 0.8)
    g[0, 0, 0] = torch.tensor([5.0, 0.0])   # own action: must stay (rate 0 on the diagonal)
    g[1, 0, 0] = torch.tensor([0.0, -2.0])  # critic 1, agent 0: normalised (0, -1)
    rate = torch.tensor([[0.0, 0.1], [0.01, 0.0]])
    out = m3ddpg_shift(a, g, rate)
    assert torch.allclose(out[0, 0, 1], torch.tensor([0.06, 0.08]))
    assert torch.allclose(out[1, 0, 0], torch.tensor([0.0, -0.01]))
    assert torch.equal(out[0, 0, 0], a[0, 0, 0]) and torch.equal(out[1, 0, 1], a[1, 0, 1])  # g = 0 there too
    assert torch.isfinite(out).all()


def test_m3ddpg_rates_from_teams():
    m3 = rule("m3ddpg", teams=[0, 1, 1], adv_eps=1e-3, adv_eps_s=1e-5)
    r = m3.actor_rate(3)
    expect = torch.tensor([[0, 1e-3, 1e-3], [1e-3, 0, 1e-5], [1e-3, 1e-5, 0]])
    assert torch.allclose(r, expect)
    assert torch.allclose(m3.critic_rate(3), 1e-3 * (1 - torch.eye(3)))
    assert torch.allclose(rule("m3ddpg").actor_rate(2), torch.tensor([[0, 1e-5], [1e-5, 0]]))


def test_polyak_by_hand():
    # (1 - 0.1) * [0, 10] + 0.1 * [10, 0] = [1, 9]
    t, s = [torch.tensor([0.0, 10.0])], [torch.tensor([10.0, 0.0])]
    polyak_(t, s, 0.1)
    assert torch.allclose(t[0], torch.tensor([1.0, 9.0]))


def test_clip_grad_norm_per_agent_matches_torch():
    n = 4
    shapes = [(n, 3, 5), (n, 1, 5), (n, 5, 2), (n, 4)]  # mixed ranks: the per-tensor scaling path
    params = [torch.zeros(s, requires_grad=True) for s in shapes]
    g = gen(0)
    scale = torch.tensor([0.01, 0.2, 3.0, 50.0])  # agents below and above the threshold
    for p in params:
        p.grad = torch.randn(p.shape, generator=g) * scale.view(n, *([1] * (p.dim() - 1)))
    copies = [[p.grad[i].clone() for p in params] for i in range(n)]
    norms = clip_grad_norm_per_agent_(params, 0.5)
    for i in range(n):
        own = [torch.zeros_like(c, requires_grad=True) for c in copies[i]]
        for o, c in zip(own, copies[i]):
            o.grad = c
        total = nn.utils.clip_grad_norm_(own, 0.5)
        assert torch.allclose(norms[i], total, rtol=1e-6)
        for p, o in zip(params, own):
            assert torch.allclose(p.grad[i], o.grad, rtol=1e-6, atol=1e-9)
    # hand check: one agent, grad (3, 4) of norm 5 clipped to 0.5 => coef 0.5 / (5 + 1e-6)
    p = torch.zeros(1, 2, requires_grad=True)
    p.grad = torch.tensor([[3.0, 4.0]])
    clip_grad_norm_per_agent_([p], 0.5)
    assert torch.allclose(p.grad, torch.tensor([[3.0, 4.0]]) * 0.5 / (5 + 1e-6))


def test_clip_grad_norm_per_tensor_by_hand():
    # tf.clip_by_norm on each agent's slice of each tensor: g * 0.5 / max(||g||, 0.5)
    w = torch.zeros(2, 2, 2, dtype=F64, requires_grad=True)
    b = torch.zeros(2, 1, 2, dtype=F64, requires_grad=True)
    w.grad = torch.tensor([[[3.0, 0.0], [0.0, 4.0]], [[0.1, 0.2], [0.2, 0.0]]], dtype=F64)  # norms 5 and 0.3
    b.grad = torch.tensor([[[0.6, 0.8]], [[0.0, 0.0]]], dtype=F64)  # norms 1 and 0
    norms = clip_grad_norm_per_tensor_([w, b], 0.5)
    assert torch.allclose(norms, torch.tensor([[5.0, 0.3], [1.0, 0.0]], dtype=F64))
    assert torch.allclose(w.grad, torch.tensor([[[0.3, 0.0], [0.0, 0.4]], [[0.1, 0.2], [0.2, 0.0]]], dtype=F64))
    assert torch.allclose(b.grad, torch.tensor([[[0.3, 0.4]], [[0.0, 0.0]]], dtype=F64))
    # per network (the default) the same gradients give one factor per agent: 0.5 / sqrt(25 + 1) for agent 0
    w.grad = torch.tensor([[[3.0, 0.0], [0.0, 4.0]], [[0.1, 0.2], [0.2, 0.0]]], dtype=F64)
    b.grad = torch.tensor([[[0.6, 0.8]], [[0.0, 0.0]]], dtype=F64)
    clip_grad_norm_per_agent_([w, b], 0.5)
    assert torch.allclose(b.grad[0], torch.tensor([[0.6, 0.8]], dtype=F64) * 0.5 / (26 ** 0.5 + 1e-6))


# =============================================================================================================
# networks: init, layout helpers, padding exactness
# =============================================================================================================
def test_adversary_diagnostics_by_hand():
    from rma3c_ray.algorithms.core.update import adversary_diagnostics

    # agents with 2 and 1 real observation coordinates (agent 1 padded), one hidden unit per layer
    nets = JointNets([2, 1], 3, hidden=(1,), adversary=True, dtype=F64)
    w0, w1 = nets.adversaries.weights
    b0, b1 = nets.adversaries.biases
    with torch.no_grad():
        for t in (w0, w1, b0, b1):
            t.zero_()
        w0[0, 0, 0] = 1.0          # agent 0: hidden = relu(o_0)
        w1[0, 0, 1] = 1.0          # coordinate 1 = tanh(hidden): varies with o_0
        b1[0, 0, 0] = 10.0         # coordinate 0 = tanh(10): saturated, constant
        b1[1, 0, 0] = -10.0        # agent 1: tanh(-10), saturated, constant
    obs = torch.zeros(2, 2, 2, dtype=F64)
    obs[0, :, 0] = torch.tensor([0.5, 1.5])
    m = adversary_diagnostics(nets, obs)
    assert m["adversary_saturation"].item() == pytest.approx(2 / 3)  # 2 of the 3 real coordinates, each sample
    spread = abs(math.tanh(1.5) - math.tanh(0.5)) / math.sqrt(2)  # batch std (n - 1) of agent 0's coordinate 1
    assert m["adversary_spread"].item() == pytest.approx(spread / 3)  # mean over the 3 real coordinates
    assert set(adversary_diagnostics(nets, obs[:, :1])) == {"adversary_saturation"}  # no spread of one sample


def test_stacked_init_matches_nn_linear_default():
    torch.manual_seed(123)
    st = StackedMLP(3, 6, 2, (8, 8))
    torch.manual_seed(123)
    seqs = [make_sequential(6, 2, (8, 8)) for _ in range(3)]
    for i, m in enumerate(seqs):
        for k, v in m.state_dict().items():
            assert torch.equal(st.agent_state(i)[k], v), k
    x = torch.randn(3, 10, 6)
    out = st(x)
    for i, m in enumerate(seqs):
        assert torch.allclose(out[i], m(x[i]), atol=1e-6)
    # generator: reproducible, and load/agent_state round-trip
    a, b = StackedMLP(2, 4, 3, generator=gen(5)), StackedMLP(2, 4, 3, generator=gen(5))
    assert all(torch.equal(p, q) for p, q in zip(a.parameters(), b.parameters()))
    c = StackedMLP(2, 4, 3, generator=gen(6))
    c.load_agent_state(1, a.agent_state(1))
    assert all(torch.equal(p[1], q[1]) for p, q in zip(a.parameters(), c.parameters()))


def test_frozen_forward_gives_input_grad_only():
    st = StackedMLP(2, 4, 3, (5,), generator=gen(0))
    x = torch.randn(2, 7, 4, requires_grad=True)
    st(x, frozen=True).sum().backward()
    assert x.grad is not None and x.grad.abs().sum() > 0
    assert all(p.grad is None for p in st.parameters())


def test_padding_is_exact():
    obs_dims = [3, 5]
    nets = JointNets(obs_dims, 4, hidden=(8, 8), adversary=True, generator=gen(0), dtype=F64)
    B = 6
    obs_list = [torch.randn(B, k, dtype=F64) for k in obs_dims]
    padded = nets.pad(obs_list)
    assert padded.shape == (2, B, 5) and torch.equal(padded[0, :, 3:], torch.zeros(B, 2, dtype=F64))
    assert torch.equal(nets.flat_obs(padded), torch.cat(obs_list, dim=1))
    # actors: same outputs and same gradients as unpadded per-agent networks with the same weights
    seqs = [nets.actors.to_sequential(i) for i in range(2)]
    out = nets.actors(padded)
    w = torch.randn_like(out)
    (out * w).sum().backward()
    for i, m in enumerate(seqs):
        ref = m(obs_list[i])
        assert torch.allclose(out[i], ref, atol=1e-13)
        (ref * w[i]).sum().backward()
        for k, (name, p) in enumerate(m.named_parameters()):
            g_st = (nets.actors.weights if name.endswith("weight") else nets.actors.biases)[k // 2].grad[i]
            if name.endswith("weight"):
                assert torch.allclose(g_st[:p.shape[1], :p.shape[0]], p.grad.t(), atol=1e-13)
            else:
                assert torch.allclose(g_st[0, :p.shape[0]], p.grad, atol=1e-13)
    # padded input rows of agent 0's first layer: zero weight, zero gradient
    assert torch.equal(nets.actors.weights[0][0, 3:], torch.zeros(2, 8, dtype=F64))
    assert torch.equal(nets.actors.weights[0].grad[0, 3:], torch.zeros(2, 8, dtype=F64))
    # adversary: the perturbation keeps padded dims at 0, stays in the L-inf ball, matches per-agent nets
    rho = nets.perturb(padded, 0.3, frozen=False)
    assert torch.equal(rho[0, :, 3:], torch.zeros(B, 2, dtype=F64))
    assert ((rho - padded).abs() <= 0.3 + 1e-12).all()
    for i in range(2):
        m = nets.adversaries.to_sequential(i)
        assert torch.allclose(rho[i, :, :obs_dims[i]], obs_list[i] + 0.3 * torch.tanh(m(obs_list[i])), atol=1e-13)
    rho.sum().backward()
    assert torch.equal(nets.adversaries.weights[-1].grad[0, :, 3:], torch.zeros(8, 2, dtype=F64))
    assert torch.equal(nets.adversaries.weights[0].grad[0, 3:], torch.zeros(2, 8, dtype=F64))


def test_critic_input_layout():
    nets = JointNets([2, 3], 2, hidden=(4,))
    flat = torch.arange(10.0).view(2, 5)               # B=2, sum(obs)=5
    acts = torch.arange(16.0).view(2, 2, 2, 2) + 100   # (n_critics, B, n, A)
    x = nets.critic_input(flat, acts)
    assert x.shape == (2, 2, 9)
    assert torch.equal(x[1, 0], torch.cat([flat[0], acts[1, 0].reshape(-1)]))
    x3 = nets.critic_input(flat, acts[0])               # same joint action for every critic
    assert torch.equal(x3[0], x3[1]) and torch.equal(x3[0], x[0])


def test_own_action_critic_equals_full_critic():
    nets = small_nets()
    p = prepare_batch(nets, small_batch(nets))
    a = torch.rand(nets.n, p.obs.shape[1], nets.act_dim, dtype=F64, requires_grad=True)
    q_full = nets.critics(nets.critic_input(p.flat_obs, replace_own_action(p.actions, a)), frozen=True)
    (g_full,) = torch.autograd.grad(q_full.sum(), a, retain_graph=True)
    own = OwnActionCritic(nets, p)
    q_own = own(a)
    (g_own,) = torch.autograd.grad(q_own.sum(), a)
    assert torch.allclose(q_full, q_own, atol=1e-13) and torch.allclose(g_full, g_own, atol=1e-13)
    # batch mean taken before the affine last layer: same value, same gradient as the mean of per-sample Q
    q_bar = own.batch_mean(a)
    assert q_bar.shape == (nets.n, 1, 1)
    (g_bar,) = torch.autograd.grad(q_bar.sum(), a)
    (g_mean,) = torch.autograd.grad(q_full.mean(dim=1).sum(), a)
    assert torch.allclose(q_bar.flatten(), q_full.mean(dim=1).flatten(), atol=1e-13)
    assert torch.allclose(g_bar, g_mean, atol=1e-14)
    assert all(w.grad is None for w in nets.critics.parameters())


# =============================================================================================================
# finite-difference gradient checks (float64)
# =============================================================================================================
def test_gradcheck_actor_loss_through_frozen_critic():
    nets = small_nets(obs_dims=(3, 2), act=3, hidden=(5, 5), adversary=False)
    p = prepare_batch(nets, small_batch(nets, B=6))
    u = torch.rand(2, 6, 3, generator=gen(3), dtype=F64).clamp(1e-3, 1 - 1e-3)
    L = nets.actors.n_layers

    def f(*params):  # the actor written out on explicit parameters (weights..., biases...)
        x = p.obs
        for k in range(L):
            x = torch.baddbmm(params[L + k], x, params[k])
            x = x.relu() if k < L - 1 else x
        a = gumbel_softmax(x, u)
        q = nets.critics(nets.critic_input(p.flat_obs, replace_own_action(p.actions, a)), frozen=True)
        return actor_loss(q, x, 0.1).sum()

    ws = [w.detach().clone().requires_grad_(True) for w in nets.actors.weights]
    bs = [b.detach().clone().requires_grad_(True) for b in nets.actors.biases]
    # the stacked module computes the same function
    assert torch.allclose(f(*ws, *bs), actor_loss(nets.critics(nets.critic_input(
        p.flat_obs, replace_own_action(p.actions, gumbel_softmax(nets.actors(p.obs), u))), frozen=True),
        nets.actors(p.obs), 0.1).sum())
    assert torch.autograd.gradcheck(f, ws + bs, eps=1e-6, atol=1e-6)


def test_gradcheck_critic_loss():
    nets = small_nets(obs_dims=(2, 2), act=2, hidden=(4,), adversary=False)
    p = prepare_batch(nets, small_batch(nets, B=5))
    y = torch.randn(2, 5, 1, dtype=F64)
    x = nets.critic_input(p.flat_obs, p.actions)

    def f(w0, w1, b0, b1):
        h = torch.baddbmm(b0, x, w0).relu()
        return critic_loss(torch.baddbmm(b1, h, w1), y).sum()

    args = [t.detach().clone().requires_grad_(True) for t in (*nets.critics.weights, *nets.critics.biases)]
    assert torch.autograd.gradcheck(f, args, eps=1e-6, atol=1e-6)


def test_gradcheck_perturbation_path_and_grad_reverse():
    nets = small_nets(obs_dims=(3, 2), act=3, hidden=(5,), adversary=True)
    p = prepare_batch(nets, small_batch(nets, B=4))
    u = torch.rand(2, 4, 3, generator=gen(4), dtype=F64).clamp(1e-3, 1 - 1e-3)
    own = OwnActionCritic(nets, p)

    def adv_obj(w0, w1, b0, b1, reverse=False):
        h = torch.baddbmm(b0, p.obs, w0).relu()
        delta = 0.7 * torch.tanh(torch.baddbmm(b1, h, w1)) * nets.obs_mask
        rho = p.obs + (grad_reverse(delta) if reverse else delta)
        a = gumbel_softmax(nets.actors(rho, frozen=True), u)
        return adversary_loss(own(a)).sum()

    args = [t.detach().clone().requires_grad_(True)
            for t in (*nets.adversaries.weights, *nets.adversaries.biases)]
    assert torch.autograd.gradcheck(adv_obj, args, eps=1e-6, atol=1e-6)
    # gradient reversal: same value, negated gradient
    g_plain = torch.autograd.grad(adv_obj(*args), args)
    g_rev = torch.autograd.grad(adv_obj(*args, reverse=True), args)
    for a, b in zip(g_plain, g_rev):
        assert torch.allclose(a, -b, atol=1e-14)
    # identity forward, negated backward: d/dx sum(2 * rev(x)) = -2 (finite differences would say +2)
    x = torch.randn(3, dtype=F64, requires_grad=True)
    y = grad_reverse(x)
    assert torch.equal(y, x)
    (2 * y).sum().backward()
    assert torch.equal(x.grad, torch.full((3,), -2.0, dtype=F64))


# =============================================================================================================
# frozen networks, targets
# =============================================================================================================
def _grads(net):
    return [p.grad for p in net.parameters()]


def test_frozen_networks_get_no_gradients():
    nets = small_nets()
    opts = make_optimizers(nets)
    batch = small_batch(nets)
    r = rule("rma3c")
    p = prepare_batch(nets, batch)
    r.critic_phase(nets, opts["critic"], p, None, gen(0))
    assert all(g is None for g in _grads(nets.actors) + _grads(nets.adversaries))
    assert all(g is not None for g in _grads(nets.critics))
    nets.zero_grad(set_to_none=True)
    r.actor_update(nets, opts["actor"], p, None, gen(0))
    assert all(g is None for g in _grads(nets.critics) + _grads(nets.adversaries))
    assert all(g is not None for g in _grads(nets.actors))
    nets.zero_grad(set_to_none=True)
    adversary_step(nets, opts["adversary"], p, r.cfg, OwnActionCritic(nets, p), gen(0))
    assert all(g is None for g in _grads(nets.critics) + _grads(nets.actors))
    assert all(g is not None for g in _grads(nets.adversaries))
    nets.zero_grad(set_to_none=True)
    simultaneous_gda_step(nets, opts, p, r.cfg, OwnActionCritic(nets, p), gen(0))
    assert all(g is None for g in _grads(nets.critics))
    for alg in ALGORITHMS:
        n2 = small_nets(adversary=alg == "rma3c")
        rule(alg, gda_steps=2).round(n2, make_optimizers(n2), batch, generator=gen(0))
        for t in (n2.target_actors, n2.target_critics, n2.target_adversaries):
            if t is not None:
                assert all(not p.requires_grad and p.grad is None for p in t.parameters())


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_best_response_round_leaves_the_actors_alone(algorithm):
    """train_actors=False (the best-response adversary trained against a frozen policy, Prop. 4.1): actors and
    their targets stay bit-identical; the critics (and RMA3C's adversaries) and their targets move."""
    nets = small_nets(adversary=algorithm == "rma3c")
    before = {k: v.clone() for k, v in nets.state_dict().items()}
    rule(algorithm, gda_steps=3, train_actors=False).round(nets, make_optimizers(nets), small_batch(nets),
                                                           generator=gen(0))
    after = nets.state_dict()
    kinds = {"actors": False, "target_actors": False, "critics": True, "target_critics": True}
    if algorithm == "rma3c":
        kinds.update(adversaries=True, target_adversaries=True)
    for kind, moves in kinds.items():
        keys = [k for k in before if k.split(".")[0] == kind]
        assert keys, kind
        changed = any(not torch.equal(before[k], after[k]) for k in keys)
        assert changed == moves, (kind, changed)


def test_m3ddpg_actor_step_frozen_critic():
    nets = small_nets(adversary=False)
    opts = make_optimizers(nets)
    rule("m3ddpg").actor_update(nets, opts["actor"], prepare_batch(nets, small_batch(nets)), None, gen(0))
    assert all(g is None for g in _grads(nets.critics))


# =============================================================================================================
# batched update == straightforward per-agent reference (benchmarks/bench_learner.py), same weights and noise
# =============================================================================================================
def _compare_params(nets, ref, atol):
    groups = [(ref.actors, nets.actors), (ref.critics, nets.critics), (ref.t_actors, nets.target_actors),
              (ref.t_critics, nets.target_critics)]
    if ref.has_adversary:
        groups += [(ref.advs, nets.adversaries), (ref.t_advs, nets.target_adversaries)]
    worst = 0.0
    for mods, st in groups:
        for i, m in enumerate(mods):
            sd = st.agent_state(i)
            for k, v in m.state_dict().items():
                worst = max(worst, (v - sd[k]).abs().max().item())
    assert worst < atol, worst
    # padded slices stayed exactly zero through Adam and polyak
    assert torch.equal(nets.actors.weights[0][0, 3:], torch.zeros_like(nets.actors.weights[0][0, 3:]))


CASES = [("maddpg", False), ("m3ddpg", False), ("rma3c", False), ("rma3c", True)]


@pytest.mark.parametrize("algorithm,simultaneous", CASES)
def test_batched_equals_reference_float64(algorithm, simultaneous):
    rl = rule(algorithm, gda_steps=3, simultaneous_gda=simultaneous, teams=[0, 0, 1])
    nets = small_nets(adversary=rl.has_adversary)
    opts = make_optimizers(nets, lr_adversary=0.01)
    ref = ReferenceLearner.from_joint(nets, rl, lr_adversary=0.01)
    batch = small_batch(nets, done_per_agent=algorithm == "m3ddpg")
    before = [p.detach().clone() for p in nets.actors.parameters()]
    for r in range(2):  # second round: Adam state and polyak'd targets are exercised too
        m_ours = rl.round(nets, opts, batch, generator=gen(10 + r))
        m_ref = ref.update_round(batch, generator=gen(10 + r))
        assert m_ours.keys() == m_ref.keys()
        for k in m_ours:
            assert m_ours[k] == pytest.approx(m_ref[k], abs=1e-12, rel=1e-10), k
    _compare_params(nets, ref, atol=1e-12)
    assert any((p - q).abs().max() > 1e-4 for p, q in zip(nets.actors.parameters(), before))  # it did learn


@pytest.mark.parametrize("algorithm", ["maddpg", "rma3c"])
def test_batched_equals_reference_with_per_tensor_clipping(algorithm):
    rl = rule(algorithm, gda_steps=3, grad_clip_per="tensor", grad_clip=0.05)
    nets = small_nets(adversary=rl.has_adversary)
    opts = make_optimizers(nets, lr_adversary=0.01)
    ref = ReferenceLearner.from_joint(nets, rl, lr_adversary=0.01)
    batch = small_batch(nets)
    for r in range(2):
        m_ours = rl.round(nets, opts, batch, generator=gen(20 + r))
        m_ref = ref.update_round(batch, generator=gen(20 + r))
        for k in m_ours:
            assert m_ours[k] == pytest.approx(m_ref[k], abs=1e-12, rel=1e-10), k
    _compare_params(nets, ref, atol=1e-12)


def test_batched_equals_reference_float32():
    rl = rule("rma3c", gda_steps=3)
    nets = small_nets(adversary=True, dtype=torch.float32)
    opts = make_optimizers(nets)
    ref = ReferenceLearner.from_joint(nets, rl)
    batch = small_batch(nets)
    m_ours = rl.round(nets, opts, batch, generator=gen(7))
    m_ref = ref.update_round(batch, generator=gen(7))
    for k in m_ours:
        assert m_ours[k] == pytest.approx(m_ref[k], abs=1e-5), k
    # first Adam steps move each weight by ~lr * sign(grad): compare with a tolerance well below lr
    _compare_params(nets, ref, atol=1e-4)


@pytest.mark.parametrize("algorithm,simultaneous", CASES)
def test_benchmark_flop_count_is_what_the_round_runs(algorithm, simultaneous):
    # bench_learner's floor' is round_flops(executed=True) / bmm throughput: that count must be the matmul work
    # the rule's round really does, recorded op by op (backward included); the as-written count is never smaller
    rl = rule(algorithm, gda_steps=3, simultaneous_gda=simultaneous)
    nets = JointNets([6, 6, 6], 4, hidden=(16, 8), adversary=rl.has_adversary, generator=gen(1))
    opts = make_optimizers(nets)
    batch = bench.make_batch(3, 6, 4, 40, torch.device("cpu"), gen(2))
    calls = bench.record_matmuls(lambda: rl.round(nets, opts, batch, generator=gen(3)))
    executed = bench.round_flops(rl, 3, 6, 4, 40, (16, 8), executed=True)
    assert bench.recorded_flops(calls) == executed
    assert bench.round_flops(rl, 3, 6, 4, 40, (16, 8)) >= executed


# =============================================================================================================
# config, perturbers, reproducibility, devices
# =============================================================================================================
def test_update_config_validation():
    with pytest.raises(TypeError, match="algorithm"):  # the rule's class is the algorithm, not a field
        UpdateConfig(algorithm="ppo")
    with pytest.raises(ValueError, match="gda_steps must be an integer >= 1"):  # the setting's own check
        RMA3CSettings(gda_steps=0)
    with pytest.raises(TypeError, match="gda_steps"):  # not a setting of the family's shared part
        UpdateConfig(gda_steps=2)
    with pytest.raises(TypeError, match="RMA3CUpdate reads RMA3CSettings, got UpdateConfig"):
        RULES["rma3c"](UpdateConfig())
    with pytest.raises(ValueError, match="budget d"):  # perturbation.spec.check_budget, the one check of d
        UpdateConfig(d=-0.5)
    nets = small_nets(adversary=False)
    with pytest.raises(ValueError, match="adversary=True"):
        rule("rma3c").round(nets, make_optimizers(nets), small_batch(nets))
    nets = small_nets(adversary=True)
    with pytest.raises(ValueError, match="perturber"):
        rule("rma3c").round(nets, make_optimizers(nets), small_batch(nets),
                            perturber=NoisePerturber(1.0, nets.obs_mask))
    with pytest.raises(ValueError, match="actions"):
        prepare_batch(nets, {**small_batch(nets), "actions": torch.zeros(32, 3, 9)})


def test_perturbers_for_baselines():
    nets = small_nets(adversary=True)  # "w/ chi*": adversaries loaded, frozen, used by a baseline
    obs = prepare_batch(nets, small_batch(nets)).obs
    noisy = NoisePerturber(0.5, nets.obs_mask, generator=gen(0))(nets, obs, False)
    assert ((noisy - obs).abs() <= 0.5 + 1e-12).all() and not torch.equal(noisy, obs)
    assert torch.equal(noisy[0, :, 3:], obs[0, :, 3:])  # padding untouched
    chi = ChiStarPerturber(0.5, nets.obs_mask, nets.adversaries)(nets, obs, True)
    assert torch.allclose(chi, nets.perturb(obs, 0.5))
    before = [p.detach().clone() for p in nets.adversaries.parameters()]
    for alg in ("maddpg", "m3ddpg"):
        for pert in (NoisePerturber(1.0, nets.obs_mask, generator=gen(1)),
                     ChiStarPerturber(1.0, nets.obs_mask, nets.adversaries)):
            m = rule(alg).round(nets, make_optimizers(nets), small_batch(nets), perturber=pert, generator=gen(2))
            assert all(math.isfinite(v) for v in m.values())
    assert all(torch.equal(p, q) for p, q in zip(nets.adversaries.parameters(), before))  # chi* never trained


def test_the_perturbation_formula_is_one_function():
    # rho = o + d tanh(chi(o)) * mask: JointNets.perturb, the chi* perturber and MAPPO's env-side chi* all
    # compute perturb_obs; the env-side one agent by agent and for all agents at once (float32, like training)
    import pickle

    from rma3c_ray.algorithms.common.perturbers import chi_star_perturber
    from rma3c_ray.perturbation.torch_perturber import EnvSideChiStar

    nets = small_nets(adversary=True, dtype=torch.float32)
    obs = prepare_batch(nets, small_batch(nets)).obs
    rho = perturb_obs(obs, nets.adversaries(obs), 0.4, nets.obs_mask)
    assert torch.equal(nets.perturb(obs, 0.4), rho)
    assert torch.equal(ChiStarPerturber(0.4, nets.obs_mask, copy.deepcopy(nets.adversaries))(nets, obs), rho)
    agents = ["a", "b", "c"]
    env_chi = pickle.loads(pickle.dumps(EnvSideChiStar(chi_star_perturber(nets.adversaries, 0.4), agents)))
    true = {a: obs[i, 0, :k].numpy() for i, (a, k) in enumerate(zip(agents, nets.obs_dims))}
    together = env_chi.deltas(true, agents)
    for i, (a, k) in enumerate(zip(agents, nets.obs_dims)):
        expect = (rho - obs)[i, 0, :k].detach().numpy()
        np.testing.assert_allclose(together[a], expect, atol=1e-7)
        np.testing.assert_array_equal(env_chi(a, true[a]), together[a])
        assert together[a].dtype == np.float32


def test_numpy_and_torch_noise_share_the_truncated_normal():
    from scipy.special import ndtri

    from rma3c_ray.perturbation import NoisePerturbation

    u = torch.rand(2000, generator=gen(0), dtype=F64)
    env_side = NoisePerturbation(d=1.0, std=0.3, low=-0.5, high=1.0)
    torch_side = NoisePerturber(1.0, torch.ones(1, 1, 2000, dtype=F64), noise_std=0.3, noise_low=-0.5,
                                noise_high=1.0)
    assert env_side.noise == torch_side.noise
    eps_np = env_side.noise.from_uniform(u.numpy(), ndtri, np.clip)
    eps_t = torch_side.noise.from_uniform(u, torch.special.ndtri, torch.clamp)
    np.testing.assert_allclose(eps_t.numpy(), eps_np, rtol=0, atol=1e-14)
    assert eps_np.min() >= -0.5 and eps_np.max() <= 1.0
    with pytest.raises(ValueError, match="low < high"):
        NoisePerturber(1.0, torch.ones(1, 1, 3), noise_low=1.0, noise_high=-1.0)
    # bounds wider than +-1: both samplers project rho onto the ball of radius d (Def. 3.1), the same way
    obs = torch.zeros(1, 1, 2000, dtype=F64)
    wide_np = NoisePerturbation(d=0.5, std=2.0, low=-3.0, high=3.0)
    wide_np.reset(3)
    rho_np = wide_np({"a": obs[0, 0].numpy()}, ["a"])["a"]
    rho_t = NoisePerturber(0.5, torch.ones(1, 1, 2000, dtype=F64), noise_std=2.0, noise_low=-3.0,
                           noise_high=3.0, generator=gen(3))(None, obs)
    for rho in (np.asarray(rho_np), rho_t.numpy()):
        assert np.abs(rho).max() <= 0.5 + 1e-7 and (np.abs(rho) > 0.499).mean() > 0.5  # std 2: mostly clipped


def test_m3ddpg_with_zero_step_sizes_is_maddpg():
    # the variant is one hook each (target_joint_action, actor_value): with eps = 0 both are MADDPG's values
    batch, results = None, []
    for r in (rule("maddpg"), rule("m3ddpg", adv_eps=0.0, adv_eps_s=0.0)):
        nets = small_nets(adversary=False)
        batch = batch or small_batch(nets)
        m = r.round(nets, make_optimizers(nets), batch, generator=gen(4))
        results.append((m, [p.detach().clone() for p in nets.parameters()]))
    (m0, p0), (m1, p1) = results
    assert m0.keys() == m1.keys() and all(m0[k] == pytest.approx(m1[k], abs=1e-12) for k in m0)
    assert all(torch.allclose(a, b, atol=1e-12) for a, b in zip(p0, p1))


def test_the_round_is_reproducible():
    runs = []
    for _ in range(2):
        nets = small_nets()
        opts = make_optimizers(nets)
        m = rule("rma3c", gda_steps=2).round(nets, opts, small_batch(nets), generator=gen(3))
        runs.append((m, [p.detach().clone() for p in nets.parameters()]))
    assert runs[0][0] == runs[1][0]
    assert all(torch.equal(a, b) for a, b in zip(runs[0][1], runs[1][1]))


def _round_on_meta_default(nets, opts, p, rl, perturber=None):
    """A round with the DEFAULT device set to 'meta': a tensor made without naming the nets' device (as
    a GPU learner would get on the CPU) becomes a meta tensor and fails where it meets the CPU nets."""
    with torch.device("meta"):
        return rl.round(nets, opts, p, perturber=perturber, generator=gen(0))


@pytest.mark.parametrize("algorithm,simultaneous,perturb",
                         [(a, s, "none") for a, s in CASES] + [("maddpg", False, "noise"),
                                                               ("m3ddpg", False, "adversary")])
def test_the_round_places_every_tensor_on_the_nets_device(algorithm, simultaneous, perturb):
    # the CPU stand-in for the CUDA tests below: nothing in the round may rely on the default device
    rl = rule(algorithm, gda_steps=2, simultaneous_gda=simultaneous, teams=[0, 0, 1])
    results = []
    for trap in (False, True):
        nets = small_nets(adversary=rl.has_adversary or perturb == "adversary")
        chi = nets.adversaries if perturb == "adversary" else None
        pert = None if perturb == "none" else perturber(perturb, 0.5, nets.obs_mask, gen(5), chi)
        p = prepare_batch(nets, small_batch(nets))  # the batch is the caller's: built outside the trap
        opts = make_optimizers(nets)
        results.append(_round_on_meta_default(nets, opts, p, rl, pert) if trap else
                       rl.round(nets, opts, p, perturber=pert, generator=gen(0)))
    assert results[0] == results[1]  # the trap changes nothing else


def test_the_default_device_trap_catches_a_tensor_made_on_the_default_device(monkeypatch):
    import rma3c_ray.algorithms.core.update as U

    monkeypatch.setattr(U, "gumbel_noise", lambda nets, B, generator: U.sample_uniform((nets.n, B, nets.act_dim),
                                                                                  dtype=nets.dtype))
    nets = small_nets()
    with pytest.raises(RuntimeError, match="meta"):
        _round_on_meta_default(nets, make_optimizers(nets), prepare_batch(nets, small_batch(nets)),
                               rule("rma3c", gda_steps=1))


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
@pytest.mark.parametrize("algorithm,simultaneous", CASES)
def test_cuda_batched_equals_reference(algorithm, simultaneous):
    rl = rule(algorithm, gda_steps=3, simultaneous_gda=simultaneous, teams=[0, 0, 1])
    nets = small_nets(adversary=rl.has_adversary).cuda()
    assert nets.device.type == "cuda"
    ref = ReferenceLearner.from_joint(nets, rl)
    opts = make_optimizers(nets)
    batch = {k: v.cuda() for k, v in small_batch(nets).items()}
    for r in range(2):
        m_ours = rl.round(nets, opts, batch, generator=torch.Generator(device="cuda").manual_seed(r))
        m_ref = ref.update_round(batch, generator=torch.Generator(device="cuda").manual_seed(r))
        for k in m_ours:
            assert m_ours[k] == pytest.approx(m_ref[k], abs=1e-10, rel=1e-8), k
    _compare_params(nets, ref, atol=1e-10)
