"""RMA3C's learner: MADDPG's plus the adversaries' optimizer, running RMA3C's update rule (critic step, then
gda_steps x (actor descent, adversary ascent), then polyak; ``update_rule.RMA3CUpdate``) with its robust
variants' hooks (``robust.RobustRMA3CUpdate``: each term is on only when its weight is, so with the defaults this
is the paper's rule, bit for bit)."""

from rma3c_ray.algorithms.maddpg.learner import MADDPGTorchLearner
from rma3c_ray.algorithms.rma3c.robust import RobustRMA3CUpdate


class RMA3CTorchLearner(MADDPGTorchLearner):
    UPDATE_RULE = RobustRMA3CUpdate
    OPTIMIZERS = {**MADDPGTorchLearner.OPTIMIZERS, "adversary": ("adversaries", "adversary_lr")}
