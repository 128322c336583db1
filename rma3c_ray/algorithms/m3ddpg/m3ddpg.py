"""M3DDPG = MADDPG + the minimax action shift (its update rule, ``update_rule.py``, run by ``learner.py``): in
the critic target the other agents' target actions move by adv_eps * normalize(grad_a(-Q'_i)); in the actor
loss the same shift is applied to the other agents' actions (teammates adv_eps_s, opponents adv_eps) and,
unlike the authors' code, the SHIFTED Q is what the actor maximises (docs/algorithms.md, "M3DDPG").
Algorithm and module are MADDPG's; the config adds the two settings below. Config and algorithm share this
module, as RLlib's own algorithms do; the algorithm makes itself the config's default (``common.family``)."""

from __future__ import annotations

from rma3c_ray.algorithms.m3ddpg.learner import M3DDPGTorchLearner
from rma3c_ray.algorithms.maddpg.config import MADDPGConfig
from rma3c_ray.algorithms.maddpg.maddpg import MADDPG
from rma3c_ray.errors import UserError


class M3DDPGConfig(MADDPGConfig):
    """adv_eps 1e-3: shift size for opponents (actor) and for every other agent (critic target);
    adv_eps_s 1e-5: shift size for teammates in the actor loss (M3DDPG's defaults)."""

    algo_name = "m3ddpg"
    SETTINGS = MADDPGConfig.SETTINGS + ("adv_eps", "adv_eps_s")

    def __init__(self, algo_class=None):
        super().__init__(algo_class=algo_class)
        self.adv_eps = 1e-3
        self.adv_eps_s = 1e-5

    def get_default_learner_class(self):
        return M3DDPGTorchLearner

    def update_kwargs(self) -> dict:
        return {**super().update_kwargs(), "adv_eps": self.adv_eps, "adv_eps_s": self.adv_eps_s}

    def validate(self) -> None:
        super().validate()
        for name in ("adv_eps", "adv_eps_s"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and not isinstance(v, bool) and 0 <= v < float("inf")):
                raise UserError(f"{name} must be a finite number >= 0 (M3DDPG: adv_eps 1e-3, adv_eps_s 1e-5), "
                                f"got {v!r}")


class M3DDPG(MADDPG):
    config_class = M3DDPGConfig
