"""MAPPO's settings, one declaration each (``core.settings``): marlbenchmark/on-policy's MPE defaults (Yu et al.
2022, ``train_mpe_spread.sh``), hidden 64 as in the RMA3C paper's table; RLlib's PPO names where the meaning is
the same (the config module's docstring says where the two differ)."""

from __future__ import annotations

from dataclasses import dataclass

from rma3c_ray.algorithms.core.settings import Flag, Integer, Layers, Real, setting


@dataclass
class MAPPOSettings:
    steps_per_iteration: int = setting(3200, Integer(ge=1), "env steps per train(): the on-policy batch (RLlib's "
                                       "train_batch_size_per_learner is derived from it)",
                                       "marlbenchmark: 128 x 25 = 3200")
    actor_lr: float = setting(7e-4, Real(gt=0), "the actor's Adam step size", "marlbenchmark MPE: 7e-4")
    critic_lr: float = setting(7e-4, Real(gt=0), "the value function's Adam step size", "marlbenchmark MPE: 7e-4")
    opti_eps: float = setting(1e-5, Real(gt=0), "Adam eps", "marlbenchmark: 1e-5")
    gamma: float = setting(0.99, Real(ge=0, lt=1), "discount", "marlbenchmark: 0.99")
    lambda_: float = setting(0.95, Real(ge=0, le=1), "GAE lambda", "marlbenchmark: 0.95")
    clip_param: float = setting(0.2, Real(gt=0, finite=False), "PPO ratio clip (inf: none)", "marlbenchmark: 0.2")
    num_epochs: int = setting(10, Integer(ge=1), "epochs per batch", "marlbenchmark ppo_epoch: 10")
    num_mini_batch: int = setting(1, Integer(ge=1), "minibatches per epoch (RLlib's minibatch_size is derived)",
                                  "marlbenchmark MPE: 1")
    entropy_coeff: float = setting(0.01, Real(ge=0), "entropy bonus weight", "marlbenchmark: 0.01")
    grad_clip: float = setting(10.0, Real(gt=0), "max grad norm, per network, global norm", "marlbenchmark: 10")
    vf_loss_coeff: float = setting(1.0, Real(gt=0), "value loss weight", "marlbenchmark value_loss_coef: 1")
    vf_clip_param: float = setting(0.2, Real(gt=0, finite=False), "value clipping range in normalised value "
                                   "units (V - V_old, as marlbenchmark; not RLlib PPO's clip of the squared error)",
                                   "marlbenchmark: 0.2")
    huber_delta: float = setting(10.0, Real(gt=0), "Huber value loss delta", "marlbenchmark: 10")
    use_valuenorm: bool = setting(True, Flag(), "ValueNorm of the value targets (no PopArt)")
    value_norm_beta: float = setting(0.99999, Real(gt=0, lt=1), "ValueNorm's running-mean decay",
                                     "marlbenchmark: 0.99999")
    hidden: tuple = setting((64,), Layers(), "hidden layer sizes of the actor and the value function (ReLU)",
                            "paper: [64]")
    layer_norm: bool = setting(True, Flag(), "LayerNorm on the inputs and after each hidden layer")
