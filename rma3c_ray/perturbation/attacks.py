"""The per-state attack suite of ``evaluate --perturb`` (SA-DRL's suite, Zhang et al., "Robust Deep Reinforcement
Learning against Adversarial Perturbations on State Observations", NeurIPS 2020): each attack is a
``TorchPerturber`` on padded true observations (n, B, obs_max) that returns rho inside the admissible box
|rho - o| <= d * budget (``budget`` (n, 1, obs_max): the threat model's per-coordinate scale times the padding
mask, ``envs.threat``). The learned attack, ``best-response``, is an RMA3C adversary trained against the frozen
policy (``orchestration.evaluation``).

- ``random-vertex``: a uniformly random corner of the box (the strongest random noise: every coordinate at +-r);
- ``mad``: maximal action difference, projected gradient ascent on KL(pi(o) || pi(o + delta)) of each agent's
  own actor, from a uniform random start, ``steps`` signed steps of ``step_size`` * d (Madry et al., ICLR 2018);
- ``critic``: the same PGD lowering the policy's own centralized critics, sum over attacked agents i of
  Q_i(o, a_1, .., pi_i(o_i + delta_i), .., a_n), the others' actions clean (actions: the actors' softmax, the
  mean of the Gumbel-softmax they were trained with).

The attacker sees only the state, as the paper's adversary does (Def. 3.1), but it also sees the policy's weights
(a white-box attack): it bounds robustness from the other side of a learned attacker.
"""

from __future__ import annotations

from typing import Callable

import torch

from rma3c_ray.errors import UserError
from rma3c_ray.perturbation.torch_perturber import TorchPerturber

ATTACKS = ("random-vertex", "mad", "critic")
DEFAULT_STEPS = 10
DEFAULT_STEP_SIZE = 0.25  # x d per step: 10 steps cross the box 2.5 times (SA-DDPG's 2.5 eps / K)

Logits = Callable[[torch.Tensor], torch.Tensor]  # padded (n, B, obs_max) -> (n, B, act_dim)
# true obs (n, B, obs_max), one joint action per critic (n, B, n, A) -> Q_i (n, B)
Critic = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]


def linf_pgd_step(delta: torch.Tensor, grad: torch.Tensor, step: float, d: float,
                  mask: torch.Tensor) -> torch.Tensor:
    """One step of projected sign-gradient ascent in the box |delta| <= d * mask (Madry et al., "Towards Deep
    Learning Models Resistant to Adversarial Attacks", ICLR 2018): clamp(delta + step * mask * sign(grad),
    -d * mask, d * mask). ``mask`` is 0/1 for the paper's ball (padding stays 0) or the threat model's
    per-coordinate scale, whose step and radius both scale with it. Shapes as delta."""
    r = d * mask
    return torch.maximum(torch.minimum(delta + step * mask * torch.sign(grad), r), -r)


class RandomVertex(TorchPerturber):
    """rho = o + d * budget * s, s uniform on {-1, +1}^obs_max."""

    mode = "random-vertex"

    def __init__(self, d: float, budget: torch.Tensor, generator: torch.Generator | None = None):
        super().__init__(d, budget)
        self.generator = generator

    def forward(self, nets, obs, target=False, generator=None):
        u = torch.rand(obs.shape, generator=generator or self.generator, dtype=obs.dtype)
        return obs + self.d * self.obs_mask * torch.where(u < 0.5, -1.0, 1.0).to(obs.dtype)


class PGDAttack(TorchPerturber):
    """Per-state PGD in the box; subclasses give the loss the attacker ascends (``objective``)."""

    def __init__(self, d: float, budget: torch.Tensor, actor_logits: Logits, *, steps: int = DEFAULT_STEPS,
                 step_size: float = DEFAULT_STEP_SIZE, generator: torch.Generator | None = None):
        super().__init__(d, budget)
        if not isinstance(steps, int) or isinstance(steps, bool) or steps < 1:
            raise UserError(f"attack steps must be a positive integer, got {steps!r}")
        if not (isinstance(step_size, (int, float)) and 0 < step_size <= 2):
            raise UserError(f"attack step size must be in (0, 2] (a fraction of d), got {step_size!r}")
        self.actor_logits, self.steps, self.step_size, self.generator = actor_logits, steps, float(step_size), generator

    def objective(self, obs: torch.Tensor, seen: torch.Tensor, logp_clean: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    def forward(self, nets, obs, target=False, generator=None):
        if self.d == 0.0:
            return obs
        g = generator or self.generator
        mask = self.obs_mask
        with torch.no_grad():
            logp_clean = torch.log_softmax(self.actor_logits(obs), dim=-1)
        u = torch.rand(obs.shape, generator=g, dtype=obs.dtype)
        delta = (2 * u - 1) * self.d * mask  # random start inside the box
        with torch.enable_grad():
            for _ in range(self.steps):
                delta.requires_grad_(True)
                (grad,) = torch.autograd.grad(self.objective(obs, obs + delta, logp_clean), delta)
                delta = linf_pgd_step(delta.detach(), grad, self.step_size * self.d, self.d, mask)
        return obs + delta.detach()


class MADAttack(PGDAttack):
    """Maximal action difference: ascend sum over agents and states of KL(pi(o) || pi(o + delta))."""

    mode = "mad"

    def objective(self, obs, seen, logp_clean):
        logp = torch.log_softmax(self.actor_logits(seen), dim=-1)
        return (logp_clean.exp() * (logp_clean - logp)).sum()


class CriticAttack(PGDAttack):
    """Lower each attacked agent's own critic through its own perturbation alone: ascend
    -sum_i Q_i(o, a_1, .., pi_i(o_i + delta_i), .., a_n) over the attacked agents (rows of ``budget`` that are not
    all 0), the other agents' actions a_j their clean ones. Per agent, so that in the competitive tasks (ka, pd)
    agent i's perturbation is not also pushed to raise its opponents' Q_j."""

    mode = "critic"

    def __init__(self, d, budget, actor_logits: Logits, critic: Critic, **kw):
        super().__init__(d, budget, actor_logits, **kw)
        self.critic = critic
        self.register_buffer("attacked", (budget.abs().sum(dim=(1, 2)) > 0).to(budget.dtype))

    def objective(self, obs, seen, logp_clean):
        n = obs.shape[0]
        clean = logp_clean.exp()  # (n, B, A), no graph
        own = torch.softmax(self.actor_logits(seen), dim=-1)
        eye = torch.eye(n, dtype=obs.dtype).view(n, 1, n, 1)  # critic i's joint action: agent i's own perturbed
        joint = eye * own.transpose(0, 1).unsqueeze(0) + (1 - eye) * clean.transpose(0, 1).unsqueeze(0)
        q = self.critic(obs, joint)  # (n, B)
        return -(q * self.attacked.unsqueeze(1)).sum()


def make_attack(name: str, d: float, budget: torch.Tensor, *, actor_logits: Logits | None = None,
                critic: Critic | None = None, steps: int = DEFAULT_STEPS, step_size: float = DEFAULT_STEP_SIZE,
                generator: torch.Generator | None = None) -> TorchPerturber:
    """The attack ``name`` (one of ``ATTACKS``); ``critic`` None for ``critic``: a UserError (no critic)."""
    if name == "random-vertex":
        return RandomVertex(d, budget, generator)
    if name not in ATTACKS:
        raise UserError(f"unknown attack {name!r}; choose one of: {', '.join(ATTACKS)}")
    kw = dict(steps=steps, step_size=step_size, generator=generator)
    if name == "mad":
        return MADAttack(d, budget, actor_logits, **kw)
    if critic is None:
        raise UserError("the critic attack needs the policy's centralized critics, which this policy file does not "
                        "hold (policies exported before critics were saved, or MAPPO's shared actor): use mad")
    return CriticAttack(d, budget, actor_logits, critic, **kw)


class EnvSideAttack:
    """An attack as an env-side adversary for ``AdversaryPerturbation`` (MAPPO perturbs inside the env):
    ``deltas(obs, agents)`` pads one env step's observations, runs the attack on them and returns rho - o per
    agent (the wrapper projects it into the same box again)."""

    def __init__(self, attack: TorchPerturber, agents, obs_dims):
        self.attack, self.index, self.obs_dims = attack, {a: i for i, a in enumerate(agents)}, list(obs_dims)

    def deltas(self, obs, agents):
        x = torch.zeros(len(self.obs_dims), 1, max(self.obs_dims))
        for a in agents:
            o = torch.as_tensor(obs[a], dtype=x.dtype).reshape(-1)
            x[self.index[a], 0, :o.numel()] = o
        delta = (self.attack(None, x) - x).detach().numpy()
        return {a: delta[self.index[a], 0, :self.obs_dims[self.index[a]]].reshape(obs[a].shape) for a in agents}

    def __call__(self, agent, obs):
        return self.deltas({agent: obs}, [agent])[agent]
