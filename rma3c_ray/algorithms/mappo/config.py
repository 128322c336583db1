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
from rma3c_ray.envs import TASKS, MPETask, parse_perturb
from rma3c_ray.envs.rllib_env import register
from rma3c_ray.errors import UserError

COOPERATIVE_TASKS = tuple(t for t, spec in TASKS.items() if spec.cooperative)


def _mapping_fn(agent_id, episode=None, **kwargs):
    return POLICY_ID


class MAPPOConfig(TaskSettings, PPOConfig):
    """Every hyperparameter has one documented home here (RLlib's PPO names where the meaning is the same).

    Env: task (cooperative only: cn, cn4, cn6, et), reward_mode "paper" (shared team reward, required: the
    centralized V is shared by all agents), episode_len 25, discrete actions.
    steps_per_iteration 3200 env steps per ``train()`` (marlbenchmark: 128 rollout threads x 25 steps); it is
    the on-policy batch (RLlib's ``train_batch_size_per_learner`` is derived from it: any value set there is
    replaced). num_env_runners 0 (sample in the driver) with num_envs_per_env_runner 8 vectorized envs, RLlib's
    MultiAgentEnvRunner on one torch thread (``env_runner.py``).
    actor_lr 7e-4, critic_lr 7e-4 (RLlib's ``lr`` is unused), opti_eps 1e-5 (Adam eps).
    gamma 0.99, lambda_ 0.95 (GAE), clip_param 0.2 (PPO ratio clip), num_epochs 10 (ppo_epoch),
    num_mini_batch 1 (minibatches per epoch; RLlib's ``minibatch_size`` is derived: rows / num_mini_batch),
    entropy_coeff 0.01, grad_clip 10 (max_grad_norm, per network, global norm), vf_loss_coeff 1.0
    (value_loss_coef), vf_clip_param 0.2 (value clipping range in normalised value units: marlbenchmark clips
    V - V_old by clip_param; NOT RLlib PPO's clip of the squared error), huber_delta 10.0,
    use_valuenorm True, value_norm_beta 0.99999, hidden (64,) ReLU, layer_norm True.
    No KL penalty (use_kl_loss False), as marlbenchmark.
    train_perturb: ``none`` | ``noise`` | ``adversary:<RMA3C checkpoint>`` ("w/ N", "w/ chi*"), applied in the
    env runners before the actor sees the observation; the value function always sees the true observations.
    d 1.0 (L-inf budget), noise_std / noise_low / noise_high: the truncated normal (lambda 0.5, [-1, 1]).
    """

    algo_name = "mappo"
    has_adversary = False
    SETTING_HINTS = {"train_batch_size_per_learner": "steps_per_iteration (the on-policy batch; RLlib's batch size "
                                                     "is derived from it)",
                     "minibatch_size": "num_mini_batch (minibatches per epoch; the size is derived from it)"}
    SETTINGS = ("steps_per_iteration", "actor_lr", "critic_lr", "opti_eps", "gamma", "lambda_", "clip_param",
                "num_epochs", "num_mini_batch", "entropy_coeff", "grad_clip", "vf_loss_coeff", "vf_clip_param",
                "huber_delta", "use_valuenorm", "value_norm_beta", "hidden", "layer_norm")

    def __init__(self, algo_class=None):
        super().__init__(algo_class=algo_class or self.default_algo())
        self.init_task_settings()  # task, reward_mode, episode_len, train_perturb, d, noise_* (TaskSettings)
        # sampling
        self.steps_per_iteration = 3200
        self.num_env_runners = 0
        self.num_envs_per_env_runner = 8
        self.rollout_fragment_length = "auto"
        self.batch_mode = "truncate_episodes"
        self.env_runner_cls = MAPPOEnvRunner  # RLlib's MultiAgentEnvRunner on one torch thread
        # optimisation (marlbenchmark MPE)
        self.actor_lr = 7e-4
        self.critic_lr = 7e-4
        self.lr = 7e-4  # RLlib's generic lr, unused: actor_lr / critic_lr govern
        self.opti_eps = 1e-5
        self.gamma = 0.99
        self.lambda_ = 0.95
        self.clip_param = 0.2
        self.num_epochs = 10
        self.num_mini_batch = 1
        self.minibatch_size = None  # derived per iteration from num_mini_batch
        self.entropy_coeff = 0.01
        self.grad_clip = 10.0
        self.grad_clip_by = "global_norm"
        self.vf_loss_coeff = 1.0
        self.vf_clip_param = 0.2
        self.huber_delta = 10.0
        self.use_valuenorm = True
        self.value_norm_beta = 0.99999
        self.use_kl_loss = False
        self.kl_coeff = 0.0
        self.use_critic = True
        self.use_gae = True
        # networks
        self.hidden = (64,)
        self.layer_norm = True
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

        def number(v):
            return isinstance(v, (int, float)) and not isinstance(v, bool)

        need(self.task in COOPERATIVE_TASKS,
             f"mappo supports cooperative tasks only ({', '.join(COOPERATIVE_TASKS)}), as in the paper; "
             f"got {self.task!r}")
        need(self.reward_mode == "paper",
             f"mappo's centralized value is shared by all agents and needs the shared team reward: set reward_mode "
             f"to 'paper' (got {self.reward_mode!r})")
        for name in ("actor_lr", "critic_lr"):
            v = getattr(self, name)
            need(number(v) and 0 < v < float("inf"),
                 f"{name} must be a finite number > 0 (marlbenchmark MPE: 7e-4), got {v!r}")
        need(number(self.opti_eps) and 0 < self.opti_eps < float("inf"),
             f"opti_eps must be a finite number > 0 (marlbenchmark: 1e-5), got {self.opti_eps!r}")
        need(
            number(self.gamma) and 0.0 <= self.gamma < 1.0,
            f"gamma must be in [0, 1) (marlbenchmark: 0.99), got {self.gamma!r}",
        )
        need(number(self.lambda_) and 0.0 <= self.lambda_ <= 1.0,
             f"lambda_ (GAE lambda) must be in [0, 1] (marlbenchmark: 0.95), got {self.lambda_!r}")
        need(
            number(self.clip_param) and self.clip_param > 0,
            f"clip_param must be > 0 (marlbenchmark: 0.2), got {self.clip_param!r}",
        )
        need(number(self.vf_clip_param) and self.vf_clip_param > 0,
             f"vf_clip_param (value clipping) must be > 0 (marlbenchmark: 0.2), got {self.vf_clip_param!r}")
        need(isinstance(self.num_epochs, int) and not isinstance(self.num_epochs, bool) and self.num_epochs >= 1,
             f"num_epochs must be a positive integer (marlbenchmark ppo_epoch: 10), got {self.num_epochs!r}")
        need(isinstance(self.num_mini_batch, int) and not isinstance(self.num_mini_batch, bool)
             and self.num_mini_batch >= 1,
             f"num_mini_batch must be a positive integer (marlbenchmark MPE: 1), got {self.num_mini_batch!r}")
        need(number(self.entropy_coeff) and 0 <= self.entropy_coeff < float("inf"),
             f"entropy_coeff must be a finite number >= 0 (marlbenchmark: 0.01), got {self.entropy_coeff!r}")
        need(number(self.grad_clip) and 0 < self.grad_clip < float("inf"),
             f"grad_clip (max grad norm) must be a finite number > 0 (marlbenchmark: 10), got {self.grad_clip!r}")
        need(number(self.vf_loss_coeff) and 0 < self.vf_loss_coeff < float("inf"),
             f"vf_loss_coeff must be a finite number > 0 (marlbenchmark value_loss_coef: 1), "
             f"got {self.vf_loss_coeff!r}")
        need(number(self.huber_delta) and 0 < self.huber_delta < float("inf"),
             f"huber_delta must be a finite number > 0 (marlbenchmark: 10), got {self.huber_delta!r}")
        need(number(self.value_norm_beta) and 0 < self.value_norm_beta < 1,
             f"value_norm_beta must be in (0, 1) (marlbenchmark: 0.99999), got {self.value_norm_beta!r}")
        need(isinstance(self.steps_per_iteration, int) and not isinstance(self.steps_per_iteration, bool)
             and self.steps_per_iteration >= 1,
             f"steps_per_iteration must be a positive integer of env steps (marlbenchmark: 128 x 25 = 3200), "
             f"got {self.steps_per_iteration!r}")
        hidden = self.hidden
        need(isinstance(hidden, (list, tuple)) and len(hidden) >= 1
             and all(isinstance(h, int) and not isinstance(h, bool) and h > 0 for h in hidden),
             f"hidden must be a list of positive layer sizes (paper: [64]), got {hidden!r}")
        need(isinstance(self.use_valuenorm, bool), f"use_valuenorm must be true or false, got {self.use_valuenorm!r}")
        need(isinstance(self.layer_norm, bool), f"layer_norm must be true or false, got {self.layer_norm!r}")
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
