"""One learner update round: the batched core (rma3c_ray.algorithms.core) vs a straightforward per-agent loop,
and vs a FLOP floor.

Paper settings on cooperative navigation (cn): 3 agents, obs 18, 5 actions, batch 1024, 2x64 hidden,
20 GDA steps, one thread. Prints ms per round for

  ours       the algorithm's update rule (``RMA3CUpdate.round`` etc.: stacked networks, no per-agent loop,
             frozen nets without weight gradients)
  reference  ``ReferenceLearner`` below: one nn.Sequential actor/critic/adversary and one Adam per agent, a
             Python loop over agents, the equations of docs/algorithms.md written down literally
             (tests/test_core_math.py checks that it and the rules produce the same losses and parameters)
  floor      the round's matmul FLOPs as the algorithm is written (``round_flops``: 2 m k n per forward matmul,
             plus weight gradients where a network is trained and input gradients where one flows) divided by
             the bmm throughput measured in the same run on (3, 1024, 64) x (3, 64, 64), single thread
  floor'     the same for the FLOPs the rule actually executes (it caches the frozen critic's
             observation part and shares one adversary forward per GDA step, so it does fewer)
  matmuls    a diagnostic, not a target: every matmul call one round makes (recorded with a
             TorchDispatchMode: op, shapes, strides, backward included), each replayed hot at its own shape and
             layout and summed. ours minus this is the time spent outside matmuls or on data that is not in
             cache; this minus floor' is what the round's small or transposed shapes cost against the bmm peak
  overhead   a diagnostic: the same round on a batch of 8 (``--overhead-batch``), where the kernels do almost no
             work, so what remains is the per-op cost (Python, dispatch, autograd, optimizer steps); printed for
             the reference too, and ours split into matmuls + overhead + the rest
  ours bf16  with ``--precision fp32,bf16``: the same round with the learner's ``precision: bf16`` (bf16
             matmuls, fp32 master weights: ``JointNets.set_precision``), from the same weights, interleaved with
             the rest; its floor is floor' at the bmm throughput measured in bf16 in the same run

    python benchmarks/bench_learner.py [--device cuda] [--algorithm rma3c|maddpg|m3ddpg] [--simultaneous]
                                       [--rounds 7] [--batch 1024] [--overhead-batch 8] [--no-malloc-tune]
                                       [--precision fp32,bf16]

CPU timings use thread CPU time and are interleaved (one round of each implementation and one bmm throughput
block per repetition); ratios are per-repetition medians, because the machines here are shared and noisy. By
default the process calls ``tune_malloc()`` (both implementations run in this process and benefit alike).
"""

from __future__ import annotations

import argparse
import collections
import copy
import math
import statistics
import time
from typing import Sequence

import torch
from torch import nn

from rma3c_ray.algorithms.core import (JointNets, UpdateConfig, gumbel_softmax, make_optimizers, make_sequential,
                                       sample_uniform, tune_malloc)
from rma3c_ray.algorithms.core.nets import PRECISIONS
from rma3c_ray.algorithms.m3ddpg.update_rule import M3DDPGUpdate
from rma3c_ray.algorithms.maddpg.update_rule import MADDPGUpdate
from rma3c_ray.algorithms.rma3c.update_rule import RMA3CUpdate

RULES = {r.name: r for r in (MADDPGUpdate, M3DDPGUpdate, RMA3CUpdate)}  # --algorithm -> update rule class


# =============================================================================================================
# Reference implementation: one network per agent and a Python loop over agents (docs/algorithms.md, literally)
# =============================================================================================================
class ReferenceLearner:
    """MADDPG / M3DDPG / RMA3C with per-agent nn.Sequential networks and per-agent Adam optimizers.

    Written independently of the update-rule classes (it is what they are tested against), so it names its
    algorithm and branches on it, as a literal transcription of the three algorithms' equations.

    Written the plain way: every loss is backpropagated with ``loss.backward()`` into whatever it touches (the
    frozen critic/actor accumulate gradients that the next ``zero_grad`` of their own optimizer discards; only the
    intended network's optimizer steps). Gumbel noise: one (n, B, A) uniform draw per policy evaluation phase, in
    the same order as the update rules, agent i using slice i, so both implementations see identical noise.
    """

    def __init__(self, obs_dims: Sequence[int], act_dim: int, cfg: UpdateConfig, algorithm: str = "rma3c",
                 hidden=(64, 64), lr_actor=0.01, lr_critic=0.01, lr_adversary=1e-3, device=None, dtype=None):
        if algorithm not in RULES:
            raise ValueError(f"algorithm must be one of {tuple(RULES)}, got {algorithm!r}")
        self.cfg, self.obs_dims, self.act_dim, self.n = cfg, list(obs_dims), act_dim, len(obs_dims)
        self.algorithm, self.has_adversary = algorithm, algorithm == "rma3c"
        n, S = self.n, sum(obs_dims)
        kw = dict(device=device, dtype=dtype)
        self.actors = [make_sequential(obs_dims[i], act_dim, hidden).to(**kw) for i in range(n)]
        self.critics = [make_sequential(S + n * act_dim, 1, hidden).to(**kw) for i in range(n)]
        self.advs = ([make_sequential(obs_dims[i], obs_dims[i], hidden).to(**kw) for i in range(n)]
                     if self.has_adversary else [])
        self._make_targets()
        self.opt_a = [torch.optim.Adam(m.parameters(), lr=lr_actor) for m in self.actors]
        self.opt_c = [torch.optim.Adam(m.parameters(), lr=lr_critic) for m in self.critics]
        self.opt_x = [torch.optim.Adam(m.parameters(), lr=lr_adversary) for m in self.advs]
        self.device = device
        self.dtype = dtype or torch.get_default_dtype()

    def _make_targets(self):
        def tgt(m):
            t = copy.deepcopy(m)
            t.requires_grad_(False)
            return t
        self.t_actors = [tgt(m) for m in self.actors]
        self.t_critics = [tgt(m) for m in self.critics]
        self.t_advs = [tgt(m) for m in self.advs]

    @classmethod
    def from_joint(cls, nets: JointNets, rule: MADDPGUpdate, **kw) -> "ReferenceLearner":
        """The algorithm and settings of ``rule``, the same initial weights as ``nets`` (online and target)."""
        ref = cls(nets.obs_dims, nets.act_dim, rule.cfg, rule.name, nets.hidden, device=nets.device,
                  dtype=nets.dtype, **kw)
        pairs = [(ref.actors, nets.actors), (ref.t_actors, nets.target_actors), (ref.critics, nets.critics),
                 (ref.t_critics, nets.target_critics)]
        if ref.has_adversary:
            pairs += [(ref.advs, nets.adversaries), (ref.t_advs, nets.target_adversaries)]
        for mods, stacked in pairs:
            for i, m in enumerate(mods):
                m.load_state_dict(stacked.agent_state(i))
        return ref

    # ---- helpers -------------------------------------------------------------------------------------------
    def _split(self, batch):
        dev, dt = self.device, self.dtype
        g = lambda k: torch.as_tensor(batch[k]).to(device=dev, dtype=dt)  # noqa: E731
        obs, nxt = g("obs"), g("next_obs")
        o = [obs[:, i, :self.obs_dims[i]] for i in range(self.n)]
        o2 = [nxt[:, i, :self.obs_dims[i]] for i in range(self.n)]
        acts = [g("actions")[:, j] for j in range(self.n)]
        rew = g("rewards")
        done = g("dones")
        dones = [done if done.dim() == 1 else done[:, i] for i in range(self.n)]
        return o, o2, acts, rew, dones

    def _noise(self, B, generator):
        return sample_uniform((self.n, B, self.act_dim), device=self.device, dtype=self.dtype, generator=generator)

    def _clip(self, module):
        c = self.cfg.grad_clip
        if c is None:
            return
        if self.cfg.grad_clip_per == "network":
            nn.utils.clip_grad_norm_(module.parameters(), c)
        else:  # tf.clip_by_norm on every variable (openai/maddpg's minimize_and_clip)
            for p in module.parameters():
                if p.grad is not None:
                    p.grad.mul_(c / max(p.grad.norm().item(), c))

    def _shift(self, critic, obs_all, acts, i, rates):
        """M3DDPG: a_j += rate_j * normalize(d(-Q_i)/d a_j) for j != i (per sample, action dim)."""
        probe = [a.detach().clone().requires_grad_(True) for a in acts]
        q = critic(torch.cat(obs_all + probe, dim=1))
        grads = torch.autograd.grad(-q.sum(), probe)
        out = []
        for j, (a, gj) in enumerate(zip(acts, grads)):
            if j == i:
                out.append(a)
            else:
                out.append(a + rates[j] * gj / gj.norm(dim=1, keepdim=True).clamp_min(1e-12))
        return out

    def _actor_rates(self, i):
        teams = list(self.cfg.teams) if self.cfg.teams is not None else [0] * self.n
        return [0.0 if j == i else (self.cfg.adv_eps_s if teams[j] == teams[i] else self.cfg.adv_eps)
                for j in range(self.n)]

    # ---- the round -----------------------------------------------------------------------------------------
    def update_round(self, batch, generator=None) -> dict[str, float]:
        cfg, n = self.cfg, self.n
        o, o2, buf, rew, dones = self._split(batch)
        B = o[0].shape[0]
        log: dict[str, list[float]] = {}
        add = lambda k, v: log.setdefault(k, []).append(float(v))  # noqa: E731

        # 1. critics: y = r_i + gamma (1 - done) Q'_i(o', a'),  a'_j = Gumbel(pi'_j(o'_j + d tanh chi'_j(o'_j)))
        u = self._noise(B, generator)
        with torch.no_grad():
            a2 = []
            for j in range(n):
                x = o2[j] + cfg.d * torch.tanh(self.t_advs[j](o2[j])) if self.has_adversary else o2[j]
                a2.append(gumbel_softmax(self.t_actors[j](x), u[j]))
        cl, qm, ym = [], [], []
        for i in range(n):
            acts = list(a2)
            if self.algorithm == "m3ddpg":
                acts = self._shift(self.t_critics[i], o2, acts, i, [cfg.adv_eps] * n)
            with torch.no_grad():
                y = rew[:, i:i + 1] + cfg.gamma * (1 - dones[i].unsqueeze(1)) * self.t_critics[i](
                    torch.cat(o2 + acts, dim=1))
            q = self.critics[i](torch.cat(o + buf, dim=1))
            loss = ((q - y) ** 2).mean()
            self.opt_c[i].zero_grad()
            loss.backward()
            self._clip(self.critics[i])
            self.opt_c[i].step()
            cl.append(loss.item()), qm.append(q.mean().item()), ym.append(y.mean().item())
        add("critic_loss", sum(cl) / n), add("q_mean", sum(qm) / n), add("target_mean", sum(ym) / n)

        # 2. policies
        if not self.has_adversary:
            self._actor_phase(o, buf, B, generator, add)
        else:
            for _ in range(cfg.gda_steps):
                if cfg.simultaneous_gda:
                    self._simultaneous_phase(o, buf, B, generator, add)
                else:
                    self._actor_phase(o, buf, B, generator, add)
                    self._adversary_phase(o, buf, B, generator, add)
            # how the updated adversaries use their budget: saturated coordinates, spread over the batch
            with torch.no_grad():
                us = [torch.tanh(self.advs[i](o[i])) for i in range(n)]
            add("adversary_saturation", sum((u.abs() > 0.99).sum().item() for u in us) / (B * sum(self.obs_dims)))
            if B > 1:
                add("adversary_spread", sum(u.std(dim=0).sum().item() for u in us) / sum(self.obs_dims))

        # 3. targets
        with torch.no_grad():
            groups = [(self.t_actors, self.actors), (self.t_critics, self.critics)]
            if self.has_adversary:
                groups.append((self.t_advs, self.advs))
            for tg, sg in groups:
                for t, s in zip(tg, sg):
                    for pt, ps in zip(t.parameters(), s.parameters()):
                        pt.mul_(1 - cfg.tau).add_(ps, alpha=cfg.tau)
        return {k: sum(v) / len(v) for k, v in log.items()}

    def _actor_phase(self, o, buf, B, generator, add):
        cfg, n = self.cfg, self.n
        u = self._noise(B, generator)
        al, qm = [], []
        for i in range(n):
            with torch.no_grad():
                x = o[i] + cfg.d * torch.tanh(self.advs[i](o[i])) if self.has_adversary else o[i]
            logits = self.actors[i](x)
            acts = list(buf)
            acts[i] = gumbel_softmax(logits, u[i])
            if self.algorithm == "m3ddpg":
                acts = self._shift(self.critics[i], o, acts, i, self._actor_rates(i))
            q = self.critics[i](torch.cat(o + acts, dim=1))
            loss = -q.mean() + cfg.logits_reg * (logits ** 2).mean()
            self.opt_a[i].zero_grad()
            loss.backward()
            self._clip(self.actors[i])
            self.opt_a[i].step()
            al.append(loss.item()), qm.append(q.mean().item())
        add("actor_loss", sum(al) / n), add("actor_q_mean", sum(qm) / n)

    def _adversary_phase(self, o, buf, B, generator, add):
        cfg, n = self.cfg, self.n
        u = self._noise(B, generator)
        xl = []
        for i in range(n):
            rho = o[i] + cfg.d * torch.tanh(self.advs[i](o[i]))
            acts = list(buf)
            acts[i] = gumbel_softmax(self.actors[i](rho), u[i])
            loss = self.critics[i](torch.cat(o + acts, dim=1)).mean()
            self.opt_x[i].zero_grad()
            loss.backward()
            self._clip(self.advs[i])
            self.opt_x[i].step()
            xl.append(loss.item())
        add("adversary_loss", sum(xl) / n)

    def _simultaneous_phase(self, o, buf, B, generator, add):
        """Both players' gradients of L = -mean Q + reg mean(logits^2) at the same point; actor descends L,
        adversary ascends it."""
        cfg, n = self.cfg, self.n
        u = self._noise(B, generator)
        al, qm = [], []
        for i in range(n):
            rho = o[i] + cfg.d * torch.tanh(self.advs[i](o[i]))
            logits = self.actors[i](rho)
            acts = list(buf)
            acts[i] = gumbel_softmax(logits, u[i])
            q = self.critics[i](torch.cat(o + acts, dim=1))
            loss = -q.mean() + cfg.logits_reg * (logits ** 2).mean()
            pa, px = list(self.actors[i].parameters()), list(self.advs[i].parameters())
            grads = torch.autograd.grad(loss, pa + px)
            for p, g in zip(pa, grads[:len(pa)]):
                p.grad = g
            for p, g in zip(px, grads[len(pa):]):
                p.grad = -g
            self._clip(self.actors[i])
            self._clip(self.advs[i])
            self.opt_a[i].step()
            self.opt_x[i].step()
            al.append(loss.item()), qm.append(q.mean().item())
        add("actor_loss", sum(al) / n), add("actor_q_mean", sum(qm) / n), add("adversary_loss", sum(qm) / n)


# =============================================================================================================
# FLOP floor
# =============================================================================================================
def _mlp_flops(B: int, n: int, sizes: Sequence[int], wgrad: bool, bwd: bool, input_grad: bool) -> int:
    """Matmul FLOPs (2 m k n) of one stacked MLP evaluation: forward, plus (bwd) input gradients of every layer
    whose input needs one (layer 0 only if ``input_grad``), plus (wgrad) weight gradients."""
    f = 0
    for k in range(len(sizes) - 1):
        mm = 2 * B * sizes[k] * sizes[k + 1] * n
        f += mm
        if wgrad:
            f += mm
        if bwd and (k > 0 or input_grad):
            f += mm
    return f


def round_flops(rule: MADDPGUpdate, n: int, obs: int, act: int, B: int, hidden=(64, 64),
                executed: bool = False) -> int:
    """Matmul FLOPs of one update round. Frozen weights get no weight gradients, observations no input
    gradients (both as the algorithm needs).

    executed=False: the algorithm as written (docs/algorithms.md): every critic evaluation multiplies the full
    [o, a] input, the actor step and the adversary step each run the adversary forward.
    executed=True: what ``rule.round`` actually computes: during the policy phase the frozen critic's first
    layer is split into a constant part computed once per round and the A own-action columns
    (``OwnActionCritic``), and the alternating actor/adversary steps share one adversary forward.
    """
    h = list(hidden)
    S, J = n * obs, n * act
    actor, critic, adv = [obs, *h, act], [S + J, *h, 1], [obs, *h, obs]
    own = [act, *h, 1]  # the critic as a function of the own action (first layer: A columns only)
    fwd = lambda s: _mlp_flops(B, n, s, False, False, False)  # noqa: E731
    train = lambda s, ig=False: _mlp_flops(B, n, s, True, True, ig)  # noqa: E731
    through = lambda s: _mlp_flops(B, n, s, False, True, True)  # frozen, gradient to its input  # noqa: E731
    # the frozen critic in a policy loss; executed: own-action columns only, last layer on the batch mean (1 row)
    pc = (through(own[:-1]) + _mlp_flops(1, n, own[-2:], False, True, True)) if executed else through(critic)
    cfg, has_adversary = rule.cfg, rule.has_adversary
    m3 = isinstance(rule, M3DDPGUpdate)  # the minimax shift: one more frozen critic pass per critic use
    const = 2 * B * (S + J) * h[0] * n if executed else 0  # the own-action critic's constant, once per round
    # critic step: (target adversary) + target actor + (m3ddpg probe) + target critic forwards, critic trained
    f = (fwd(adv) if has_adversary else 0) + fwd(actor) + (through(critic) if m3 else 0) + fwd(critic)
    f += train(critic)
    if not has_adversary:  # one actor step, adversary-free; m3ddpg: probe + critic on the shifted actions
        fa = train(actor) + (2 * through(critic) if m3 else pc + const)
        return f + fa
    if executed:  # ``adversary_diagnostics``: one forward of the updated adversaries (a metric, not the algorithm)
        f += fwd(adv)
    if cfg.simultaneous_gda:
        return f + const + cfg.gda_steps * (train(adv) + train(actor, ig=True) + pc)
    adv_fwd_in_actor_step = 0 if executed else fwd(adv)
    fa = adv_fwd_in_actor_step + train(actor) + pc
    fx = train(adv) + through(actor) + pc
    return f + const + cfg.gda_steps * (fa + fx)


def bmm_throughput(device, dtype=torch.float32, shape=(3, 1024, 64, 64), reps=200) -> float:
    """FLOP/s of torch.bmm on (n, B, k) x (n, k, m), best of 5 timed blocks (same clock as the rounds)."""
    n, B, k, m = shape
    device = torch.device(device)
    clock = time.perf_counter if device.type == "cuda" else time.thread_time
    a = torch.randn(n, B, k, device=device, dtype=dtype)
    b = torch.randn(n, k, m, device=device, dtype=dtype)
    for _ in range(20):
        torch.bmm(a, b)
    best = float("inf")
    for _ in range(5):
        _sync(device)
        t = clock()
        for _ in range(reps):
            torch.bmm(a, b)
        _sync(device)
        best = min(best, (clock() - t) / reps)
    return 2 * n * B * k * m / best


_MATMULS = ("bmm", "baddbmm", "mm", "addmm")


def record_matmuls(fn) -> "collections.Counter":
    """Run ``fn`` once and count its matmul calls by (op, (shape, stride) of each tensor argument, scalars)."""
    from torch.utils._python_dispatch import TorchDispatchMode

    ops = {getattr(torch.ops.aten, m).default for m in _MATMULS}
    calls: collections.Counter = collections.Counter()

    class _Record(TorchDispatchMode):
        def __torch_dispatch__(self, func, types, args=(), kwargs=None):
            if func in ops:
                sig = tuple((tuple(a.shape), tuple(a.stride())) if isinstance(a, torch.Tensor) else a for a in args)
                calls[(func, sig, tuple(sorted((kwargs or {}).items())))] += 1
            return func(*args, **(kwargs or {}))

    with _Record():
        fn()
    return calls


def recorded_flops(calls) -> int:
    """Matmul FLOPs (2 m k n per product) of calls recorded by ``record_matmuls``."""
    total = 0
    for (func, sig, _), count in calls.items():
        a, b = (sig[1], sig[2]) if func._opname in ("baddbmm", "addmm") else (sig[0], sig[1])
        (*batch, m, k), nn = a[0], b[0][-1]
        total += count * 2 * math.prod(batch) * m * k * nn
    return total


def replay_matmuls(calls, device, dtype=torch.float32, reps=20) -> float:
    """Seconds the recorded matmul calls take when each is replayed hot (same op, shapes, strides), best of 3
    blocks per call signature, summed over calls."""
    device = torch.device(device)
    clock = time.perf_counter if device.type == "cuda" else time.thread_time
    total = 0.0
    for (func, sig, kw), count in calls.items():
        args = []
        for a in sig:
            if isinstance(a, tuple) and len(a) == 2 and isinstance(a[0], tuple):
                t = torch.empty_strided(a[0], a[1], device=device, dtype=dtype)
                # filled through its storage: an expanded (stride 0) operand cannot be written in place
                torch.as_strided(t, (t.untyped_storage().nbytes() // t.element_size(),), (1,)).normal_()
                args.append(t)
            else:
                args.append(a)
        kwargs = dict(kw)
        for _ in range(3):
            func(*args, **kwargs)
        best = float("inf")
        for _ in range(3):
            _sync(device)
            t0 = clock()
            for _ in range(reps):
                func(*args, **kwargs)
            _sync(device)
            best = min(best, (clock() - t0) / reps)
        total += count * best
    return total


def _sync(device):
    if torch.device(device).type == "cuda":
        torch.cuda.synchronize()


def make_batch(n, obs, act, B, device, generator, dtype=torch.float32):
    g = dict(generator=generator, device=device, dtype=dtype)
    a = torch.rand(B, n, act, **g)
    return {"obs": torch.randn(B, n, obs, **g), "actions": a / a.sum(-1, keepdim=True),
            "rewards": torch.randn(B, n, **g), "next_obs": torch.randn(B, n, obs, **g),
            "dones": (torch.rand(B, **g) < 0.04).to(dtype)}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--algorithm", default="rma3c", choices=list(RULES))
    ap.add_argument("--simultaneous", action="store_true", help="RMA3C with simultaneous GDA")
    ap.add_argument("--agents", type=int, default=3)
    ap.add_argument("--obs", type=int, default=18)
    ap.add_argument("--act", type=int, default=5)
    ap.add_argument("--batch", type=int, default=1024)
    ap.add_argument("--gda-steps", type=int, default=20)
    ap.add_argument("--rounds", type=int, default=7, help="timed repetitions (ours, reference, bmm interleaved)")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--no-reference", action="store_true")
    ap.add_argument("--overhead-batch", type=int, default=8,
                    help="batch of the overhead diagnostic (same round on a tiny batch; 0 = skip)")
    ap.add_argument("--no-malloc-tune", action="store_true",
                    help="leave glibc's malloc trimming on (see rma3c_ray.algorithms.core.runtime)")
    ap.add_argument("--precision", default="fp32",
                    help="comma list of learner precisions to time side by side (fp32 first): fp32 or fp32,bf16")
    args = ap.parse_args(argv)
    precisions = args.precision.split(",")
    if (
        precisions[0] != "fp32"
        or any(p not in PRECISIONS for p in precisions)
        or len(set(precisions)) < len(precisions)
    ):
        ap.error(f"--precision: a comma list of {', '.join(PRECISIONS)} starting with fp32, got {args.precision!r}")
    torch.set_num_threads(args.threads)
    tuned = False if args.no_malloc_tune else tune_malloc()
    dev = torch.device(args.device)
    n, obs, act, B = args.agents, args.obs, args.act, args.batch
    rule = RULES[args.algorithm](gda_steps=args.gda_steps, simultaneous_gda=args.simultaneous)
    cfg = rule.cfg
    gen = torch.Generator(device=dev).manual_seed(0)
    nets = JointNets([obs] * n, act, adversary=rule.has_adversary, device=dev,
                     generator=torch.Generator().manual_seed(0))
    opts = make_optimizers(nets)
    ref = None if args.no_reference else ReferenceLearner.from_joint(nets, rule)
    batch = make_batch(n, obs, act, B, dev, gen)

    # CPU: thread CPU time (the machines here are shared: wall time also counts the time other processes hold
    # the core; with one intra-op thread all the work runs on this thread). CUDA: wall time after a sync.
    clock = time.perf_counter if dev.type == "cuda" else time.thread_time

    def time_one(fn):
        _sync(dev)
        t = clock()
        fn()
        _sync(dev)
        return clock() - t

    ours_fn = lambda: rule.round(nets, opts, batch, generator=gen)  # noqa: E731
    # the other precisions: copies of the same initial weights, each with its own optimizers
    lowp = {}
    for prec in precisions[1:]:
        l_nets = copy.deepcopy(nets)
        l_nets.set_precision(prec)
        l_opts = make_optimizers(l_nets)
        lowp[prec] = (lambda l_nets=l_nets, l_opts=l_opts: rule.round(l_nets, l_opts, batch, generator=gen))
    ref_fn = (lambda: ref.update_round(batch, generator=gen)) if ref else None  # noqa: E731
    # overhead diagnostic: the same round on a tiny batch, on copies (the timed learners are left alone); its
    # kernels do almost no work, so its time is the per-op cost: Python, dispatch, autograd, optimizer steps
    small_fns = []
    if args.overhead_batch > 0:
        s_nets = copy.deepcopy(nets)
        s_opts = make_optimizers(s_nets)
        s_batch = make_batch(n, obs, act, args.overhead_batch, dev, gen)
        small_fns.append(lambda: rule.round(s_nets, s_opts, s_batch, generator=gen))
        if ref:
            s_ref = ReferenceLearner.from_joint(s_nets, rule)
            small_fns.append(lambda: s_ref.update_round(s_batch, generator=gen))
    flops = round_flops(rule, n, obs, act, B, nets.hidden)
    flops_x = round_flops(rule, n, obs, act, B, nets.hidden, executed=True)
    for _ in range(2):  # warm-up
        ours_fn()
        for fn in lowp.values():
            fn()
        if ref_fn:
            ref_fn()
        for fn in small_fns:
            fn()
    # interleaved repetitions: one round of each and one bmm throughput block, so that each ratio compares
    # measurements taken under the same load
    calls = record_matmuls(ours_fn)
    t_ours, t_ref, thr, t_mm = [], [], [], []
    t_small = [[] for _ in small_fns]
    t_lowp = {prec: [] for prec in lowp}
    thr_lowp = {prec: [] for prec in lowp}
    for _ in range(args.rounds):
        t_ours.append(time_one(ours_fn))
        for prec, fn in lowp.items():
            t_lowp[prec].append(time_one(fn))
            thr_lowp[prec].append(bmm_throughput(dev, PRECISIONS[prec], shape=(n, B, 64, 64), reps=50))
        if ref_fn:
            t_ref.append(time_one(ref_fn))
        thr.append(bmm_throughput(dev, shape=(n, B, 64, 64), reps=50))
        t_mm.append(replay_matmuls(calls, dev, reps=5))
        for fn, ts in zip(small_fns, t_small):
            ts.append(time_one(fn))
    med = statistics.median
    ms = lambda t: 1e3 * med(t)  # noqa: E731
    floor = [1e3 * flops / x for x in thr]
    floor_x = [1e3 * flops_x / x for x in thr]
    name = rule.name + (" (simultaneous GDA)" if cfg.simultaneous_gda else "")
    print(f"{name} update round: {n} agents, obs {obs}, act {act}, batch {B}, hidden 2x64"
          f"{f', {cfg.gda_steps} GDA steps' if rule.has_adversary else ''}; device {dev}, "
          f"{torch.get_num_threads()} thread(s), malloc tuned: {tuned}; median of {args.rounds} interleaved "
          f"repetitions ({'wall' if dev.type == 'cuda' else 'thread CPU'} time)")
    print(f"  matmul FLOPs per round: {flops / 1e9:.3f} GFLOP as written, {flops_x / 1e9:.3f} GFLOP as executed "
          f"by ours;  bmm throughput {med(thr) / 1e9:.1f} GFLOP/s on ({n}, {B}, 64) x ({n}, 64, 64)")
    spread = lambda t: f"(min {1e3 * min(t):.2f}, max {1e3 * max(t):.2f})"  # noqa: E731
    print(f"  ours       {ms(t_ours):9.2f} ms / round  {spread(t_ours)}")
    if t_ref:
        print(f"  reference  {ms(t_ref):9.2f} ms / round  {spread(t_ref)}")
    print(f"  floor      {med(floor):9.2f} ms / round  (algorithm FLOPs / bmm throughput)")
    print(f"  floor'     {med(floor_x):9.2f} ms / round  (FLOPs ours executes / bmm throughput)")
    print(f"  matmuls    {ms(t_mm):9.2f} ms / round  ({sum(calls.values())} matmul calls of {len(calls)} "
          f"signatures, {recorded_flops(calls) / 1e9:.3f} GFLOP, each replayed hot at its own shape and layout)")
    if t_ref:
        r = [b / a for a, b in zip(t_ours, t_ref)]
        print(f"  reference / ours = {med(r):.2f}   (target >= 2; per-repetition median, range "
              f"{min(r):.2f}-{max(r):.2f})")
    f1 = [1e3 * a / f for a, f in zip(t_ours, floor)]
    f2 = [1e3 * a / f for a, f in zip(t_ours, floor_x)]
    print(f"  ours / floor     = {med(f1):.2f}   (target <= 1.5; range {min(f1):.2f}-{max(f1):.2f});  "
          f"ours / floor' = {med(f2):.2f}")
    f3 = [a / m for a, m in zip(t_ours, t_mm)]
    f4 = [m / (1e-3 * f) for m, f in zip(t_mm, floor_x)]
    print(f"  ours / matmuls   = {med(f3):.2f}   (the rest: elementwise work, autograd, data out of cache);  "
          f"matmuls / floor' = {med(f4):.2f}   (shape and layout cost)")
    for prec, ts in t_lowp.items():
        r = [b / a for a, b in zip(t_ours, ts)]
        lfloor = [1e3 * flops_x / x for x in thr_lowp[prec]]
        print(f"  ours {prec}  {ms(ts):9.2f} ms / round  {spread(ts)};  {prec} / fp32 = {med(r):.2f}   (target <= 0.6; "
              f"range {min(r):.2f}-{max(r):.2f})")
        print(f"  floor {prec} {med(lfloor):9.2f} ms / round  (FLOPs ours executes / {prec} bmm throughput "
              f"{med(thr_lowp[prec]) / 1e9:.1f} GFLOP/s);  ours {prec} / its floor = "
              f"{med([1e3 * a / f for a, f in zip(ts, lfloor)]):.2f}")
        if t_ref:
            rr = [b / a for a, b in zip(ts, t_ref)]
            print(f"  reference / ours {prec} = {med(rr):.2f}")
    if t_small:
        rest = [a - m - s for a, m, s in zip(t_ours, t_mm, t_small[0])]
        print(f"  overhead   {ms(t_small[0]):9.2f} ms / round  (ours on a batch of {args.overhead_batch}: per-op cost, "
              f"kernels nearly idle)" + (f";  reference on the same batch {ms(t_small[1]):.2f} ms" if ref else ""))
        print(f"  split of ours: matmuls {ms(t_mm):.1f} + per-op overhead {ms(t_small[0]):.1f} + the rest "
              f"(elementwise kernels, cache misses) {ms(rest):.1f} ms")


if __name__ == "__main__":
    main()
