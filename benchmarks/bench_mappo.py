"""MAPPO training throughput at its default settings next to RLlib's stock PPO on the same task, same process.

Both run one in-process env runner with ``num_envs_per_env_runner`` (8) copies of the task with discrete actions,
``steps_per_iteration`` (3200) env steps per iteration, a shared policy over the agents, the same optimiser
settings (lr 7e-4, 10 epochs over the whole batch as ONE minibatch, clip 0.2, entropy 0.01, grad clip 10,
gamma 0.99, lambda 0.95, no KL term) and hidden [64] ReLU. What differs is exactly what MAPPO adds: the
learner-only centralized value on the true joint observation (assembled from the episodes' infos), GAE from it,
value normalisation, the clipped Huber value loss, LayerNorm. Stock PPO uses its default module (separate
actor and critic MLPs, each on the agent's own observation).

Both live in this process and share its torch thread count (``--threads``, default 1: MAPPO's env runner sets
one thread, as the family's JointEnvRunner does; stock PPO gets the same). The two algorithms alternate iteration
by iteration (after one warm-up iteration each), so a load change on the machine hits both. The report gives env
steps/s (median over iterations, end-to-end ``train()`` wall time) for each, the ratio MAPPO / stock PPO, MAPPO's
learning share of an iteration, and the latest episode return (paper units, sum over agents and steps; MAPPO's
over the last iteration's episodes, PPO's RLlib's 100-episode window) for reference.

    python benchmarks/bench_mappo.py [--task cn] [--iters 10] [--steps 3200] [--envs 8] [--quick]

``--quick``: 2 iterations of 400 env steps: a check that it runs, not a measurement.
"""

from __future__ import annotations

import argparse
import statistics
import time


def stock_ppo(task: str, steps: int, envs: int, seed: int):
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.core.rl_module.default_model_config import DefaultModelConfig

    from rma3c_ray.algorithms.mappo.config import MAPPOConfig
    from rma3c_ray.envs.rllib_env import register

    ref = MAPPOConfig()
    ref.task = task
    info = ref.task_info()
    rows = len(info["agents"]) * (steps + steps // ref.episode_len)  # agent rows + one bootstrap row per chunk
    cfg = (PPOConfig()
           .environment(register(), env_config={"task": task, "reward_mode": "paper", "max_cycles": ref.episode_len,
                                                "action_mode": "discrete"})
           .multi_agent(policies={"shared"}, policy_mapping_fn=lambda aid, ep, **kw: "shared")
           .env_runners(num_env_runners=0, num_envs_per_env_runner=envs)
           .training(lr=ref.actor_lr, gamma=ref.gamma, lambda_=ref.lambda_, clip_param=ref.clip_param,
                     num_epochs=ref.num_epochs, minibatch_size=rows, entropy_coeff=ref.entropy_coeff,
                     grad_clip=ref.grad_clip, use_kl_loss=False, vf_loss_coeff=1.0, train_batch_size_per_learner=steps)
           .rl_module(model_config=DefaultModelConfig(fcnet_hiddens=list(ref.hidden), fcnet_activation="relu"))
           .debugging(seed=seed)
           # PPO's validate() compares minibatch_size (agent rows) with train_batch_size_per_learner (env steps):
           # one minibatch of all 3 x (3200 + 128) rows trips it, so its errors become warnings here
           .experimental(_validate_config=False))
    return cfg.build_algo()


def mappo(task: str, steps: int, envs: int, seed: int):
    from rma3c_ray.algorithms.mappo import MAPPOConfig

    cfg = MAPPOConfig()
    cfg.task, cfg.seed, cfg.steps_per_iteration, cfg.num_envs_per_env_runner = task, seed, steps, envs
    cfg.validate()
    return cfg.build_algo()


def _ppo_step(algo):
    from ray.rllib.utils.metrics import ENV_RUNNER_RESULTS, EPISODE_RETURN_MEAN, NUM_ENV_STEPS_SAMPLED

    t0 = time.perf_counter()
    r = algo.train()
    dt = time.perf_counter() - t0
    er = r[ENV_RUNNER_RESULTS]
    return er[NUM_ENV_STEPS_SAMPLED], dt, er.get(EPISODE_RETURN_MEAN)


def _mappo_step(algo):
    t0 = time.perf_counter()
    fam = algo.train()["family"]
    dt = time.perf_counter() - t0
    return fam["env_steps"], dt, fam.get("episode_return_mean"), fam["learn_s"]


def main():
    import ray

    ap = argparse.ArgumentParser()
    ap.add_argument("--task", default="cn")
    ap.add_argument("--iters", type=int, default=10, help="timed iterations per algorithm (after 1 warm-up)")
    ap.add_argument("--steps", type=int, default=3200, help="env steps per iteration (MAPPO default 3200)")
    ap.add_argument("--envs", type=int, default=8, help="env copies per env runner (MAPPO default 8)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=1,
                    help="torch threads of the (shared) driver process; MAPPO's env runner sets 1 (family default)")
    ap.add_argument("--quick", action="store_true", help="2 iterations of 400 env steps: check that it runs")
    args = ap.parse_args()
    if args.quick:
        args.iters, args.steps = 2, 400
    import torch

    torch.set_num_threads(args.threads)
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, configure_logging=False)
    try:
        a_mappo = mappo(args.task, args.steps, args.envs, args.seed)
        a_ppo = stock_ppo(args.task, args.steps, args.envs, args.seed)
        try:
            _mappo_step(a_mappo)
            _ppo_step(a_ppo)  # warm-up: first iteration builds and resets everything
            m_sps, p_sps, m_learn, m_ret, p_ret = [], [], [], [], []
            for _ in range(args.iters):
                steps, dt, ret, learn = _mappo_step(a_mappo)
                m_sps.append(steps / dt)
                m_learn.append(learn / dt)
                m_ret.append(ret)
                steps, dt, ret = _ppo_step(a_ppo)
                p_sps.append(steps / dt)
                p_ret.append(ret)
        finally:
            a_mappo.stop()
            a_ppo.stop()
    finally:
        ray.shutdown()
    m, p = statistics.median(m_sps), statistics.median(p_sps)
    print(f"task {args.task}: {args.steps} env steps/iteration, {args.envs} envs, {args.iters} timed iterations each, "
          f"alternating, same process, {torch.get_num_threads()} torch thread(s)")
    print(f"{'algo':10s} {'env steps/s (median)':>21s} {'min':>7s} {'max':>7s} {'last return':>12s}")
    print(f"{'mappo':10s} {m:21.0f} {min(m_sps):7.0f} {max(m_sps):7.0f} {m_ret[-1]:12.1f}")
    print(f"{'stock ppo':10s} {p:21.0f} {min(p_sps):7.0f} {max(p_sps):7.0f} {p_ret[-1]:12.1f}")
    print(f"ratio mappo / stock ppo: {m / p:.2f}   (mappo learning share of an iteration: "
          f"{statistics.median(m_learn):.0%})")


if __name__ == "__main__":
    main()
