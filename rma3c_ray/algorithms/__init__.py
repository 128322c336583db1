"""RMA3C and its baselines as Ray RLlib (new API stack) algorithms; see ``registry.ALGORITHMS``.

The configs are RLlib AlgorithmConfigs (README, "Python API")::

    from rma3c_ray.algorithms import RMA3CConfig
    algo = RMA3CConfig().environment("cn").training(gda_steps=5).build_algo()
    algo.train()["env_runners"]["episode_return_mean"]

They are imported on first use (PEP 562): importing this package (the registry) does not load RLlib."""

from rma3c_ray.algorithms.registry import ALGORITHMS, AlgoSpec, get_algorithm

_CONFIGS = {"MADDPGConfig": "maddpg", "M3DDPGConfig": "m3ddpg", "RMA3CConfig": "rma3c", "MAPPOConfig": "mappo"}

__all__ = ["ALGORITHMS", "AlgoSpec", "get_algorithm", *_CONFIGS]


def __getattr__(name: str):
    if name in _CONFIGS:
        return ALGORITHMS[_CONFIGS[name]].config_class()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
