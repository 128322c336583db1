"""MADDPG config: the paper's hyperparameter table (appendix, "Hyperparameters") as defaults.
M3DDPG and RMA3C configs subclass this one and add only what they need.

Imports go one way: the config names its module, learner and env runner (none of them imports a config);
the algorithm (``maddpg.py``) imports the config, and makes itself the config's default ``algo_class``
(``common.family.FamilyAlgorithm``)."""

from __future__ import annotations

import dataclasses

from ray.rllib.algorithms.algorithm_config import AlgorithmConfig
from ray.rllib.core.rl_module.multi_rl_module import MultiRLModuleSpec
from ray.rllib.core.rl_module.rl_module import RLModuleSpec
from ray.util import log_once

from rma3c_ray.algorithms.common.env_runner import JointEnvRunner
from rma3c_ray.algorithms.common.task_config import TaskSettings
from rma3c_ray.algorithms.core.runtime import bf16_unsupported
from rma3c_ray.algorithms.maddpg.learner import MADDPGTorchLearner
from rma3c_ray.algorithms.maddpg.module import MODULE_ID, module_spec_kwargs
from rma3c_ray.algorithms.maddpg.settings import MADDPGSettings
from rma3c_ray.errors import UserError


class MADDPGConfig(TaskSettings, AlgorithmConfig):
    """MADDPG's RLlib config. Its settings are declared once, in ``SETTINGS_CLASS`` (``settings.MADDPGSettings``:
    default, values and docstring of each; the table in docs/settings.md is made from it); the task and
    perturbation settings are TaskSettings'. ``rule_settings()`` hands the update rule the same dataclass."""

    algo_name = "maddpg"
    has_adversary = False
    SETTINGS_CLASS = MADDPGSettings

    def __init__(self, algo_class=None):
        super().__init__(algo_class=algo_class or self.default_algo())
        self.init_task_settings()
        self.init_algo_settings()
        self.lr = 0.01  # RLlib's generic lr, unused: actor_lr / critic_lr govern
        # sampling: one local env runner with 4 vectorized env copies (task_settings.ResourceFields); remote
        # runners via env_runners()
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

    def rule_settings(self) -> MADDPGSettings:
        """The update rule's config: this config's values of ``SETTINGS_CLASS``, with the budget and teams."""
        values = {f.name: getattr(self, f.name) for f in dataclasses.fields(self.SETTINGS_CLASS)
                  if f.name not in ("d", "teams")}
        return self.SETTINGS_CLASS(**values, d=float(self.d), teams=self.task_info()["teams"])

    def validate(self) -> None:
        log_once(f"{self.algo_class.__name__}_on_new_api_stack")  # new-stack only: RLlib's notice is noise
        super().validate()
        self.validate_task_settings()

        def need(cond, msg):
            if not cond:
                raise UserError(msg)

        self.check_algo_settings()  # each declared setting's own values (settings.MADDPGSettings)
        if self.precision == "bf16" and not self.num_learners:
            # the learner runs in this process: check this machine now (remote learners check their own node)
            why = bf16_unsupported("cuda" if self.num_gpus_per_learner else "cpu")
            need(why is None, f"precision bf16 refused: {why}; use precision fp32")
        b = self.train_batch_size_per_learner
        need(self.buffer_size >= b, f"buffer_size ({self.buffer_size}) must be >= the batch size ({b})")
        need(b <= self.warmup_steps <= self.buffer_size,
             f"warmup_steps ({self.warmup_steps}) must lie between the batch size ({b}) and buffer_size "
             f"({self.buffer_size}); paper: 1024*25")
