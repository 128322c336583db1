"""MADDPG config: the paper's hyperparameter table (appendix, "Hyperparameters") as defaults.
M3DDPG and RMA3C configs subclass this one and add only what they need.

Imports go one way: the config names its module, learner and env runner (none of them imports a config);
the algorithm (``maddpg.py``) imports the config, and makes itself the config's default ``algo_class``
(``common.family.FamilyAlgorithm``)."""

from __future__ import annotations

from ray.rllib.algorithms.algorithm_config import AlgorithmConfig
from ray.rllib.core.rl_module.multi_rl_module import MultiRLModuleSpec
from ray.rllib.core.rl_module.rl_module import RLModuleSpec
from ray.util import log_once

from rma3c_ray.algorithms.common.env_runner import JointEnvRunner
from rma3c_ray.algorithms.common.task_config import TaskSettings
from rma3c_ray.algorithms.core.nets import INITS, PRECISIONS
from rma3c_ray.algorithms.core.runtime import bf16_unsupported
from rma3c_ray.algorithms.core.update import CLIPPERS
from rma3c_ray.algorithms.maddpg.learner import MADDPGTorchLearner
from rma3c_ray.algorithms.maddpg.module import MODULE_ID, module_spec_kwargs
from rma3c_ray.errors import UserError


class MADDPGConfig(TaskSettings, AlgorithmConfig):
    """Every hyperparameter has one documented home here (task and perturbation settings: TaskSettings).

    actor_lr / critic_lr 0.01, gamma 0.95, tau 0.01 (polyak), hidden (64, 64) ReLU, batch 1024
    (``train_batch_size_per_learner``), buffer_size 1e6, warmup_steps 1024*25 transitions before the first
    update, train_every 100 env steps per update round, grad_clip 0.5 (per agent, per network;
    grad_clip_per "tensor" clips each weight and bias on its own, as openai/maddpg and the authors' code do),
    logits_reg 1e-3 (actor logits regulariser), init "torch" (nn.Linear's default; "glorot": TF's glorot-uniform
    weights and zero biases, as openai/maddpg and the authors' code).
    precision "fp32" (the learner's matmuls; "bf16": in bf16 with fp32 master weights and Adam state, on CPUs
    with native bf16 units or CUDA: ``JointNets.set_precision``, docs/bf16.md; env runners stay fp32).
    steps_per_iteration: env steps sampled per ``train()`` iteration (1000 = 40 episodes).
    """

    algo_name = "maddpg"
    has_adversary = False
    SETTINGS = ("actor_lr", "critic_lr", "gamma", "tau", "hidden", "train_batch_size_per_learner", "buffer_size",
                "warmup_steps", "train_every", "grad_clip", "grad_clip_per", "logits_reg", "steps_per_iteration",
                "init", "precision")

    def __init__(self, algo_class=None):
        super().__init__(algo_class=algo_class or self.default_algo())
        self.init_task_settings()
        self.actor_lr = 0.01
        self.critic_lr = 0.01
        self.lr = 0.01  # RLlib's generic lr, unused: actor_lr / critic_lr govern
        self.gamma = 0.95
        self.tau = 0.01
        self.hidden = (64, 64)
        self.train_batch_size_per_learner = 1024
        self.buffer_size = 1_000_000
        self.warmup_steps = 1024 * 25
        self.train_every = 100
        self.grad_clip = 0.5
        self.grad_clip_per = "network"
        self.logits_reg = 1e-3
        self.steps_per_iteration = 1000
        self.init = "torch"
        self.precision = "fp32"
        # sampling: one local env runner with 4 vectorized env copies; remote runners via env_runners()
        self.num_env_runners = 0
        self.num_envs_per_env_runner = 4
        self.restart_failed_env_runners = True
        self.min_time_s_per_iteration = None
        self.min_sample_timesteps_per_iteration = 0
        self.min_train_timesteps_per_iteration = 0
        self.env_runner_cls = JointEnvRunner
        self.merge_env_runner_states = False
        self.broadcast_env_runner_states = False

    def get_default_rl_module_spec(self):
        info = self.task_info()
        spec = RLModuleSpec(**module_spec_kwargs(info["obs_dims"], info["act_dim"], self.hidden,
                                                 self.has_adversary, self.init, self.budget_scale()))
        return MultiRLModuleSpec(rl_module_specs={MODULE_ID: spec})

    def get_multi_rl_module_spec(self, *, env=None, spaces=None, inference_only=False):
        spec = self.get_default_rl_module_spec()
        for s in spec.rl_module_specs.values():
            s.inference_only = inference_only
        return spec

    def get_default_learner_class(self):
        return MADDPGTorchLearner

    def warmup_episodes(self) -> int:
        """Episodes before the replay buffer holds ``warmup_steps`` transitions (one per env step)."""
        return -(-int(self.warmup_steps) // int(self.episode_len))

    def update_kwargs(self) -> dict:
        """Arguments of the learner core's UpdateConfig."""
        return dict(algorithm=self.algo_name, gamma=self.gamma, tau=self.tau, d=self.d,
                    logits_reg=self.logits_reg, grad_clip=self.grad_clip, grad_clip_per=self.grad_clip_per,
                    teams=self.task_info()["teams"])

    def validate(self) -> None:
        log_once(f"{self.algo_class.__name__}_on_new_api_stack")  # new-stack only: RLlib's notice is noise
        super().validate()
        self.validate_task_settings()

        def need(cond, msg):
            if not cond:
                raise UserError(msg)

        def number(v):
            return isinstance(v, (int, float)) and not isinstance(v, bool)

        for name in ("actor_lr", "critic_lr"):
            v = getattr(self, name)
            need(number(v) and 0 < v < float("inf"),
                 f"{name} must be a finite number > 0 (paper: 0.01), got {v!r}")
        need(
            number(self.gamma) and 0.0 <= self.gamma < 1.0, f"gamma must be in [0, 1) (paper: 0.95), got {self.gamma!r}"
        )
        need(number(self.tau) and 0.0 < self.tau <= 1.0, f"tau must be in (0, 1] (paper: 0.01), got {self.tau!r}")
        need(number(self.grad_clip) and 0 < self.grad_clip < float("inf"),
             f"grad_clip must be a finite number > 0 (paper: 0.5), got {self.grad_clip!r}")
        need(isinstance(self.grad_clip_per, str) and self.grad_clip_per in CLIPPERS,
             f"grad_clip_per must be 'network' (each agent's network as a whole) or 'tensor' (each weight and "
             f"bias on its own, as the authors' code), got {self.grad_clip_per!r}")
        need(isinstance(self.init, str) and self.init in INITS,
             f"init must be one of {', '.join(INITS)} (torch: nn.Linear's default; glorot: the authors' TF init), "
             f"got {self.init!r}")
        need(isinstance(self.precision, str) and self.precision in PRECISIONS,
             f"precision must be one of {', '.join(PRECISIONS)} (the learner's matmuls), got {self.precision!r}")
        if self.precision == "bf16" and not self.num_learners:
            # the learner runs in this process: check this machine now (remote learners check their own node)
            why = bf16_unsupported("cuda" if self.num_gpus_per_learner else "cpu")
            need(why is None, f"precision bf16 refused: {why}; use precision fp32")
        need(number(self.logits_reg) and 0 <= self.logits_reg < float("inf"),
             f"logits_reg must be a finite number >= 0 (paper: 1e-3), got {self.logits_reg!r}")
        b = self.train_batch_size_per_learner
        need(
            isinstance(b, int) and not isinstance(b, bool) and b >= 1,
            f"train_batch_size_per_learner must be a positive int (paper: 1024), got {b}",
        )
        need(isinstance(self.buffer_size, int) and self.buffer_size >= b,
             f"buffer_size ({self.buffer_size}) must be an integer >= the batch size ({b})")
        need(isinstance(self.warmup_steps, int) and b <= self.warmup_steps <= self.buffer_size,
             f"warmup_steps ({self.warmup_steps}) must lie between the batch size ({b}) and buffer_size "
             f"({self.buffer_size}); paper: 1024*25")
        need(isinstance(self.train_every, int) and not isinstance(self.train_every, bool) and self.train_every >= 1,
             f"train_every must be a positive integer of env steps (paper: 100), got {self.train_every}")
        need(isinstance(self.steps_per_iteration, int) and not isinstance(self.steps_per_iteration, bool)
             and self.steps_per_iteration >= 1,
             f"steps_per_iteration must be a positive integer, got {self.steps_per_iteration}")
        need(isinstance(self.hidden, (list, tuple)) and len(self.hidden) >= 1
             and all(isinstance(h, int) and not isinstance(h, bool) and h > 0 for h in self.hidden),
             f"hidden must be a list of positive layer sizes (paper: [64, 64]), got {self.hidden}")
