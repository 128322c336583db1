"""RMA3C's learner: MADDPG's plus the adversaries' optimizer, running RMA3C's update rule (critic step, then
gda_steps x (actor descent, adversary ascent), then polyak; ``update_rule.RMA3CUpdate``), or its robust
variant's when the config turns a robust loss term on (``robust.RobustRMA3CUpdate``)."""

from rma3c_ray.algorithms.maddpg.learner import MADDPGTorchLearner
from rma3c_ray.algorithms.rma3c.robust import ROBUST_WEIGHTS, RobustRMA3CUpdate
from rma3c_ray.algorithms.rma3c.update_rule import RMA3CUpdate


class RMA3CTorchLearner(MADDPGTorchLearner):
    UPDATE_RULE = RMA3CUpdate
    OPTIMIZERS = {**MADDPGTorchLearner.OPTIMIZERS, "adversary": ("adversaries", "adversary_lr")}

    def rule_class(self):
        if any(getattr(self.update_cfg, w) for w in ROBUST_WEIGHTS):
            return RobustRMA3CUpdate
        return self.UPDATE_RULE
