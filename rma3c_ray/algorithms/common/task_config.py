"""Settings every algorithm shares: the task, its rewards and episode length, and the training perturbation.
One home for them (and for their validation), mixed into each algorithm's AlgorithmConfig."""

from __future__ import annotations

from rma3c_ray.errors import UserError


class TaskSettings:
    """task, reward_mode ("paper"), episode_len (25): the env (``rma3c_ray.envs``);
    train_perturb: ``none`` | ``noise`` | ``adversary:<RMA3C checkpoint>`` (baselines "w/ N", "w/ chi*");
    d 1.0: the L-inf budget of every perturbation; noise_std / noise_low / noise_high: the truncated normal
    of "w/ N" (lambda 0.5, [-1, 1])."""

    def init_task_settings(self) -> None:
        self.task = "cn"
        self.reward_mode = "paper"
        self.episode_len = 25
        self.train_perturb = "none"
        self.d = 1.0
        self.noise_std, self.noise_low, self.noise_high = 0.5, -1.0, 1.0

    def settings(self, **kwargs):
        """Set the algorithm's own settings by name (RLlib's training()/env_runners() keep theirs)."""
        for k, v in kwargs.items():
            if not hasattr(self, k):
                raise UserError(f"unknown {self.algo_name} setting {k!r}")
            setattr(self, k, v)
        return self

    def task_info(self) -> dict:
        """agents, obs_dims, act_dim, teams and cooperative flag of the configured task (built once, cached)."""
        key = (self.task, self.reward_mode, self.episode_len)
        cache = getattr(self, "_task_info_cache", None)
        if cache is None or cache[0] != key:
            from rma3c_ray.envs import MPETask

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

    def validate_task_settings(self) -> None:
        from rma3c_ray.envs import TASKS, check_budget, parse_perturb

        if self.task not in TASKS:
            raise UserError(f"unknown task {self.task!r}; set task to one of {', '.join(TASKS)}")
        if isinstance(self.d, bool):
            raise UserError(f"budget d must be a number, got {self.d!r}")
        check_budget(self.d)
        if not (isinstance(self.episode_len, int) and not isinstance(self.episode_len, bool) and self.episode_len >= 1):
            raise UserError(f"episode_len must be a positive integer (paper: 25), got {self.episode_len}")
        spec = parse_perturb(self.train_perturb)
        if getattr(self, "has_adversary", False) and spec.mode != "none":
            raise UserError(f"{self.algo_name} trains its own adversary; set train_perturb to 'none' "
                            f"(got {self.train_perturb!r})")
        num = (int, float)
        if spec.mode == "noise" and not (isinstance(self.noise_std, num) and isinstance(self.noise_low, num)
                                         and isinstance(self.noise_high, num) and self.noise_std > 0
                                         and self.noise_low < self.noise_high):
            raise UserError("noise needs noise_std > 0 and noise_low < noise_high (paper: 0.5, -1, 1)")
        if spec.mode == "adversary":  # fail now, not in a worker: missing file or another task's chi*
            from rma3c_ray.algorithms.common.perturbers import load_adversaries

            load_adversaries(spec.source, {"obs_dims": self.task_info()["obs_dims"]})
