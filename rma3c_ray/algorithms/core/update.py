"""The steps of one learner round of the MADDPG family, batched over the agent dimension (no per-agent loop).

Pure torch. The update rules that compose these steps into a round are classes in the algorithms' folders
(``maddpg/update_rule.py``: critic step, one actor step, polyak; ``m3ddpg/update_rule.py``: the minimax shift of
the joint action, ``adversarial_joint_action``; ``rma3c/update_rule.py``: the GDA loop; ``rma3c/robust.py``: the
robust variants' steps); docs/algorithms.md has the equations. The steps:
  * ``next_joint_action`` + ``critic_step``: Bellman regression of every Q_i on a target built from target
    networks (paper Algorithm 1, "MGD_Optimizer");
  * ``actor_step`` / ``adversary_step`` / ``simultaneous_gda_step``: one policy step of every actor / adversary
    / both at once (Algorithm 1, "GDA_Optimizer");
  * ``polyak_pairs``: the soft update of every target network.
A step gets what varies between algorithms as arguments: the observation the policies see (true, perturbed by
a fixed perturber, or by RMA3C's adversary), the target joint action, the value the actor maximises.

Networks that a step must not train are evaluated with ``frozen=True`` (detached weights): their weight gradients
are never computed and their ``.grad`` stays untouched; gradients still flow through them to the inputs.
All randomness (Gumbel noise) comes from ``generator`` (or the global RNG), one (n, B, A) draw per policy
evaluation, in a fixed order, on the nets' device.

Differences from the authors' sequential per-agent TF code, all deliberate:
  * all agents' critics are updated, then all actors, then all targets (openai/maddpg updates agent by agent, so
    agent i's critic target already sees agents j < i's polyak-updated target actors: an ordering artefact);
  * one Gumbel draw of the next joint action a' is shared by all critics' targets (they draw one per critic; the
    expectation is the same);
  * M3DDPG actor loss uses the shifted (adversarial) actions; their code computes adv_q and then uses plain q.
  * gradients are clipped per agent network (``grad_clip_per="network"``); their ``minimize_and_clip`` clips
    each variable on its own (``grad_clip_per="tensor"`` does that).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Iterable, Mapping, NamedTuple, Optional, Sequence

import torch

from rma3c_ray.perturbation.spec import check_budget
from rma3c_ray.perturbation.torch_perturber import perturb_obs

from .losses import (actor_loss, adversary_loss, clip_grad_norm_per_agent_, clip_grad_norm_per_tensor_,
                     critic_loss, gumbel_softmax, polyak_, replace_own_action, sample_uniform,
                     td_target)
from .nets import JointNets, StackedMLP
from .settings import CheckedSettings, Flag, OneOf, Real, setting

__all__ = ["UpdateConfig", "Perturber", "PreparedBatch", "prepare_batch", "OwnActionCritic", "next_joint_action",
           "critic_step", "actor_step", "adversary_step", "simultaneous_gda_step",
           "gumbel_noise", "zero_grad", "clip_and_step",
           "polyak_pairs", "mean_metrics", "make_optimizers", "grad_reverse", "adversary_diagnostics", "CLIPPERS"]

# UpdateConfig.grad_clip_per -> how a network's gradients are clipped (per agent network, or per tensor slice)
CLIPPERS = {"network": clip_grad_norm_per_agent_, "tensor": clip_grad_norm_per_tensor_}

# perturb(nets, obs (n, B, obs_max), target: bool) -> obs' (n, B, obs_max); called under torch.no_grad()
Perturber = Callable[[JointNets, torch.Tensor, bool], torch.Tensor]
Metrics = dict  # name -> 0-d tensor (a step's output); ``mean_metrics`` turns rows of them into floats


@dataclass
class UpdateConfig(CheckedSettings):
    """The settings every rule of the MADDPG family reads (defaults: the paper's table), declared once here
    (``core.settings``); each algorithm's settings dataclass extends it (``maddpg/settings.py``,
    ``m3ddpg/settings.py``, ``rma3c/settings.py``), and an instance of that dataclass is the config its rule
    runs on. Which algorithm runs is the update rule's class, not a field here."""

    gamma: float = setting(0.95, Real(ge=0, lt=1), "discount", "paper: 0.95")
    tau: float = setting(0.01, Real(gt=0, le=1), "polyak coefficient of every target network", "paper: 0.01")
    logits_reg: float = setting(1e-3, Real(ge=0), "weight of the actors' logits^2 regulariser (openai/maddpg)",
                                "paper: 1e-3")
    grad_clip: Optional[float] = setting(0.5, Real(gt=0, none_ok=True),
                                         "grad-norm clip of every network (None in the rule: off)", "paper: 0.5")
    grad_clip_per: str = setting("network", OneOf(tuple(CLIPPERS)),
                                 "network: clip each agent's network as a whole; tensor: each agent's slice of "
                                 "each weight and bias on its own (openai/maddpg and the authors' code)")
    train_actors: bool = setting(True, Flag(), "false: the actors are frozen and only critics (and adversaries) "
                                 "learn: RMA3C's adversary update against a fixed policy (Prop 4.1: a best response)")
    d: float = setting(1.0, None, "L-inf radius of the perturbation (a task setting: TaskSettings)", user=False)
    teams: Optional[Sequence[int]] = field(default=None)  # team id per agent; None = one team

    def __post_init__(self):
        super().__post_init__()
        check_budget(self.d)  # the one check of d (its message names the budget)


class PreparedBatch(NamedTuple):
    """A batch in the agent-first layout the stacked networks use (computed once per round)."""

    obs: torch.Tensor        # (n, B, obs_max) true observations, zero padded
    flat_obs: torch.Tensor   # (B, sum(obs_dims)) critic input part
    actions: torch.Tensor    # (B, n, A) buffer (soft) actions
    rewards: torch.Tensor    # (n, B, 1)
    next_obs: torch.Tensor   # (n, B, obs_max)
    flat_next: torch.Tensor  # (B, sum(obs_dims))
    dones: torch.Tensor      # (n, B, 1) or (1, B, 1)
    obs_in: torch.Tensor     # obs in the networks' matmul dtype (``JointNets.input_dtype``; obs itself in fp32):
    #                          cast once per round, not at each of the GDA loop's network calls on obs


def prepare_batch(nets: JointNets, batch: Mapping[str, torch.Tensor] | PreparedBatch) -> PreparedBatch:
    """batch dict: obs (B, n, obs_max), actions (B, n, A), rewards (B, n), next_obs (B, n, obs_max),
    dones (B,) or (B, n) float. Tensors are moved to the nets' device/dtype."""
    if isinstance(batch, PreparedBatch):
        return batch
    dev, dt = nets.device, nets.dtype
    get = lambda k: torch.as_tensor(batch[k]).to(device=dev, dtype=dt)  # noqa: E731
    obs, nxt, act, rew, done = get("obs"), get("next_obs"), get("actions"), get("rewards"), get("dones")
    B, n = obs.shape[0], nets.n
    if obs.shape != (B, n, nets.obs_max) or nxt.shape != obs.shape:
        raise ValueError(f"obs/next_obs must be (B, {n}, {nets.obs_max}), got {tuple(obs.shape)}, "
                         f"{tuple(nxt.shape)}")
    if act.shape != (B, n, nets.act_dim):
        raise ValueError(f"actions must be (B, {n}, {nets.act_dim}), got {tuple(act.shape)}")
    if rew.shape != (B, n):
        raise ValueError(f"rewards must be (B, {n}), got {tuple(rew.shape)}")
    if done.shape == (B,):
        done = done.view(1, B, 1)
    elif done.shape == (B, n):
        done = done.t().unsqueeze(-1)
    else:
        raise ValueError(f"dones must be (B,) or (B, {n}), got {tuple(done.shape)}")
    obs_t = (obs.transpose(0, 1) * nets.obs_mask).contiguous()  # padding forced to zero
    nxt_t = (nxt.transpose(0, 1) * nets.obs_mask).contiguous()
    return PreparedBatch(obs_t, nets.flat_obs(obs_t), act, rew.t().unsqueeze(-1), nxt_t, nets.flat_obs(nxt_t),
                         done, obs_t.to(nets.input_dtype))


class OwnActionCritic:
    """Q_i(o, a_i, a_-i from the buffer) as a function of agent i's own action a_i alone, critic frozen.

    The critics' first layer is affine: [o, a_1..a_n] W_0 + b_0 = ([o, a_-i, 0 in slot i] W_0 + b_0) + a_i W_0^(i),
    W_0^(i) = the A rows of W_0 that multiply slot i. The bracket does not change while the critics are frozen
    (the whole GDA phase), so it is computed once; every policy evaluation then multiplies only A columns and
    never builds the (n, B, n, A) joint action. Same function as ``nets.critics(critic_input(o,
    replace_own_action(buffer, a)), frozen=True)`` (tested); fewer FLOPs and memory passes.
    """

    def __init__(self, nets: JointNets, p: PreparedBatch):
        n, A, S, B = nets.n, nets.act_dim, nets.obs_total, p.obs.shape[1]
        critics = nets.critics
        if critics.n_layers < 2:
            raise ValueError("the critics need at least one hidden layer")
        # every frozen weight is cast to its layer's matmul dtype once here, for the whole GDA phase (with a
        # low precision these are copies, not views: the critics do not change in this phase). The head too
        # runs in the low precision here, unlike in the critic step: the policy losses use Q's gradient with
        # respect to the action, not Q's last bits (measured: the same policy gradients either way, nets.py)
        head = critics.compute_dtype or critics.weights[-1].dtype
        dts = [critics.layer_dtype(k) for k in range(critics.n_layers - 1)] + [head]
        cast = [(w.detach().to(dt), b.detach().to(dt)) for dt, w, b in zip(dts, critics.weights, critics.biases)]
        w0, b0 = cast[0]
        with torch.no_grad():
            zero_own = torch.zeros(n, B, A, device=nets.device, dtype=nets.dtype)
            x = nets.critic_input(p.flat_obs, replace_own_action(p.actions, zero_own))
            self.const = torch.baddbmm(b0, x.to(w0.dtype), w0)  # (n, B, H)
        ar = torch.arange(n, device=nets.device)
        self.w_own = w0[:, S:].reshape(n, n, A, w0.shape[-1])[ar, ar]  # (n, A, H): rows of slot i, critic i
        self.rest = cast[1:]  # the later layers (in fp32: detached views sharing the critics' storage)
        self.out_dtype = nets.dtype

    def _hidden(self, a: torch.Tensor) -> torch.Tensor:
        """The last hidden layer's output for agent i's own action a (n, B, A)."""
        h = torch.baddbmm(self.const, a.to(self.w_own.dtype), self.w_own).relu_()
        for w, b in self.rest[:-1]:
            h = torch.baddbmm(b, h.to(w.dtype), w).relu_()
        return h

    def __call__(self, a: torch.Tensor) -> torch.Tensor:
        """a: (n, B, A) agent i's action for critic i -> Q (n, B, 1); gradients flow to a only."""
        w, b = self.rest[-1]
        return torch.baddbmm(b, self._hidden(a).to(w.dtype), w).to(self.out_dtype)

    def batch_mean(self, a: torch.Tensor) -> torch.Tensor:
        """mean_b Q_i(o_b, a_b) -> (n, 1, 1), all the policy losses need. The last critic layer is affine, so
        the batch mean is taken before it: mean_b(h_b W + c) = (mean_b h_b) W + c (exact). Its backward is a
        broadcast view instead of an (n, B, H) outer product."""
        w, b = self.rest[-1]
        h = self._hidden(a).to(w.dtype)
        h_mean = h.sum(dim=1, keepdim=True) / h.shape[1]  # sum: its backward is an expand (no copy)
        return torch.baddbmm(b, h_mean, w).to(self.out_dtype)


def gumbel_noise(nets: JointNets, B: int, generator) -> torch.Tensor:
    return sample_uniform((nets.n, B, nets.act_dim), device=nets.device, dtype=nets.dtype, generator=generator)


def zero_grad(net) -> None:
    for p in net.parameters():  # = opt.zero_grad(set_to_none=True) for an optimizer over net, minus overhead
        p.grad = None


def clip_and_step(opt, net, cfg: UpdateConfig) -> None:
    if cfg.grad_clip is not None:
        CLIPPERS[cfg.grad_clip_per](net.parameters(), cfg.grad_clip)
    opt.step()


# ---- 1. critic ---------------------------------------------------------------------------------------------


@torch.no_grad()
def next_joint_action(nets: JointNets, seen_next: torch.Tensor, generator) -> torch.Tensor:
    """a'_j = GS(pi'_j(seen_next_j)) for every agent, as every critic's joint action (n_critics, B, n, A).
    ``seen_next``: the next observations as the target actors see them (RMA3C: o' + d tanh chi'(o'))."""
    n, B = nets.n, seen_next.shape[1]
    a_next = gumbel_softmax(nets.target_actors(seen_next, frozen=True), gumbel_noise(nets, B, generator))  # (n, B, A)
    return a_next.transpose(0, 1).unsqueeze(0).expand(n, -1, -1, -1)


def critic_step(nets: JointNets, opt, p: PreparedBatch, cfg: UpdateConfig, joint_next: torch.Tensor) -> Metrics:
    """One Bellman step of every critic Q_i: y = r + gamma (1 - done) Q'_i(o', joint_next) (``td_target``),
    loss mean (y - Q_i(o, a))^2 with a the buffer's joint action (paper eq. (62))."""
    with torch.no_grad():
        q_next = nets.target_critics(nets.critic_input(p.flat_next, joint_next), frozen=True)
        y = td_target(p.rewards, p.dones, q_next, cfg.gamma)
    q = nets.critics(nets.critic_input(p.flat_obs, p.actions))
    loss = critic_loss(q, y)
    zero_grad(nets.critics)
    loss.sum().backward()
    clip_and_step(opt, nets.critics, cfg)
    return {"critic_loss": loss.detach().mean(), "q_mean": q.detach().mean(), "target_mean": y.mean()}


# ---- 2. policies -------------------------------------------------------------------------------------------
ActorValue = Callable[[torch.Tensor], torch.Tensor]  # agent i's fresh action (n, B, A) -> Q_i (n, B|1, 1)


def actor_step(nets: JointNets, opt, p: PreparedBatch, cfg: UpdateConfig, o_pi: torch.Tensor, value: ActorValue,
               generator) -> Metrics:
    """One policy step of every actor on ``o_pi`` (what the actors see; no gradient into it): a_i =
    GS(pi_i(o_pi_i)), loss ``actor_loss(value(a), logits)``; ``value`` evaluates the frozen critic (paper
    eq. (61); MADDPG: a_-i from the buffer, M3DDPG: a_-i shifted)."""
    logits = nets.actors(o_pi)
    a = gumbel_softmax(logits, gumbel_noise(nets, o_pi.shape[1], generator))
    q = value(a)
    loss = actor_loss(q, logits, cfg.logits_reg)
    zero_grad(nets.actors)
    loss.sum().backward()
    clip_and_step(opt, nets.actors, cfg)
    return {"actor_loss": loss.detach().mean(), "actor_q_mean": q.detach().mean()}


def adversary_step(nets: JointNets, opt, p: PreparedBatch, cfg: UpdateConfig, own: OwnActionCritic, generator,
                   rho: torch.Tensor | None = None) -> Metrics:
    """One step of every RMA3C adversary chi_i descending mean Q_i(o, GS(pi_i(rho_i)), a_-i from the buffer),
    actor and critic frozen, rho = o + d tanh(chi(o)) with chi live (``rho``: that tensor, already built)."""
    if rho is None:
        rho = nets.perturb(p.obs, cfg.d, target=False, frozen=False)
    a = gumbel_softmax(nets.actors(rho, frozen=True), gumbel_noise(nets, rho.shape[1], generator))
    loss = adversary_loss(own.batch_mean(a))
    zero_grad(nets.adversaries)
    loss.sum().backward()
    clip_and_step(opt, nets.adversaries, cfg)
    return {"adversary_loss": loss.detach().mean()}


class _GradReverse(torch.autograd.Function):
    """Identity forward, negated gradient backward: lets one backward() serve a min player and a max player."""

    @staticmethod
    def forward(ctx, x):
        return x.view_as(x)

    @staticmethod
    def backward(ctx, g):
        return -g


def grad_reverse(x: torch.Tensor) -> torch.Tensor:
    return _GradReverse.apply(x)


def simultaneous_gda_step(nets: JointNets, opts: Mapping, p: PreparedBatch, cfg: UpdateConfig,
                          own: OwnActionCritic, generator) -> Metrics:
    """Simultaneous GDA (paper eq. (64)): both players' gradients at the same (theta_t, phi_t).

    One objective L = -mean Q_i + reg * mean(logits_i^2) (the actor's loss). The perturbation d tanh(chi(o))
    passes through a gradient-reversal node, so a single backward gives the actor dL/dtheta (it descends L) and
    the adversary -dL/dphi (descending that = ascending L). Here the adversary therefore ascends the actor's full
    objective, regulariser included, i.e. it minimises Q - reg * mean(logits^2); the alternating version's
    adversary minimises Q alone. That term is the only difference in the objectives (besides the alternating
    version's adversary seeing the already-updated actor).
    """
    rho = perturb_obs(p.obs, nets.adversaries(p.obs_in), cfg.d, nets.budget, on_delta=grad_reverse)
    logits = nets.actors(rho)
    a = gumbel_softmax(logits, gumbel_noise(nets, rho.shape[1], generator))
    q = own.batch_mean(a)
    loss = actor_loss(q, logits, cfg.logits_reg)
    zero_grad(nets.actors)
    zero_grad(nets.adversaries)
    loss.sum().backward()
    clip_and_step(opts["actor"], nets.actors, cfg)
    clip_and_step(opts["adversary"], nets.adversaries, cfg)
    qm = q.detach().flatten(1).mean(dim=1)
    return {"actor_loss": loss.detach().mean(), "actor_q_mean": qm.mean(), "adversary_loss": qm.mean()}


# ---- 3. targets, metrics -----------------------------------------------------------------------------------
def polyak_pairs(pairs: Iterable[tuple[StackedMLP, StackedMLP]], tau: float) -> None:
    """theta' <- (1 - tau) theta' + tau theta for every (target, online) pair, in one foreach call."""
    pairs = list(pairs)
    polyak_([t for tn, _ in pairs for t in tn.parameters()], [s for _, sn in pairs for s in sn.parameters()], tau)


@torch.no_grad()
def adversary_diagnostics(nets: JointNets, obs: torch.Tensor) -> dict[str, torch.Tensor]:
    """How the adversaries use their budget on a batch of true observations (n, B, obs_max), u = tanh(chi(o)):
    ``adversary_saturation``: fraction of real coordinates with |u| > 0.99 (the tanh is saturated; its gradient
    vanishes, so a saturated adversary learns no more); ``adversary_spread``: the batch std of u, averaged over
    agents and real coordinates (left out for a batch of one). Spread near 0 means the perturbation is a constant
    shift of +-d, which the actor can learn to undo: the training return under such an adversary says nothing
    about robustness."""
    u = torch.tanh(nets.adversaries(obs, frozen=True))
    mask = nets.perturbable  # (n, 1, obs_max): the coordinates the adversary may move
    out = {"adversary_saturation": ((u.abs() > 0.99).to(u.dtype) * mask).sum() / (mask.sum() * obs.shape[1])}
    if obs.shape[1] > 1:
        out["adversary_spread"] = (u.std(dim=1, keepdim=True) * mask).sum() / mask.sum()
    return out


def _floats(m: Mapping[str, torch.Tensor]) -> dict[str, float]:
    keys = list(m)
    vals = torch.stack([m[k].detach().to(torch.float64) for k in keys]).tolist()  # one device sync
    return dict(zip(keys, vals))


def mean_metrics(rows: Iterable[Metrics]) -> dict[str, float]:
    """Each metric averaged over the steps that produced it, as floats (one device sync)."""
    sums: dict[str, list[torch.Tensor]] = {}
    for r in rows:
        for k, v in r.items():
            sums.setdefault(k, []).append(v)
    return _floats({k: torch.stack(v).mean() for k, v in sums.items()})


def make_optimizers(nets: JointNets, lr_actor: float = 0.01, lr_critic: float = 0.01,
                    lr_adversary: float = 1e-3, **adam_kwargs) -> dict:
    """One Adam per network kind over the stacked parameters (Adam is element-wise, so this equals one Adam per
    agent). Adversary lr defaults to the paper's 0.001 (Table 3; the authors' code uses 0.01)."""
    if nets.device.type in ("cpu", "cuda"):
        adam_kwargs.setdefault("fused", True)  # one kernel per step; same update rule
    opts = {"actor": torch.optim.Adam(nets.actors.parameters(), lr=lr_actor, **adam_kwargs),
            "critic": torch.optim.Adam(nets.critics.parameters(), lr=lr_critic, **adam_kwargs)}
    if nets.adversaries is not None:
        opts["adversary"] = torch.optim.Adam(nets.adversaries.parameters(), lr=lr_adversary, **adam_kwargs)
    return opts


