"""Test a trained MAPPO policy (a checkpoint's ``policy.pt``: the shared actor) under a test perturbation.

The family's ``rma3c_ray.orchestration.evaluation`` loads MADDPG-shaped actors into a JointEnvRunner; a MAPPO actor is a
different network with discrete actions, so it is run here by MAPPO's own env runner (RLlib's
MultiAgentEnvRunner): same envs, same perturbation modes (``none``, ``noise``, ``adversary:<RMA3C checkpoint>``),
actions sampled from the policy as in training. Returns are in paper units (sum over agents and steps).
"""

from __future__ import annotations

import numpy as np

from rma3c_ray.perturbation.chi_star import load_policy


def policy_runner(checkpoint: str, perturb: str = "none", *, seed: int = 0, d: float | None = None,
                  num_envs: int = 8):
    """A local MAPPOEnvRunner acting with the checkpoint's shared actor under ``perturb``."""
    from rma3c_ray.algorithms.mappo.config import MAPPOConfig
    from rma3c_ray.algorithms.mappo.env_runner import MAPPOEnvRunner
    from rma3c_ray.algorithms.mappo.module import POLICY_ID
    from rma3c_ray.errors import UserError

    blob = load_policy(checkpoint)
    meta = blob["meta"]
    if meta.get("algo") != "mappo":
        raise UserError(f"{checkpoint!r} holds a {meta.get('algo')!r} policy; use rma3c_ray.orchestration.evaluation for it")
    s = meta["settings"]
    cfg = MAPPOConfig()
    cfg.task, cfg.seed, cfg.train_perturb = meta["task"], seed, perturb
    cfg.hidden, cfg.layer_norm = tuple(s["hidden"]), bool(s["layer_norm"])
    cfg.reward_mode, cfg.episode_len = s["reward_mode"], int(s["episode_len"])
    cfg.d = float(s["d"] if d is None else d)
    cfg.num_env_runners, cfg.num_envs_per_env_runner = 0, int(num_envs)
    cfg.steps_per_iteration = cfg.episode_len * cfg.num_envs_per_env_runner
    cfg.validate()
    runner = MAPPOEnvRunner(config=cfg, worker_index=0)
    runner.module.set_state({POLICY_ID: {k: v.numpy() for k, v in blob["state_dict"].items()}})
    return runner


def evaluate(checkpoint: str, perturb: str = "none", episodes: int = 100, *, seed: int = 0,
             d: float | None = None, num_envs: int = 8) -> np.ndarray:
    """Episode returns (sum over agents and steps) of ``episodes`` test episodes."""
    runner = policy_runner(checkpoint, perturb, seed=seed, d=d, num_envs=num_envs)
    try:
        returns: list[float] = []
        while len(returns) < episodes:
            for ep in runner.sample(num_episodes=min(num_envs, episodes - len(returns))):
                if ep.is_done:
                    returns.append(float(ep.get_return()))
        return np.array(returns[:episodes])
    finally:
        runner.stop()
