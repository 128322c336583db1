"""The settings every algorithm shares, each declared once (``core.settings``): the task's episodes and rewards,
the perturbation budget and its threat model, the "w/ N" noise, a preset, and the RLlib resource settings these
algorithms read. ``TaskSettings`` (task_config.py) sets their defaults from here and checks each value against
its declaration; what relates two of them or needs the task (agents in range, a std reference for the task, the
noise range, chi*'s checkpoint) it checks itself."""

from __future__ import annotations

from dataclasses import dataclass

from rma3c_ray.algorithms.common.presets import PRESETS
from rma3c_ray.algorithms.core.settings import Flag, Integer, OneOf, Real, setting
from rma3c_ray.envs import REWARD_MODES
from rma3c_ray.envs.threat import D_UNITS, PERTURB_SCOPES
from rma3c_ray.perturbation.spec import MAX_BUDGET


@dataclass(frozen=True)
class Agents:
    """``all`` or a non-empty list of distinct agent indices (``envs.threat.check_threat_model`` checks them
    against the task's agents)."""

    def ok(self, v) -> bool:
        return v == "all" or (isinstance(v, (list, tuple)) and len(v) >= 1 and len(set(v)) == len(v)
                              and all(isinstance(i, int) and not isinstance(i, bool) and i >= 0 for i in v))

    text = "all or a non-empty list of distinct agent indices >= 0"


@dataclass
class TaskFields:
    preset: str = setting("none", OneOf(tuple(PRESETS)), "a named bundle of settings (common/presets.py; authors: "
                          "the authors' code), applied before the other settings given")
    reward_mode: str = setting("paper", OneOf(REWARD_MODES), "paper: the paper's rewards (docs/algorithms.md); "
                               "mpe2: mpe2's own (MAPPO: paper only, its team reward)")
    episode_len: int = setting(25, Integer(ge=1), "steps per episode", "paper: 25")
    d: float = setting(1.0, Real(ge=0, le=MAX_BUDGET), "the L-inf budget of every perturbation, in training and "
                       "in tests, in the units of d_units", "paper: 1")
    noise_std: float = setting(0.5, Real(gt=0), "w/ N: the std of the truncated normal, times d", "paper: 0.5")
    noise_low: float = setting(-1.0, Real(), "w/ N: the truncated normal's lower end, times d", "paper: -1")
    noise_high: float = setting(1.0, Real(), "w/ N: the truncated normal's upper end, times d", "paper: 1")
    noise_in_rollouts: bool = setting(True, Flag(), "w/ N also acts on noised observations (false: only its "
                                      "updates see the noise, as the authors' code)")
    perturb_scope: str = setting("all", OneOf(PERTURB_SCOPES), "which coordinates a perturbation may move: all, or "
                                 "informative (not those that carry nothing in the task, e.g. cn's silent "
                                 "communication channel; envs/threat.py)", "paper: all")
    d_units: str = setting("abs", OneOf(D_UNITS), "abs: d as given; std: d times each coordinate's std under a "
                           "random team (envs/reference_std.json)", "paper: abs")
    attacked_agents: object = setting("all", Agents(), "whose observations a perturbation may move", "paper: all")


@dataclass
class ResourceFields:
    """RLlib's own settings that these algorithms read: sampling, the learner's place, fault tolerance. A config
    whose default differs says so in its ``SHARED_DEFAULTS``."""

    num_env_runners: int = setting(0, Integer(ge=0), "Ray actors that sample", "0: sample in the driver")
    num_envs_per_env_runner: int = setting(4, Integer(ge=1), "vectorised env copies per env runner")
    num_gpus_per_learner: float = setting(0, Real(ge=0), "GPUs of the learner")
    num_learners: int = setting(0, Integer(ge=0, le=1), "0: the learner in the driver; 1: a remote learner actor",
                                "one learner: the update rounds are not data-parallel")
    restart_failed_env_runners: bool = setting(True, Flag(), "a failed env runner is restarted, not fatal")
