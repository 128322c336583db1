"""Settings every algorithm shares: the task, its rewards and episode length, and the training perturbation.
One home for them (and for their validation), mixed into each algorithm's AlgorithmConfig."""

from __future__ import annotations

import difflib
import inspect

from ray.rllib.algorithms.algorithm_config import NotProvided

from rma3c_ray.algorithms.common.presets import PRESETS
from rma3c_ray.algorithms.common.task_settings import ResourceFields, TaskFields
from rma3c_ray.algorithms.core.settings import declared, first_problem, names
from rma3c_ray.envs import TASKS, MPETask
from rma3c_ray.envs.threat import budget_scale as threat_scale
from rma3c_ray.envs.threat import check_threat_model
from rma3c_ray.envs.threat import is_default as is_default_threat
from rma3c_ray.errors import UserError
from rma3c_ray.perturbation import check_budget, parse_perturb
from rma3c_ray.perturbation.chi_star import load_adversaries


# RLlib's own structural training() arguments, which RLlib passes to it itself (AlgorithmConfig.update_from_dict
# when a config travels as a dict): they go through; every other name is a setting or refused, as with --set
RLLIB_STRUCTURE = ("model", "optimizer", "replay_buffer_config", "learner_class", "learner_connector",
                   "add_default_connectors_to_learner_pipeline", "learner_config_dict")


class TaskSettings:
    """The settings every algorithm shares (declared in ``task_settings.py``: ``TaskFields`` and the RLlib
    ``ResourceFields``), mixed into each algorithm's AlgorithmConfig. Besides them: ``task`` and ``seed``, and
    ``train_perturb``: ``none`` | ``noise`` | ``adversary:<RMA3C checkpoint | random[:seed]>`` (baselines "w/ N",
    "w/ chi*") | ``noise+adversary:<...>`` (noise, then chi*: the authors' "RMA3C w/ N", a test perturbation),
    each with its own flag.

    What a user may set (``--set``, ``--config``, sweep files, Optuna spaces) is those two dataclasses' fields and
    those of the algorithm's ``SETTINGS_CLASS`` (``core.settings``: each declared once, with its default, values
    and docstring). Every other attribute (RLlib's generic ``lr``, derived or internal fields) is refused rather
    than silently ignored."""

    TASK_SETTINGS = names(TaskFields)
    RLLIB_SETTINGS = names(ResourceFields)
    SHARED_DEFAULTS: dict = {}  # a shared setting whose default differs for this algorithm -> its default
    SETTINGS_CLASS: type | None = None  # the algorithm's settings dataclass (core.settings)
    SETTING_HINTS: dict = {}  # a name users try that the config derives or lacks -> what to set instead
    algo_name: str
    has_adversary = False  # trains its own adversary (RMA3C): then no fixed training perturbation
    # the algorithm a config builds when none is given, set by that algorithm's class (common.family). Held in a
    # tuple: a class attribute holding the class itself makes Ray's actor export (dis.dis over the Algorithm's
    # class attributes, when Tune runs it as a trainable) recurse algorithm -> config -> algorithm forever
    _default_algo: tuple = ()

    @classmethod
    def default_algo(cls):
        """The RLlib Algorithm class this config builds by default (None before its module is imported)."""
        return cls._default_algo[0] if cls._default_algo else None

    @classmethod
    def for_task(cls, task: str, seed: int = 0, perturb: str = "none", settings: dict | None = None):
        """A validated config of this class: task, seed, training perturbation and user settings."""
        cfg = cls()
        cfg.task, cfg.seed, cfg.train_perturb = task, seed, perturb
        cfg.settings(**(settings or {}))
        cfg.checked()
        return cfg

    def checked(self):
        """``validate()`` with RLlib's own ValueError / TypeError turned into our one-line UserError."""
        try:
            self.validate()
        except UserError:
            raise
        except (ValueError, TypeError) as e:  # RLlib's own validation
            raise UserError(f"invalid {self.algo_name} config: {str(e).strip().splitlines()[0]}") from None
        return self

    def warmup_episodes(self) -> int:
        """Training episodes before the first update can happen (0: from the first iteration, on-policy)."""
        return 0

    def no_update_reason(self, episodes: int) -> str | None:
        """Why a budget of ``episodes`` trains nothing (it ends inside the warm-up), or None."""
        w = self.warmup_episodes()
        if episodes >= w:
            return None
        return (f"{self.algo_name} trains nothing in {episodes} episodes: its first update comes after the replay "
                f"warm-up of {self.warmup_steps} transitions ({w} episodes of {self.episode_len} steps); give at "
                f"least {w} episodes or lower warmup_steps")

    @classmethod
    def algo_settings(cls) -> tuple:
        """The algorithm's own settings, in declaration order."""
        return names(cls.SETTINGS_CLASS) if cls.SETTINGS_CLASS is not None else ()

    @classmethod
    def user_settings(cls) -> tuple:
        return cls.TASK_SETTINGS + cls.RLLIB_SETTINGS + cls.algo_settings()

    def init_algo_settings(self) -> None:
        """Every declared setting at its default."""
        for f in declared(self.SETTINGS_CLASS):
            setattr(self, f.name, f.default)

    def check_algo_settings(self) -> None:
        """Each declared setting's own check (ranges, types); what relates two settings the config checks."""
        why = first_problem(self.SETTINGS_CLASS, self, user_only=True)
        if why:
            raise UserError(why)

    def init_task_settings(self) -> None:
        """task cn, no training perturbation, and every shared setting at its default."""
        self.task, self.train_perturb = "cn", "none"
        for f in declared(TaskFields) + declared(ResourceFields):
            setattr(self, f.name, self.SHARED_DEFAULTS.get(f.name, f.default))

    def settings(self, **kwargs):
        """Set user settings by name (``user_settings()``); an unknown name is a UserError. A ``preset`` is applied
        first (the settings it holds that this algorithm has), then the other settings over it."""
        if "preset" in kwargs:
            name = kwargs["preset"]
            if not isinstance(name, str) or name not in PRESETS:
                raise UserError(f"unknown preset {name!r}; choose one of: {', '.join(PRESETS)}")
            own = {k: v for k, v in PRESETS[name].items() if k in self.user_settings() and k not in kwargs}
            kwargs = {"preset": name, **own, **{k: v for k, v in kwargs.items() if k != "preset"}}
        for k, v in kwargs.items():
            if k not in self.user_settings():
                raise UserError(unknown_setting(self.algo_name, k, self.user_settings(), self.SETTING_HINTS))
            if v is None:  # no setting means "unset": RLlib would quietly put its own default in (a batch of 32)
                raise UserError(f"{self.algo_name} setting {k}: needs a value, got null")
            setattr(self, k, tuple(v) if k == "hidden" and isinstance(v, list) else v)
        return self

    # ---- RLlib's builder methods, made to speak the declared settings (the Python API: README, "Python API") ----
    def environment(self, env=NotProvided, *, env_config=NotProvided, **kwargs):
        """``.environment("cn4")`` selects the task (one of ``rma3c_ray.envs.TASKS``); anything else is a
        UserError rather than an env these algorithms would ignore. ``env_config`` may name the task,
        ``reward_mode`` and ``episode_len`` too; RLlib's other environment options pass through."""
        if env is not NotProvided and env is not None:
            if not isinstance(env, str) or env not in TASKS:
                raise UserError(f"{self.algo_name} runs the paper's tasks: environment(env=...) takes one of "
                                f"{', '.join(TASKS)}, got {env!r}")
            self.task = env
        if env_config is not NotProvided and env_config:
            if not isinstance(env_config, dict):
                raise UserError(f"env_config must be a dict, got {env_config!r}")
            if "task" in env_config:
                if env_config["task"] not in TASKS:
                    raise UserError(f"env_config task must be one of {', '.join(TASKS)}, got {env_config['task']!r}")
                self.task = env_config["task"]
            self.settings(**{k: env_config[k] for k in ("reward_mode", "episode_len") if k in env_config})
            kwargs["env_config"] = env_config
        return super().environment(**kwargs) if kwargs else self

    def training(self, **kwargs):
        """``.training(actor_lr=..., gda_steps=...)``: the declared settings (``user_settings()``) are set as
        ``--set`` would set them; RLlib's own training options pass through to RLlib."""
        ours = {k: v for k, v in kwargs.items() if k in self.user_settings()}
        ignored = [k for k in kwargs if k not in ours and k not in RLLIB_STRUCTURE]
        if ignored:  # e.g. lr: RLlib would take it and these algorithms would never read it (actor_lr governs)
            raise UserError(unknown_setting(self.algo_name, ignored[0], self.user_settings(), self.SETTING_HINTS))
        self.settings(**ours)
        rest = {k: v for k, v in kwargs.items() if k not in ours}
        if not rest:
            return self
        try:
            return super().training(**rest)
        except TypeError:  # a name neither we nor RLlib know: the same one line as --set's
            known = inspect.signature(super().training).parameters
            bad = next(k for k in rest if k not in known)
            raise UserError(unknown_setting(self.algo_name, bad, self.user_settings(), self.SETTING_HINTS)) from None

    def task_info(self) -> dict:
        """agents, obs_dims, act_dim, teams and cooperative flag of the configured task (built once, cached)."""
        key = (self.task, self.reward_mode, self.episode_len)
        cache = getattr(self, "_task_info_cache", None)
        if cache is None or cache[0] != key:
            env = MPETask(self.task, reward_mode=self.reward_mode, max_cycles=self.episode_len)
            agents = list(env.possible_agents)
            info = {"agents": agents,
                    "obs_dims": [int(env.observation_space(a).shape[0]) for a in agents],
                    "act_dim": int(env.action_space(agents[0]).shape[0]),
                    "teams": [1 if a.startswith("adversary") else 0 for a in agents],
                    "cooperative": env.spec.cooperative}
            cache = (key, info)
            object.__setattr__(self, "_task_info_cache", cache)
        return cache[1]

    def attacked(self) -> list[int] | None:
        """``attacked_agents`` as indices (None: every agent, "all")."""
        a = self.attacked_agents
        if a == "all":
            return None
        if not isinstance(a, (list, tuple)):
            raise UserError(f"attacked_agents must be all or a list of agent indices, got {a!r}")
        return list(a)

    def budget_scale(self) -> list | None:
        """The threat model's per-agent, per-coordinate radius scale (``envs.threat.budget_scale``), None for the
        paper's (1 everywhere)."""
        if is_default_threat(self.perturb_scope, self.d_units, self.attacked()):
            return None
        info = self.task_info()
        return [b.tolist() for b in threat_scale(self.task, info["agents"], info["obs_dims"], self.perturb_scope,
                                                 self.d_units, self.attacked())]

    def validate_task_settings(self) -> None:
        """Each shared setting against its declaration, then what relates them or needs the task."""
        if self.task not in TASKS:
            raise UserError(f"unknown task {self.task!r}; set task to one of {', '.join(TASKS)}")
        if isinstance(self.attacked_agents, tuple):  # RLlib's copy of a config may make a list a tuple
            self.attacked_agents = list(self.attacked_agents)
        if not isinstance(self.d, str):
            check_budget(self.d)  # the budget's one validation, every layer's (its messages name "budget d")
        why = first_problem(TaskFields, self, user_only=True) or first_problem(ResourceFields, self, user_only=True)
        if why:
            raise UserError(why)
        check_threat_model(self.perturb_scope, self.d_units, self.attacked(), len(self.task_info()["agents"]))
        if self.d_units == "std":
            self.budget_scale()  # the reference std must exist for this task: fail here, not in a worker
        spec = parse_perturb(self.train_perturb)
        if self.has_adversary and spec.mode != "none":
            raise UserError(f"{self.algo_name} trains its own adversary; set train_perturb to 'none' "
                            f"(got {self.train_perturb!r})")
        if spec.mode in ("noise", "noise+adversary") and not self.noise_low < self.noise_high:
            raise UserError(f"noise needs noise_low < noise_high (paper: -1, 1), got noise_low {self.noise_low!r}, "
                            f"noise_high {self.noise_high!r}")
        if spec.uses_adversary and spec.random_seed is None:  # fail now, not in a worker: a missing or wrong chi*
            load_adversaries(spec.source, {"obs_dims": self.task_info()["obs_dims"]})


def unknown_setting(algo: str, key: str, allowed, hints: dict | None = None) -> str:
    """The one-line error for a setting ``algo`` does not have, with the nearest names it does have."""
    if key in (hints or {}):
        return f"{algo} has no setting {key!r}: set {hints[key]}"
    near = [s for s in allowed if key in s or s in key] or difflib.get_close_matches(key, allowed, n=3, cutoff=0.75)
    hint = f"did you mean {', '.join(near)}?" if near else f"its settings: {', '.join(sorted(allowed))}"
    return f"unknown {algo} setting {key!r}; {hint}"
