"""M3DDPG's learner: MADDPG's (same networks, same optimizers), running M3DDPG's update rule (the minimax
shift of the joint action; ``update_rule.M3DDPGUpdate``)."""

from rma3c_ray.algorithms.m3ddpg.update_rule import M3DDPGUpdate
from rma3c_ray.algorithms.maddpg.learner import MADDPGTorchLearner


class M3DDPGTorchLearner(MADDPGTorchLearner):
    UPDATE_RULE = M3DDPGUpdate
