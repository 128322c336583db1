"""The "w/ chi*" perturbation of MAPPO's env runners: RMA3C's frozen adversaries as an env-side
``AdversaryPerturbation`` callable (agent_id, true obs) -> delta = d * tanh(chi*_i(o_i)).

MAPPO samples with RLlib's stock MultiAgentEnvRunner, so the perturbation is applied inside the env
(``PerturbedEnv``): the actor only ever receives the perturbed observation, while the true one stays in
``info["true_obs"]`` for the centralized value function. The callable is the family's torch perturber
(``ChiStarPerturber``: the checkpoint's StackedMLP and the one formula ``perturb_obs``), in float32 like the
learners; it is picklable, so it travels to remote env runners inside ``env_config``.
"""

from __future__ import annotations

from rma3c_ray.algorithms.common.perturbers import adversary_network, chi_star_perturber, chi_star_state
from rma3c_ray.perturbation.chi_star import Resolver
from rma3c_ray.perturbation.torch_perturber import EnvSideChiStar


class FrozenChiStar(EnvSideChiStar):
    """chi*_i of an RMA3C checkpoint's adversaries (their StackedMLP state dict) for agents ``agents``;
    returns d * tanh(chi*_i(pad(o)))[:obs_dim_i] (float32, the shape of o)."""

    def __init__(self, state_dict: dict, agents, obs_dims, d: float, scale=None):
        super().__init__(chi_star_perturber(adversary_network(state_dict, obs_dims), d, scale), agents)

    @classmethod
    def from_checkpoint(cls, source: str, task_info: dict, d: float,
                        resolve: Resolver | None = None, scale=None) -> "FrozenChiStar":
        """chi* of a checkpoint (``resolve``: see ``perturbation.chi_star.load_policy``), checked against the
        task's observation sizes, or of ``random[:seed]``; ``scale``: the threat model's (None: the paper's)."""
        return cls(chi_star_state(source, task_info, resolve), task_info["agents"], task_info["obs_dims"], d, scale)
