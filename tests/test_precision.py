"""The learner's bf16 precision (issue #17): bf16 matmuls with fp32 master weights and optimizer state.

What is checked: the hardware check (a pure function of /proc/cpuinfo's text), the mechanics (fp32 parameters,
gradients, Adam state and outputs; env runners untouched), one update round of every rule against fp32 from
the same weights and noise within a stated tolerance, and the config setting over the registry (accepted where
the machine has bf16 units, refused in one line where it has not or where the algorithm has no such setting).
Learning parity is an experiment, not a test: sweeps/bf16_parity.yaml, docs/bf16.md.
"""

from __future__ import annotations

import copy

import pytest
import torch

from rma3c_ray.algorithms import ALGORITHMS
from rma3c_ray.algorithms.core import JointNets, UpdateConfig, bf16_unsupported, make_optimizers
from rma3c_ray.algorithms.core.runtime import cpu_has_bf16
from rma3c_ray.algorithms.m3ddpg.update_rule import M3DDPGUpdate
from rma3c_ray.algorithms.maddpg.update_rule import MADDPGUpdate
from rma3c_ray.algorithms.rma3c.robust import RobustRMA3CUpdate
from rma3c_ray.algorithms.rma3c.update_rule import RMA3CUpdate
from rma3c_ray.errors import UserError

KINDS = ("actors", "critics", "adversaries")
# the relative L2 error of each network's gradient in one round, bf16 against fp32 (measured on cn's shapes,
# 3 agents, batch 1024: actors 0.9%, critics 2.3%, adversaries 1.6%); 5%: twice the largest, far below the
# minibatch noise of the gradient itself
GRAD_RTOL = 0.05
RULES = {
    "maddpg": (MADDPGUpdate, {}),
    "m3ddpg": (M3DDPGUpdate, {}),
    "rma3c": (RMA3CUpdate, {"gda_steps": 2}),
    "rma3c-simultaneous": (RMA3CUpdate, {"gda_steps": 2, "simultaneous_gda": True}),
    "rma3c-robust": (RobustRMA3CUpdate, {"gda_steps": 2, "clean_anchor": 0.5, "smooth_weight": 5.0,
                                         "smooth_pgd_steps": 2, "saturation_weight": 0.1}),
}


def cn_batch(B=1024, seed=100, n=3, obs=18, act=5, q_scale=0.0):
    """A minibatch of cn's shapes. ``q_scale``: rewards and no episode ends such that the TD target is near
    ``q_scale`` for nets whose critics output q_scale (``cn_nets(q_scale=...)``), with TD errors near 0.3."""
    g = torch.Generator().manual_seed(seed)
    a = torch.rand(B, n, act, generator=g)
    out = {"obs": torch.randn(B, n, obs, generator=g), "actions": a / a.sum(-1, keepdim=True),
           "rewards": torch.randn(B, n, generator=g), "next_obs": torch.randn(B, n, obs, generator=g),
           "dones": (torch.rand(B, generator=g) < 0.04).float()}
    if q_scale:
        out["rewards"] = 0.3 * out["rewards"] + (1 - UpdateConfig().gamma) * q_scale
        out["dones"] = torch.zeros_like(out["dones"])
    return out


def cn_nets(adversary=True, q_scale=0.0):
    """cn's networks; ``q_scale``: every critic's (and target critic's) output moved to about q_scale, as Q is
    on cn once trained (returns of -20 to -60 per agent)."""
    nets = JointNets([18] * 3, 5, adversary=adversary, generator=torch.Generator().manual_seed(0))
    with torch.no_grad():
        for net in (nets.critics, nets.target_critics):
            net.biases[-1].add_(q_scale)
    return nets


def critic_grad_error(rule, q_scale: float, lowp_head: bool) -> float:
    """Relative error of the critics' gradient in one round, bf16 against fp32 (learning rates 0)."""
    base = cn_nets(adversary=rule.has_adversary, q_scale=q_scale)
    grads = []
    for prec in ("fp32", "bf16"):
        nets = copy.deepcopy(base)
        nets.set_precision(prec)
        if prec == "bf16":
            for net in (nets.critics, nets.target_critics):
                net.lowp_head = lowp_head
        rule.round(nets, make_optimizers(nets, 0.0, 0.0, 0.0), cn_batch(q_scale=q_scale),
                   generator=torch.Generator().manual_seed(1))
        grads.append(torch.cat([p.grad.flatten() for p in nets.critics.parameters()]))
    return ((grads[1] - grads[0]).norm() / grads[0].norm()).item()


# ---- the hardware check --------------------------------------------------------------------------------------
def _cpuinfo(*flag_sets):
    return "".join(f"processor\t: {i}\nmodel name\t: X\nflags\t\t: {' '.join(f)}\n\n" for i, f in enumerate(flag_sets))


@pytest.mark.unit
def test_bf16_needs_native_units_on_every_cpu():
    avx2 = ("fpu", "sse2", "avx2", "fma")
    assert cpu_has_bf16(_cpuinfo(avx2 + ("avx512f", "avx512_bf16"), avx2 + ("avx512f", "avx512_bf16")))
    assert cpu_has_bf16(_cpuinfo(avx2 + ("amx_bf16", "amx_tile")))
    assert not cpu_has_bf16(_cpuinfo(avx2))
    assert not cpu_has_bf16(_cpuinfo(avx2 + ("avx512f", "avx512bw")))  # AVX-512 without BF16 emulates it
    assert not cpu_has_bf16(_cpuinfo(avx2 + ("avx512_bf16",), avx2))  # one core without: refused
    assert cpu_has_bf16("processor\t: 0\nFeatures\t: fp asimd sve bf16 svebf16 i8mm\n")  # aarch64 (Graviton3)
    assert not cpu_has_bf16("processor\t: 0\nFeatures\t: fp asimd evtstrm aes crc32\n")
    assert not cpu_has_bf16("")
    assert not cpu_has_bf16("flags : avx512_bf16x\n")  # whole flags only


@pytest.mark.unit
def test_bf16_unsupported_names_the_reason_for_other_devices():
    assert "only supported on cpu and cuda" in bf16_unsupported("meta")
    if not torch.cuda.is_available():
        assert "CUDA" in bf16_unsupported("cuda")


# ---- the mechanics -------------------------------------------------------------------------------------------
@pytest.mark.unit
def test_bf16_nets_keep_fp32_parameters_gradients_and_adam_state():
    nets = cn_nets()
    nets.set_precision("bf16")
    assert nets.precision == "bf16"
    for kind in KINDS:
        for net in (getattr(nets, kind), getattr(nets, "target_" + kind)):
            assert net.compute_dtype == torch.bfloat16
    opts = make_optimizers(nets)
    RMA3CUpdate(gda_steps=2).round(nets, opts, cn_batch(), generator=torch.Generator().manual_seed(1))
    for p in nets.parameters():
        assert p.dtype == torch.float32
        assert p.grad is None or p.grad.dtype == torch.float32
    for opt in opts.values():
        for state in opt.state.values():
            assert state["exp_avg"].dtype == state["exp_avg_sq"].dtype == torch.float32
    # the output is in the parameters' dtype, and close to fp32's forward of the same weights
    x = cn_batch()["obs"].transpose(0, 1).contiguous()
    out = nets.actors(x)
    ref = copy.deepcopy(nets)
    ref.set_precision("fp32")
    exact = ref.actors(x)
    assert out.dtype == torch.float32 and ref.actors.compute_dtype is None
    assert ((out - exact).norm() / exact.norm()).item() < 0.02
    assert not torch.equal(out, exact)  # bf16 matmuls did run
    with pytest.raises(ValueError, match="precision must be one of"):
        nets.set_precision("fp16")


@pytest.mark.unit
@pytest.mark.parametrize("name", list(RULES))
def test_one_round_in_bf16_is_fp32s_within_the_stated_tolerance(name):
    """Same weights, batch and Gumbel noise; learning rates 0, so each network's gradient of the round's last
    step of it is taken at the same weights in both precisions. Adam, clipping and polyak then run in fp32 on
    fp32 gradients in both, so the gradients are where bf16 can differ. Also the round's metrics."""
    cls, settings = RULES[name]
    rule = cls(**settings)
    base = cn_nets(adversary=rule.has_adversary)
    out = {}
    for prec in ("fp32", "bf16"):
        nets = copy.deepcopy(base)
        nets.set_precision(prec)
        metrics = rule.round(nets, make_optimizers(nets, 0.0, 0.0, 0.0), cn_batch(),
                             generator=torch.Generator().manual_seed(1))
        out[prec] = nets, metrics
    checked = 0
    for kind in KINDS:
        if getattr(base, kind) is None:
            continue
        g32 = torch.cat([p.grad.flatten() for p in getattr(out["fp32"][0], kind).parameters()])
        g16 = torch.cat([p.grad.flatten() for p in getattr(out["bf16"][0], kind).parameters()])
        assert g16.dtype == torch.float32 and g32.norm() > 0
        rel = ((g16 - g32).norm() / g32.norm()).item()
        assert 0 < rel < GRAD_RTOL, (kind, rel)
        checked += 1
    assert checked == (3 if rule.has_adversary else 2)
    m32, m16 = out["fp32"][1], out["bf16"][1]
    assert m32.keys() == m16.keys()
    for k in m32:
        assert m16[k] == pytest.approx(m32[k], rel=0.02, abs=2e-3), k


@pytest.mark.unit
@pytest.mark.parametrize("name", ["maddpg", "rma3c"])
def test_the_critic_step_keeps_q_at_fp32_resolution_at_cns_scale(name):
    """Why the critics' heads stay fp32 (nets.LOWP_LAYERS): with Q near -50, bf16 rounds Q to steps of 0.25,
    as large as the TD errors (about 0.3), and the critic's gradient is then mostly rounding."""
    cls, settings = RULES[name]
    rule = cls(**settings)
    shipped = cn_nets()
    shipped.set_precision("bf16")
    assert not shipped.critics.lowp_head and not shipped.target_critics.lowp_head and shipped.actors.lowp_head
    assert critic_grad_error(rule, -50.0, lowp_head=False) < GRAD_RTOL  # the setting as shipped: 2.3%
    assert critic_grad_error(rule, -50.0, lowp_head=True) > 0.15  # a bf16 head: about 32%


@pytest.mark.unit
def test_the_own_action_critic_in_bf16_is_the_critic_in_bf16():
    """OwnActionCritic casts the frozen critic once per round: the same function as the bf16 critic itself."""
    from rma3c_ray.algorithms.core import OwnActionCritic, prepare_batch, replace_own_action

    nets = cn_nets()
    nets.set_precision("bf16")
    p = prepare_batch(nets, cn_batch(B=256))
    own = OwnActionCritic(nets, p)
    a = torch.softmax(torch.randn(3, 256, 5, generator=torch.Generator().manual_seed(3)), -1)
    full = nets.critics(nets.critic_input(p.flat_obs, replace_own_action(p.actions, a)), frozen=True)
    q = own(a)
    assert q.dtype == torch.float32
    fp32 = copy.deepcopy(nets)
    fp32.set_precision("fp32")
    exact = OwnActionCritic(fp32, prepare_batch(fp32, cn_batch(B=256)))(a)
    assert not torch.equal(q, exact) and ((q - exact).norm() / exact.norm()).item() < 0.02  # bf16 did run
    # the two split the first layer's sum differently, so they agree to bf16's precision, not bitwise
    assert ((q - full).norm() / full.norm()).item() < 0.02
    assert own.batch_mean(a).flatten() == pytest.approx(q.mean(dim=1).flatten(), rel=0.02, abs=1e-3)


# ---- the config setting, over the registry ---------------------------------------------------------------
@pytest.mark.integration
@pytest.mark.parametrize("algo", list(ALGORITHMS))
def test_precision_setting_over_the_registry(algo, ray_local):
    from conftest import tiny_config

    spec = ALGORITHMS[algo]
    if "bf16" not in spec.precisions:
        with pytest.raises(UserError, match="precision"):
            tiny_config(algo, precision="bf16")
        return
    with pytest.raises(UserError, match="precision must be one of fp32, bf16"):
        tiny_config(algo, precision="fp16").validate()
    why = bf16_unsupported()
    if why is not None:  # this machine: refused in one line, before anything is built
        with pytest.raises(UserError, match="precision bf16 refused: this CPU has no native bf16 units"):
            tiny_config(algo, precision="bf16").validate()
        return
    algo_obj = tiny_config(algo, precision="bf16").build_algo()
    try:
        for _ in range(3):
            result = algo_obj.train()
        assert result["family"]["updates_lifetime"] > 0
        from rma3c_ray.algorithms.maddpg.module import MODULE_ID

        learner_nets = algo_obj.learner_group._learner.module[MODULE_ID].nets
        runner = algo_obj.env_runner.module
        runner_nets = getattr(runner, "nets", None) or runner[MODULE_ID].nets
        assert learner_nets.precision == "bf16" and learner_nets.critics.compute_dtype == torch.bfloat16
        assert runner_nets.precision == "fp32" and runner_nets.actors.compute_dtype is None  # inference stays fp32
        assert all(p.dtype == torch.float32 for p in learner_nets.parameters())
    finally:
        algo_obj.stop()


@pytest.mark.unit
@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
@pytest.mark.parametrize("name", ["maddpg", "rma3c"])
def test_cuda_bf16_round_is_fp32s_within_the_stated_tolerance(name):
    """The same setting on a GPU learner: bf16 matmuls on CUDA, fp32 master weights (untested without a GPU)."""
    if bf16_unsupported("cuda") is not None:
        pytest.skip(bf16_unsupported("cuda"))
    cls, settings = RULES[name]
    rule = cls(**settings)
    base = cn_nets(adversary=rule.has_adversary).cuda()
    grads = {}
    for prec in ("fp32", "bf16"):
        nets = copy.deepcopy(base)
        nets.set_precision(prec)
        batch = {k: v.cuda() for k, v in cn_batch().items()}
        rule.round(nets, make_optimizers(nets, 0.0, 0.0, 0.0), batch,
                   generator=torch.Generator(device="cuda").manual_seed(1))
        grads[prec] = {k: torch.cat([p.grad.flatten() for p in getattr(nets, k).parameters()])
                       for k in KINDS if getattr(nets, k) is not None}
    for kind, g32 in grads["fp32"].items():
        assert ((grads["bf16"][kind] - g32).norm() / g32.norm()).item() < GRAD_RTOL, kind
