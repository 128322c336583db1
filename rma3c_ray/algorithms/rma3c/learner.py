"""RMA3C's learner: MADDPG's plus the adversaries' optimizer, running RMA3C's update rule (critic step, then
gda_steps x (actor descent, adversary ascent), then polyak; ``update_rule.RMA3CUpdate``)."""

from rma3c_ray.algorithms.maddpg.learner import MADDPGTorchLearner
from rma3c_ray.algorithms.rma3c.update_rule import RMA3CUpdate


class RMA3CTorchLearner(MADDPGTorchLearner):
    UPDATE_RULE = RMA3CUpdate
    OPTIMIZERS = {**MADDPGTorchLearner.OPTIMIZERS, "adversary": ("adversaries", "adversary_lr")}
