"""M3DDPG's settings: MADDPG's plus the minimax action shift's two step sizes (M3DDPG's defaults)."""

from __future__ import annotations

from dataclasses import dataclass

from rma3c_ray.algorithms.core.settings import Real, setting
from rma3c_ray.algorithms.maddpg.settings import MADDPGSettings


@dataclass
class M3DDPGSettings(MADDPGSettings):
    adv_eps: float = setting(1e-3, Real(ge=0), "shift size for opponents (actor loss) and for every other agent "
                             "(critic target)", "M3DDPG: 1e-3")
    adv_eps_s: float = setting(1e-5, Real(ge=0), "shift size for teammates in the actor loss", "M3DDPG: 1e-5")
