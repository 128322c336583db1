"""MAPPO config: RLlib's PPOConfig with marlbenchmark/on-policy's MPE defaults (Yu et al. 2022; the script
``train_mpe_spread.sh``: ``--n_rollout_threads 128 --episode_length 25 --num_mini_batch 1 --ppo_epoch 10
--use_ReLU --gain 0.01 --lr 7e-4 --critic_lr 7e-4``, everything else its config.py default), hidden 64 as in the
RMA3C paper's hyperparameter table.

Followed from marlbenchmark: shared actor (``share_policy``), centralized V on the concatenated observations
(``use_centralized_V``; here the TRUE ones), GAE, ValueNorm (``use_valuenorm``, beta 0.99999, no PopArt), Huber
value loss (``huber_delta`` 10) with value clipping (by ``clip_param`` 0.2), advantage standardisation over the
batch, separate actor / critic Adam (eps 1e-5, no weight decay), per-network grad-norm clip 10, LayerNorm on the
inputs and after each hidden layer, orthogonal init, output gain 0.01, discrete actions (Discrete(5) on MPE).
Deliberate differences (each documented where it is implemented):
- MLP policy (marlbenchmark's "mappo", ``use_recurrent_policy`` off), not its recurrent "rmappo".
- ``hidden`` (64,) is one hidden layer, per the paper table and this project's config; marlbenchmark's MLPBase
  with ``layer_N`` 1 has two (fc1 + one fc2): set ``hidden=[64, 64]`` for that.
- Textbook Huber loss (marlbenchmark's ``huber_loss`` is 0 for errors below -delta, see ``losses.huber``).
- The value input is the agents' TRUE observations even when the actor's are perturbed (the paper's baselines
  keep a critic on the true state; marlbenchmark has no perturbation).
Episode ends: the 25-step limit ends an episode WITHOUT bootstrap, as marlbenchmark's MPE env does (done=True at
the limit, mask 0). This is also what RLlib hands the learner: a MultiAgentEpisode whose agents are all done is
marked ``is_terminated`` (multi_agent_episode.py, "Case 2"), even when they were all truncated. A chunk cut at an
iteration boundary mid-episode bootstraps from V(s_cut) (marlbenchmark's 25-step buffers never cut an episode).
Perturbations are applied inside the env (``PerturbedEnv``, see ``perturb.py``): "w/ N" draws its truncated noise
per step there, "w/ chi*" runs the frozen RMA3C adversaries there; the env runner only ever gets the perturbed
observation, the true one travels in ``info["true_obs"]`` to the learner. The policy-gradient input is the
perturbed observation the actor acted on (as recorded in the episode); no fresh noise is drawn in the update.
"""

from __future__ import annotations

from ray.rllib.algorithms.ppo import PPOConfig
from ray.rllib.core.rl_module.multi_rl_module import MultiRLModuleSpec
from ray.util import log_once

from rma3c_ray.algorithms.common.task_config import TaskSettings
from rma3c_ray.algorithms.mappo.env_runner import MAPPOEnvRunner
from rma3c_ray.algorithms.mappo.learner import MAPPOTorchLearner
from rma3c_ray.algorithms.mappo.module import POLICY_ID, module_specs
from rma3c_ray.algorithms.mappo.perturb import FrozenChiStar
from rma3c_ray.algorithms.mappo.settings import MAPPOSettings
from rma3c_ray.envs import TASKS, MPETask, parse_perturb
from rma3c_ray.envs.rllib_env import register
from rma3c_ray.errors import UserError

COOPERATIVE_TASKS = tuple(t for t, spec in TASKS.items() if spec.cooperative)


def _mapping_fn(agent_id, episode=None, **kwargs):
    return POLICY_ID


class MAPPOConfig(TaskSettings, PPOConfig):
    """MAPPO's RLlib config. Its settings are declared once, in ``SETTINGS_CLASS`` (``settings.MAPPOSettings``:
    default, values and docstring of each; docs/settings.md is made from it); the task and perturbation settings
    are TaskSettings'.

    Env: task (cooperative only: cn, cn4, cn6, et), reward_mode "paper" (shared team reward, required: the
    centralized V is shared by all agents), episode_len 25, discrete actions. num_env_runners 0 (sample in the
    driver) with num_envs_per_env_runner 8 vectorized envs, RLlib's MultiAgentEnvRunner on one torch thread
    (``env_runner.py``). RLlib's ``train_batch_size_per_learner`` and ``minibatch_size`` are derived from
    steps_per_iteration and num_mini_batch; RLlib's ``lr`` is unused. No KL penalty (use_kl_loss False), as
    marlbenchmark. train_perturb: ``none`` | ``noise`` | ``adversary:<RMA3C checkpoint>`` ("w/ N", "w/ chi*"),
    applied in the env runners before the actor sees the observation; the value function always sees the true
    observations.
    """

    algo_name = "mappo"
    has_adversary = False
    SETTING_HINTS = {"train_batch_size_per_learner": "steps_per_iteration (the on-policy batch; RLlib's batch size "
                                                     "is derived from it)",
                     "minibatch_size": "num_mini_batch (minibatches per epoch; the size is derived from it)"}
    SETTINGS_CLASS = MAPPOSettings
    SHARED_DEFAULTS = {"num_envs_per_env_runner": 8}  # on-policy: more env copies per iteration's batch

    def __init__(self, algo_class=None):
        super().__init__(algo_class=algo_class or self.default_algo())
        self.init_task_settings()  # the shared settings (task_settings.py), with SHARED_DEFAULTS
        self.init_algo_settings()  # settings.MAPPOSettings
        # sampling
        self.rollout_fragment_length = "auto"
        self.batch_mode = "truncate_episodes"
        self.env_runner_cls = MAPPOEnvRunner  # RLlib's MultiAgentEnvRunner on one torch thread
        self.lr = 7e-4  # RLlib's generic lr, unused: actor_lr / critic_lr govern
        self.minibatch_size = None  # derived per iteration from num_mini_batch
        self.grad_clip_by = "global_norm"
        self.use_kl_loss = False
        self.kl_coeff = 0.0
        self.use_critic = True
        self.use_gae = True
        self.multi_agent(policies={"shared_policy"}, policy_mapping_fn=_mapping_fn)

    def task_info(self) -> dict:
        """Agent ids, observation sizes, DISCRETE action count and teams of the task (built once, cached);
        overrides TaskSettings.task_info, which reports the soft action size."""
        key = (self.task, self.reward_mode, self.episode_len)
        cache = getattr(self, "_task_info_cache", None)
        if cache is None or cache[0] != key:
            env = MPETask(self.task, reward_mode=self.reward_mode, action_mode="discrete", max_cycles=self.episode_len)
            agents = list(env.possible_agents)
            info = {"agents": agents,
                    "obs_dims": [int(env.observation_space(a).shape[0]) for a in agents],
                    "act_dim": int(env.action_space(agents[0]).n),
                    "act_dims": [int(env.action_space(a).n) for a in agents],
                    "teams": [1 if a.startswith("adversary") else 0 for a in agents],
                    "cooperative": env.spec.cooperative}
            object.__setattr__(self, "_task_info_cache", (key, info))
            cache = (key, info)
        return cache[1]

    def env_config_for_task(self) -> dict:
        """``RLlibMPEEnv`` keyword arguments: the task, discrete actions and the training perturbation."""
        cfg = {"task": self.task, "reward_mode": self.reward_mode, "max_cycles": self.episode_len,
               "action_mode": "discrete", "d": self.d}
        scale = self.budget_scale()
        if scale is not None:
            cfg["budget_scale"] = dict(zip(self.task_info()["agents"], scale))
        spec = parse_perturb(self.train_perturb)
        if spec.mode == "noise" and not self.noise_in_rollouts:
            raise UserError("mappo perturbs inside the env, so its updates see what its rollouts saw; "
                            "noise_in_rollouts false is for the MADDPG family")
        if spec.mode == "noise":
            cfg.update(perturb="noise", noise_std=self.noise_std, noise_low=self.noise_low, noise_high=self.noise_high)
        elif spec.mode == "noise+adversary":
            raise UserError("mappo perturbs inside the env, where noise+adversary is not built; test it under "
                            "noise or adversary:<chi*>")
        elif spec.mode == "adversary":
            cfg.update(
                perturb="adversary",
                adversary=FrozenChiStar.from_checkpoint(spec.source, self.task_info(), self.d, scale=scale),
            )
        return cfg

    def mappo_module_spec(self) -> MultiRLModuleSpec:
        """Both modules: the shared actor and the learner-only centralized value (see ``module.py``)."""
        info = self.task_info()
        return MultiRLModuleSpec(rl_module_specs=module_specs(info["obs_dims"], info["act_dim"], self.hidden,
                                                              layer_norm=self.layer_norm,
                                                              value_norm_beta=self.value_norm_beta))

    def get_default_rl_module_spec(self):
        """The shared actor's spec; ``validate()`` installs the full two-module spec as the config's
        ``rl_module_spec``, from which RLlib drops the learner-only critic for every env runner."""
        return self.mappo_module_spec().rl_module_specs[POLICY_ID]

    def get_default_learner_class(self):
        return MAPPOTorchLearner

    def _derive_rllib_settings(self) -> None:
        """The RLlib settings that follow from the family's own (env, batch)."""
        if getattr(self, "_is_frozen", False):
            return
        self.env = register()
        self.env_config = self.env_config_for_task()
        self.train_batch_size_per_learner = self.steps_per_iteration
        self.train_batch_size = self.steps_per_iteration
        self._rl_module_spec = self.mappo_module_spec()

    def validate(self) -> None:
        log_once(f"{self.algo_class.__name__}_on_new_api_stack")  # new-stack only: RLlib's notice is noise
        self.validate_task_settings()  # task, d, episode_len, perturbation (TaskSettings)

        def need(cond, msg):
            if not cond:
                raise UserError(msg)

        need(self.task in COOPERATIVE_TASKS,
             f"mappo supports cooperative tasks only ({', '.join(COOPERATIVE_TASKS)}), as in the paper; "
             f"got {self.task!r}")
        need(self.reward_mode == "paper",
             f"mappo's centralized value is shared by all agents and needs the shared team reward: set reward_mode "
             f"to 'paper' (got {self.reward_mode!r})")
        self.check_algo_settings()  # each declared setting's own values (settings.MAPPOSettings)
        need(self.use_kl_loss is False, "mappo has no KL penalty (marlbenchmark); set use_kl_loss to False")
        info = self.task_info()
        need(len(set(info["obs_dims"])) == 1 and len(set(info["act_dims"])) == 1,
             f"mappo's shared actor needs equal observation and action sizes; task {self.task!r} has "
             f"{info['obs_dims']} / {info['act_dims']}")
        self._derive_rllib_settings()
        try:
            super().validate()
        except ValueError as e:  # RLlib's own checks: one line, as a UserError
            raise UserError(f"invalid mappo config: {str(e).strip().splitlines()[0]}") from None
