"""The perturbation layer: everything about how an adversary changes what an agent observes.

spec:            the admissible set (L-inf ball of radius d), the budget check, the ``--perturb`` spec
noise:           the truncated normal of "w/ N", shared by the numpy and the torch sampler
env_side:        numpy perturbations applied inside the environment (``PerturbedEnv``)
torch_perturber: the one formula rho = o + d tanh(chi(o)) and the torch perturbers used by env runners,
                 learners, MAPPO's env-side chi* and evaluation (not imported here: it needs torch)
chi_star:        the exported policy file and the loader of a trained adversary chi*
"""

from rma3c_ray.perturbation.env_side import (AdversaryPerturbation, NoisePerturbation, Perturbation,
                                             make_perturbation)
from rma3c_ray.perturbation.noise import TruncatedNormal
from rma3c_ray.perturbation.spec import (ADVERSARY_MODES, MAX_BUDGET, PERTURB_MODES, PerturbSpec, check_budget,
                                         is_admissible, parse_perturb, project_linf, ramped_budget)

__all__ = [
    "ADVERSARY_MODES",
    "AdversaryPerturbation",
    "NoisePerturbation",
    "Perturbation",
    "make_perturbation",
    "MAX_BUDGET",
    "PERTURB_MODES",
    "PerturbSpec",
    "TruncatedNormal",
    "check_budget",
    "is_admissible",
    "parse_perturb",
    "project_linf",
    "ramped_budget",
]
