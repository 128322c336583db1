"""M3DDPG = MADDPG + the minimax action shift (its update rule, ``update_rule.py``, run by ``learner.py``): in
the critic target the other agents' target actions move by adv_eps * normalize(grad_a(-Q'_i)); in the actor
loss the same shift is applied to the other agents' actions (teammates adv_eps_s, opponents adv_eps) and,
unlike the authors' code, the SHIFTED Q is what the actor maximises (docs/algorithms.md, "M3DDPG").
Algorithm and module are MADDPG's; the config adds two settings (``settings.M3DDPGSettings``). Config and
algorithm share this module, as RLlib's own algorithms do; the algorithm makes itself the config's default
(``common.family``)."""

from __future__ import annotations

from rma3c_ray.algorithms.m3ddpg.learner import M3DDPGTorchLearner
from rma3c_ray.algorithms.m3ddpg.settings import M3DDPGSettings
from rma3c_ray.algorithms.maddpg.config import MADDPGConfig
from rma3c_ray.algorithms.maddpg.maddpg import MADDPG


class M3DDPGConfig(MADDPGConfig):
    algo_name = "m3ddpg"
    SETTINGS_CLASS = M3DDPGSettings  # MADDPG's plus adv_eps, adv_eps_s (settings.py)

    def get_default_learner_class(self):
        return M3DDPGTorchLearner


class M3DDPG(MADDPG):
    config_class = M3DDPGConfig
