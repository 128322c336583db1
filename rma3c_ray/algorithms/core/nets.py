"""Stacked per-agent networks: n independent MLPs evaluated with one batched matmul per layer.

Every agent owns its own actor, centralized critic and (RMA3C) adversary, exactly as in openai/maddpg and the
authors' "pmaddpg" trainer (docs/algorithms.md, RMA3C networks); nothing is shared between agents. Instead of n small
networks and a
Python loop, the n networks' parameters are stacked along a leading agent dimension and evaluated with
``torch.baddbmm`` on inputs of shape (n, B, in). The agents' parameters stay disjoint, so the gradient of a sum of
per-agent losses is each agent's own gradient, and an element-wise optimizer (Adam) over the stacked tensors is
the same as one optimizer per agent.

Agents may have different observation sizes (keep-away: 8 and 19). Observations are zero-padded to
``obs_max``; padding is exact: agent i's slice is initialised like ``nn.Linear(obs_dims[i], ...)`` with the
padded input rows (and, for the adversary, padded output columns) set to zero; zero inputs contribute nothing,
those weights always receive a zero gradient, and the adversary's padded outputs are masked out.
"""

from __future__ import annotations

import copy
import math
from typing import Sequence

import torch
from torch import nn

from rma3c_ray.perturbation.torch_perturber import perturb_obs

__all__ = ["StackedMLP", "JointNets", "make_sequential", "INITS", "PRECISIONS", "LOWP_LAYERS"]

# "torch": nn.Linear's default; "glorot": TF's glorot_uniform weights and zero biases, the initialisation of
# openai/maddpg and of the authors' RMA3C code (tf.contrib.layers.fully_connected's defaults)
INITS = ("torch", "glorot")

# the learner's precision setting -> the dtype of its networks' matmuls (None: the parameters' own, fp32).
# The parameters, their gradients and the optimizer state stay fp32 either way (the master copy).
PRECISIONS = {"fp32": None, "bf16": torch.bfloat16}
# which layers of each network kind run in the low precision: "hidden" (all but the last layer) or "all".
# Measured on cn's shapes (3 agents, batch 1024, one RMA3C round from the same weights, tests/test_precision.py),
# the relative error of each network's gradient against fp32: actors 0.9%, adversaries 1.6% with every layer in
# bf16 (an fp32 head changes neither); critics 2.3% with an fp32 head, but 32% with a bf16 one once Q is at
# cn's scale (Q near -50, TD errors near 0.3): bf16 keeps 8 significant bits, so Q itself is rounded to steps of
# 0.25 there, as large as the TD errors the critic regresses on. So the critics' heads stay fp32 (in the critic
# step; the policy losses use only Q's gradient, ``update.OwnActionCritic``), every other layer runs in bf16:
# an fp32 head costs casting the (n, B, 64) activations both ways, which made the round 0.76x fp32's time with
# every head in fp32 against 0.64x with none (benchmarks/bench_learner.py --precision fp32,bf16).
LOWP_LAYERS = {"actors": "all", "critics": "hidden", "adversaries": "all"}


def make_sequential(in_dim: int, out_dim: int, hidden: Sequence[int] = (64, 64)) -> nn.Sequential:
    """The plain per-agent network that one slice of a ``StackedMLP`` corresponds to (Linear/ReLU.../Linear)."""
    sizes = [in_dim, *hidden, out_dim]
    layers: list[nn.Module] = []
    for k in range(len(sizes) - 1):
        layers.append(nn.Linear(sizes[k], sizes[k + 1]))
        if k < len(sizes) - 2:
            layers.append(nn.ReLU())
    return nn.Sequential(*layers)


class StackedMLP(nn.Module):
    """n MLPs of identical (padded) shape; layer k has weight (n, in_k, out_k) and bias (n, 1, out_k).

    ``in_dims`` / ``out_dims`` (optional, per agent, <= in_dim / out_dim) give each agent's real sizes: agent i's
    slice is then initialised like ``nn.Linear(in_dims[i], ...)`` (fan-in of the real input) and its padded
    rows/columns are zero.
    """

    def __init__(self, n: int, in_dim: int, out_dim: int, hidden: Sequence[int] = (64, 64), *,
                 in_dims: Sequence[int] | None = None, out_dims: Sequence[int] | None = None,
                 generator: torch.Generator | None = None, device=None, dtype=None, init: str = "torch"):
        super().__init__()
        if init not in INITS:
            raise ValueError(f"init must be one of {INITS}, got {init!r}")
        self.init = init
        self.n, self.in_dim, self.out_dim, self.hidden = int(n), int(in_dim), int(out_dim), tuple(hidden)
        self.in_dims = [int(k) for k in (in_dims if in_dims is not None else [in_dim] * n)]
        self.out_dims = [int(k) for k in (out_dims if out_dims is not None else [out_dim] * n)]
        if len(self.in_dims) != n or len(self.out_dims) != n:
            raise ValueError(f"in_dims/out_dims need one entry per agent ({n})")
        if max(self.in_dims) > in_dim or max(self.out_dims) > out_dim or min(self.in_dims + self.out_dims) < 1:
            raise ValueError("per-agent sizes must lie in [1, padded size]")
        self.sizes = [self.in_dim, *self.hidden, self.out_dim]
        # mixed precision (``JointNets.set_precision``): the matmuls' dtype, or None for the parameters' own
        self.compute_dtype: torch.dtype | None = None
        self.lowp_head = False  # the last layer in compute_dtype too (else in the parameters' dtype)
        kw = dict(device=device, dtype=dtype)
        self.weights = nn.ParameterList(
            [nn.Parameter(torch.zeros(n, self.sizes[k], self.sizes[k + 1], **kw)) for k in range(self.n_layers)])
        self.biases = nn.ParameterList(
            [nn.Parameter(torch.zeros(n, 1, self.sizes[k + 1], **kw)) for k in range(self.n_layers)])
        self.reset_parameters(generator)

    @property
    def n_layers(self) -> int:
        return len(self.sizes) - 1

    def _agent_sizes(self, i: int) -> list[int]:
        return [self.in_dims[i], *self.hidden, self.out_dims[i]]

    @torch.no_grad()
    def reset_parameters(self, generator: torch.Generator | None = None) -> None:
        """Per agent (agent 0 first), per layer: weight then bias, drawn like ``nn.Linear.reset_parameters``
        (kaiming-uniform a=sqrt(5) => U(+-1/sqrt(fan_in)), bias U(+-1/sqrt(fan_in))). With the global RNG and the
        same seed, this draws the same numbers as building ``make_sequential`` n times in a row.
        ``init="glorot"``: weights U(+-sqrt(6 / (fan_in + fan_out))) on the real sizes, biases 0 (TF's default).
        For the adversary that makes the initial |chi(o)| about 3x larger than torch's default, so its tanh
        saturates sooner (docs/algorithms.md)."""
        for p in self.parameters():
            p.zero_()
        for i in range(self.n):
            sz = self._agent_sizes(i)
            for k in range(self.n_layers):
                fan_in, fan_out = sz[k], sz[k + 1]
                w = torch.empty(fan_out, fan_in, dtype=self.weights[k].dtype)  # nn.Linear layout (out, in)
                b = torch.zeros(fan_out, dtype=self.biases[k].dtype)
                if self.init == "glorot":
                    nn.init.xavier_uniform_(w, generator=generator)
                else:
                    nn.init.kaiming_uniform_(w, a=math.sqrt(5), generator=generator)
                    bound = 1.0 / math.sqrt(fan_in)
                    b.uniform_(-bound, bound, generator=generator)
                self.weights[k][i, :fan_in, :fan_out] = w.t().to(self.weights[k].device)
                self.biases[k][i, 0, :fan_out] = b.to(self.biases[k].device)

    def forward(self, x: torch.Tensor, frozen: bool = False) -> torch.Tensor:
        """x: (n, B, in) -> (n, B, out). ``frozen``: the weights are detached, so no gradient is computed for
        them (gradients still flow to x)."""
        return self.forward_from(x, 0, frozen)

    def forward_from(self, x: torch.Tensor, start: int, frozen: bool = False) -> torch.Tensor:
        """Layers ``start``.. only: x is the input of layer ``start`` (after its ReLU). Used when a first
        layer's input is partly constant and its product is computed once (``update.OwnActionCritic``).
        With a ``compute_dtype`` the layers run in it (``layer_dtype``) and the output is in the parameters'
        dtype."""
        last = self.n_layers - 1
        for k in range(start, self.n_layers):
            w, b = self.weights[k], self.biases[k]
            if frozen:
                w, b = w.detach(), b.detach()
            dt = self.layer_dtype(k)
            if dt != w.dtype:  # a differentiable cast: the gradient reaches the fp32 master weights as fp32
                w, b = w.to(dt), b.to(dt)
            x = torch.baddbmm(b, x.to(dt), w)
            if k < last:
                x = x.relu_()  # in place: baddbmm's backward needs its inputs, not its output
        return x.to(self.weights[last].dtype)

    def layer_dtype(self, k: int) -> torch.dtype:
        """The dtype layer k's matmul runs in: ``compute_dtype`` for the hidden layers, and for the last layer
        (the head) too when ``lowp_head``; else the parameters' dtype (the master copy)."""
        if self.compute_dtype is None or (k == self.n_layers - 1 and not self.lowp_head):
            return self.weights[k].dtype
        return self.compute_dtype

    # ---- one agent's slice <-> a plain nn.Sequential (tests, reference implementation, export) -------------
    def agent_state(self, i: int) -> dict[str, torch.Tensor]:
        """Agent i's weights as a state dict of ``make_sequential(in_dims[i], out_dims[i], hidden)``."""
        sz = self._agent_sizes(i)
        out = {}
        for k in range(self.n_layers):
            out[f"{2 * k}.weight"] = self.weights[k][i, :sz[k], :sz[k + 1]].detach().t().clone()
            out[f"{2 * k}.bias"] = self.biases[k][i, 0, :sz[k + 1]].detach().clone()
        return out

    @torch.no_grad()
    def load_agent_state(self, i: int, state: dict[str, torch.Tensor]) -> None:
        """Inverse of ``agent_state``: padded rows/columns are set to zero."""
        sz = self._agent_sizes(i)
        for k in range(self.n_layers):
            w, b = state[f"{2 * k}.weight"], state[f"{2 * k}.bias"]
            if tuple(w.shape) != (sz[k + 1], sz[k]):
                raise ValueError(f"layer {k}: expected weight {(sz[k + 1], sz[k])}, got {tuple(w.shape)}")
            self.weights[k][i].zero_()
            self.biases[k][i].zero_()
            self.weights[k][i, :sz[k], :sz[k + 1]] = w.t()
            self.biases[k][i, 0, :sz[k + 1]] = b

    def to_sequential(self, i: int) -> nn.Sequential:
        net = make_sequential(self.in_dims[i], self.out_dims[i], self.hidden)
        net.to(device=self.weights[0].device, dtype=self.weights[0].dtype)
        net.load_state_dict(self.agent_state(i))
        return net


class JointNets(nn.Module):
    """All networks of one MADDPG / M3DDPG / RMA3C learner, stacked over the n agents.

    actors      pi_i : padded o_i (obs_max)               -> action logits (act_dim)
    critics     Q_i  : [o_1..o_n (true, unpadded), a_1..a_n] -> 1     (centralized, one per agent)
    adversaries chi_i: padded o_i (obs_max)               -> obs_max (tanh-squashed in ``perturb``)
    and target copies of each (requires_grad False, updated by polyak averaging only).
    """

    def __init__(self, obs_dims: Sequence[int], act_dim: int, hidden: Sequence[int] = (64, 64), *,
                 adversary: bool = False, generator: torch.Generator | None = None, device=None, dtype=None,
                 init: str = "torch", budget_scale: Sequence[Sequence[float]] | None = None):
        super().__init__()
        self.obs_dims = [int(k) for k in obs_dims]
        self.n = len(self.obs_dims)
        if self.n < 1 or min(self.obs_dims) < 1 or int(act_dim) < 1:
            raise ValueError(f"need >= 1 agent with positive sizes, got obs_dims={obs_dims}, act_dim={act_dim}")
        self.act_dim = int(act_dim)
        self.hidden = tuple(int(h) for h in hidden)
        self.obs_max = max(self.obs_dims)
        self.obs_total = sum(self.obs_dims)
        self.has_adversary = bool(adversary)
        n, kw = self.n, dict(generator=generator, device=device, dtype=dtype, init=init)
        self.actors = StackedMLP(n, self.obs_max, self.act_dim, self.hidden, in_dims=self.obs_dims, **kw)
        self.critics = StackedMLP(n, self.obs_total + n * self.act_dim, 1, self.hidden, **kw)
        self.adversaries = (StackedMLP(n, self.obs_max, self.obs_max, self.hidden, in_dims=self.obs_dims,
                                       out_dims=self.obs_dims, **kw) if adversary else None)
        self.target_actors = self._target(self.actors)
        self.target_critics = self._target(self.critics)
        self.target_adversaries = self._target(self.adversaries) if adversary else None
        mask = torch.zeros(n, 1, self.obs_max, device=device, dtype=dtype or torch.get_default_dtype())
        for i, k in enumerate(self.obs_dims):
            mask[i, 0, :k] = 1.0
        self.register_buffer("obs_mask", mask)
        # the threat model's per-coordinate radius scale b (``envs.threat``), padding 0: every perturbation (own
        # adversary, w/ N, chi*, the smoothness PGD) moves coordinate j of agent i by at most d * b_ij. Derived
        # from the config, so not part of the state (a policy file of the paper's threat model loads unchanged).
        budget = mask.clone()
        if budget_scale is not None:
            for i, b in enumerate(budget_scale):
                budget[i, 0, :self.obs_dims[i]] = torch.as_tensor(list(b), dtype=budget.dtype)
        self.register_buffer("budget", budget, persistent=False)
        # flat index of every real observation coordinate in the (B, n * obs_max) layout, agent order
        idx = torch.cat([torch.arange(k) + i * self.obs_max for i, k in enumerate(self.obs_dims)])
        self.register_buffer("flat_index", idx.to(device), persistent=False)
        self._all_same = len(set(self.obs_dims)) == 1
        self.precision = "fp32"

    @staticmethod
    def _target(net: StackedMLP) -> StackedMLP:
        t = copy.deepcopy(net)
        t.requires_grad_(False)
        return t

    # ---- layout helpers -----------------------------------------------------------------------------------
    @property
    def device(self) -> torch.device:
        return self.obs_mask.device

    @property
    def dtype(self) -> torch.dtype:
        return self.obs_mask.dtype

    @property
    def input_dtype(self) -> torch.dtype:
        """The dtype the networks' first layers multiply their input in (``set_precision``)."""
        return PRECISIONS[self.precision] or self.dtype

    @property
    def perturbable(self) -> torch.Tensor:
        """1 where the threat model lets the adversary move a coordinate (b > 0), else 0; (n, 1, obs_max)."""
        return (self.budget > 0).to(self.budget.dtype)

    def pad(self, obs_list: Sequence[torch.Tensor]) -> torch.Tensor:
        """Per-agent observations [(B, obs_dims[i])] -> zero-padded (n, B, obs_max)."""
        if len(obs_list) != self.n:
            raise ValueError(f"expected {self.n} observation tensors, got {len(obs_list)}")
        B = obs_list[0].shape[0]
        out = torch.zeros(self.n, B, self.obs_max, device=self.device, dtype=self.dtype)
        for i, o in enumerate(obs_list):  # data preparation, not the update's hot path
            out[i, :, :self.obs_dims[i]] = o
        return out

    def flat_obs(self, obs: torch.Tensor) -> torch.Tensor:
        """Padded (n, B, obs_max) -> (B, sum(obs_dims)): the true observations concatenated in agent order."""
        B = obs.shape[1]
        flat = obs.transpose(0, 1).reshape(B, self.n * self.obs_max)
        return flat if self._all_same else flat.index_select(1, self.flat_index)

    def perturb(self, obs: torch.Tensor, d: float, target: bool = False, frozen: bool = True) -> torch.Tensor:
        """rho_i = o_i + d * tanh(chi_i(o_i)) with the (target) adversaries: ``perturb_obs``, the one formula
        (the tanh keeps rho_i in the admissible L-inf ball of paper Def. 3.1); padded dims stay at zero."""
        if self.adversaries is None:
            raise ValueError("these JointNets were built with adversary=False")
        net = self.target_adversaries if target else self.adversaries
        return perturb_obs(obs, net(obs, frozen=frozen), d, self.budget)

    def critic_input(self, flat_obs: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """flat_obs (B, sum(obs_dims)) and joint actions (n_critics, B, n, A) (or (B, n, A), the same joint
        action for every critic) -> (n, B, sum(obs_dims) + n * A): [o_1..o_n, a_1..a_n] as in openai/maddpg."""
        if actions.dim() == 3:
            actions = actions.unsqueeze(0).expand(self.n, -1, -1, -1)
        nc, B = actions.shape[0], actions.shape[1]
        return torch.cat([flat_obs.unsqueeze(0).expand(nc, -1, -1), actions.reshape(nc, B, -1)], dim=-1)

    def set_precision(self, precision: str) -> None:
        """The matmul dtype of every network and its target copy (``PRECISIONS``; layers per ``LOWP_LAYERS``).
        A learner-side setting: the module's inference on env runners has its own nets and stays fp32."""
        if precision not in PRECISIONS:
            raise ValueError(f"precision must be one of {tuple(PRECISIONS)}, got {precision!r}")
        dt = PRECISIONS[precision]
        for kind, layers in LOWP_LAYERS.items():
            for net in (getattr(self, kind), getattr(self, "target_" + kind)):
                if net is not None:
                    net.compute_dtype, net.lowp_head = dt, dt is not None and layers == "all"
        self.precision = precision

    # ---- parameter groups ----------------------------------------------------------------------------------
    def online_target_pairs(self) -> list[tuple[StackedMLP, StackedMLP]]:
        pairs = [(self.target_actors, self.actors), (self.target_critics, self.critics)]
        if self.adversaries is not None:
            pairs.append((self.target_adversaries, self.adversaries))
        return pairs

    @torch.no_grad()
    def sync_targets(self) -> None:
        """Hard copy online -> target (used once at construction by deepcopy; exposed for checkpoint loads)."""
        for t, s in self.online_target_pairs():
            for pt, ps in zip(t.parameters(), s.parameters()):
                pt.copy_(ps)
