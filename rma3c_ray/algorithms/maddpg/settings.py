"""MADDPG's settings, one declaration each (``core.settings``): the paper's hyperparameter table (appendix,
"Hyperparameters") as defaults. The update rule's own (gamma, tau, logits_reg, grad_clip, grad_clip_per) come
from ``core.update.UpdateConfig``; M3DDPG and RMA3C extend this class."""

from __future__ import annotations

from dataclasses import dataclass

from rma3c_ray.algorithms.core.nets import INITS, PRECISIONS
from rma3c_ray.algorithms.core.settings import Integer, Layers, OneOf, Real, setting
from rma3c_ray.algorithms.core.update import UpdateConfig


@dataclass
class MADDPGSettings(UpdateConfig):
    actor_lr: float = setting(0.01, Real(gt=0), "the actors' Adam step size", "paper: 0.01")
    critic_lr: float = setting(0.01, Real(gt=0), "the critics' Adam step size", "paper: 0.01")
    hidden: tuple = setting((64, 64), Layers(), "hidden layer sizes of every actor, critic and adversary (ReLU)",
                            "paper: [64, 64]")
    train_batch_size_per_learner: int = setting(1024, Integer(ge=1), "minibatch rows per update round",
                                                "paper: 1024")
    buffer_size: int = setting(1_000_000, Integer(ge=1), "replay buffer rows (one per env step)", "paper: 1e6")
    warmup_steps: int = setting(1024 * 25, Integer(ge=1), "transitions in the buffer before the first update",
                                "paper: 1024*25")
    train_every: int = setting(100, Integer(ge=1), "env steps per update round", "paper: 100")
    steps_per_iteration: int = setting(1000, Integer(ge=1), "env steps sampled per train() iteration "
                                       "(1000 = 40 episodes)")
    init: str = setting("torch", OneOf(INITS), "torch: nn.Linear's default init; glorot: TF's glorot-uniform "
                        "weights and zero biases, as openai/maddpg and the authors' code")
    precision: str = setting("fp32", OneOf(tuple(PRECISIONS)), "the learner's matmuls; bf16: with fp32 master "
                             "weights and Adam state, on CPUs with native bf16 units or CUDA (docs/bf16.md)")
