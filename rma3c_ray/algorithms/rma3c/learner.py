"""RMA3C's learner: MADDPG's plus the adversaries' optimizer; the GDA loop is ``core.update_round``
with algorithm="rma3c" (critic step, then gda_steps x (actor descent, adversary ascent), then polyak)."""

from rma3c_ray.algorithms.maddpg.learner import MADDPGTorchLearner


class RMA3CTorchLearner(MADDPGTorchLearner):
    OPTIMIZERS = {**MADDPGTorchLearner.OPTIMIZERS, "adversary": ("adversaries", "adversary_lr")}
