"""RMA3C algorithm: MADDPG's training_step; its module carries the adversaries, so the env runners perturb
every agent's observation with chi_i in the loop, and each checkpoint's policy.pt holds chi* for baselines
trained or tested w/ chi*. With ``d_ramp_episodes`` (a robust variant, issue #14) the budget the env runners and
the learner use grows from 0 to d over the first episodes (``perturbation.ramped_budget``); it is set before
each iteration from the episode counter, so a resumed run continues the same schedule."""

from __future__ import annotations

from rma3c_ray.algorithms.maddpg.maddpg import MADDPG
from rma3c_ray.algorithms.rma3c.config import RMA3CConfig
from rma3c_ray.perturbation.spec import ramped_budget


class RMA3C(MADDPG):
    config_class = RMA3CConfig

    def setup(self, config):
        super().setup(config)
        self._budget = (float(self.config.d), 0)  # (d in use, env-runner restarts when it was set)

    def training_step(self) -> None:
        if self.config.d_ramp_episodes > 0:
            self._set_budget(ramped_budget(self.config.d, self.counters["episodes"], self.config.d_ramp_episodes))
        super().training_step()
        self._family_metrics["d"] = self._budget[0]

    def _set_budget(self, d: float) -> None:
        """The budget to every env runner and learner, when it changed (or a runner was restarted with cfg.d)."""
        key = (d, self.counters["env_runner_restarts"])
        if key == self._budget:
            return
        self.env_runner_group.foreach_env_runner(lambda r: r.set_budget(d), local_env_runner=True)
        self.learner_group.foreach_learner(lambda learner: learner.set_budget(d))
        self._budget = key
