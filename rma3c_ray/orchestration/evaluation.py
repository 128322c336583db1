"""Evaluate a trained policy (any registered algorithm) under a test perturbation, in paper reward units.

The policy comes from the checkpoint's ``policy.pt``; the algorithm that wrote it supplies the runner that acts
with it (``AlgoSpec.policy_runner``, a ``PolicyRunner`` of ``rma3c_ray.algorithms.common.family``). The test
perturbation is ``none``, ``noise`` (w/ N, same budget d) or ``adversary:<RMA3C checkpoint>`` (w/ chi*). An
RMA3C policy is tested WITHOUT its own adversary unless that is the test perturbation. Actions are sampled
(Gumbel-softmax for the MADDPG family, as openai/maddpg does at test time; MAPPO's categorical policy).
"""

from __future__ import annotations

import time

import numpy as np
import ray
from mlflow.entities import Metric

from rma3c_ray.algorithms import get_algorithm
from rma3c_ray.errors import UserError
from rma3c_ray.perturbation.chi_star import load_policy
from rma3c_ray.runs.settings import build_config


def policy_runner(checkpoint: str, perturb: str = "none", *, seed: int = 0, d: float | None = None,
                  num_envs: int = 8, threat: dict | None = None, attack: dict | None = None):
    """A local runner acting with the checkpoint's policy under ``perturb`` (``episode_returns``, ``stop``):
    a ``--perturb`` spec or a per-state attack (``perturbation.attacks.ATTACKS``, ``attack``: its steps and step
    size); ``threat``: threat-model settings over the policy's own (``envs.threat``)."""
    blob = load_policy(checkpoint)
    kw = {k: v for k, v in (("threat", threat), ("attack", attack)) if v}
    return get_algorithm(blob["meta"].get("algo")).policy_runner(blob, perturb, seed=seed, d=d, num_envs=num_envs,
                                                                 **kw)


def evaluate(checkpoint: str, perturb: str = "none", episodes: int = 100, *, seed: int = 0,
             d: float | None = None, num_envs: int = 8, threat: dict | None = None,
             attack: dict | None = None) -> np.ndarray:
    """Episode returns (sum over agents and steps) of ``episodes`` test episodes (any registered algorithm)."""
    runner = policy_runner(checkpoint, perturb, seed=seed, d=d, num_envs=num_envs, threat=threat, attack=attack)
    try:
        return runner.episode_returns(episodes)
    finally:
        runner.stop()


BR_FIXED = ("hidden", "reward_mode", "episode_len", "d", "train_actors")  # the policy's, or the method's own


def best_response_untrained(br_episodes: int, policy_settings: dict, br_settings: dict | None = None) -> str | None:
    """Why a best-response adversary trained ``br_episodes`` episodes against a policy with ``policy_settings``
    would still be untrained (inside the replay warm-up of RMA3C's defaults, or of ``br_settings``, which
    ``train_best_response`` uses, on the policy's episode length), or None. The sweep and ``evaluate`` refuse
    such a budget up front; a ``br_settings`` name RMA3C does not have, or one the policy fixes, is a UserError."""
    cfg = get_algorithm("rma3c").make_config()
    fixed = sorted(set(br_settings or {}) & set(BR_FIXED))
    if fixed:
        raise UserError(f"{', '.join(fixed)}: set by the policy under test (or by the method), not by br_settings")
    cfg.settings(**(br_settings or {}))
    cfg.episode_len = policy_settings.get("episode_len", cfg.episode_len)
    if not cfg.no_update_reason(br_episodes):
        return None
    need = cfg.warmup_episodes()
    return (f"a best-response adversary trained {br_episodes} episodes is untrained: its replay warm-up is "
            f"{cfg.warmup_steps} transitions ({need} episodes); give at least {need}")


def train_best_response(checkpoint: str, out_dir: str, *, episodes: int = 2000, seed: int = 0,
                        d: float | None = None, settings: dict | None = None, progress=None,
                        threat: dict | None = None, save_at: tuple = ()) -> str:
    """Train a fresh RMA3C adversary against the FROZEN policy of ``checkpoint`` (the adversaries' MDP of
    Prop 4.1, solved approximately with RMA3C's adversary update: critic steps + adversary ascent steps,
    actors fixed), under the policy's threat model (``threat`` over it). Returns a checkpoint directory whose
    policy.pt holds that adversary (usable as ``adversary:<dir>``). ``save_at``: episode counts at which a
    copy is also saved to ``<out_dir>_at<episodes>`` (the best-response budget curve). Needs Ray initialised."""
    blob = load_policy(checkpoint)
    meta = blob["meta"]
    spec = get_algorithm(meta.get("algo"))
    if spec.no_best_response:
        raise UserError(f"best-response is not available for {spec.name.upper()}: {spec.no_best_response}; "
                        f"test it under noise or adversary:<RMA3C checkpoint>")
    reason = best_response_untrained(episodes, meta["settings"], settings)
    if reason:
        raise UserError(reason)
    s = {k: v for k, v in meta["settings"].items()
         if k in ("hidden", "reward_mode", "episode_len", "perturb_scope", "d_units", "attacked_agents")}
    s.update(threat or {})
    s["d"] = meta["settings"]["d"] if d is None else d
    s.update(settings or {})
    s["train_actors"] = False
    cfg = build_config("rma3c", meta["task"], seed, "none", s)
    algo = cfg.build_algo()
    pending = sorted(int(e) for e in save_at)
    try:
        algo.load_actors({k: v for k, v in blob["state_dict"].items() if not k.startswith("nets.critics.")})
        while algo.counters["episodes"] < episodes:
            fam = algo.train()["family"]
            if progress:
                progress(fam)
            while pending and algo.counters["episodes"] >= pending[0]:
                algo.save_to_path(f"{out_dir}_at{pending.pop(0)}")
        return algo.save_to_path(str(out_dir))
    finally:
        algo.stop()


SELECT_SEED_OFFSET = 10_000_000  # restarts are ranked on episodes of these seeds, which no test run uses


def strongest_adversary(checkpoint: str, adversaries: list, *, episodes: int, seed: int, d: float | None = None,
                        threat: dict | None = None) -> tuple[int, list[float]]:
    """(index of the strongest of ``adversaries`` (best-response checkpoint directories), every one's mean):
    each ranked on ``episodes`` selection episodes from seed ``seed + SELECT_SEED_OFFSET``, disjoint from the test
    seeds. Ranking on the test episodes themselves would report the minimum of noisy means, an estimate biased
    below the chosen adversary's true return; testing the chosen one afresh is unbiased for it."""
    means = [float(evaluate(checkpoint, f"adversary:{a}", episodes, seed=seed + SELECT_SEED_OFFSET, d=d,
                            threat=threat).mean()) for a in adversaries]
    return int(np.argmin(means)), means


def _eval_run(checkpoint, perturb, episodes, seed, d, threat=None, attack=None):
    return evaluate(checkpoint, perturb, episodes, seed=seed, d=d, threat=threat, attack=attack)


def evaluate_protocol(checkpoint: str, perturb: str = "none", *, episodes: int = 2000, runs: int = 10,
                      seed: int = 0, d: float | None = None, parallel: bool = True, progress=None,
                      threat: dict | None = None, attack: dict | None = None) -> dict:
    """The paper's test protocol: ``runs`` independent test runs of ``episodes`` episodes each (different
    seeds), in parallel as Ray tasks when Ray is initialised. Returns mean/std over all episodes and over
    the runs' means, in paper reward units. ``progress(done, runs, run_mean)`` is called as each run ends.
    ``threat`` / ``attack``: see ``policy_runner``."""
    seeds = [seed + 1000 * r for r in range(runs)]
    if parallel and ray.is_initialized():
        task = ray.remote(num_cpus=1)(_eval_run)
        refs = [task.remote(checkpoint, perturb, episodes, s, d, threat, attack) for s in seeds]
        index, results, left = {r: i for i, r in enumerate(refs)}, {}, list(refs)
        while left:  # in completion order, for progress; the result keeps the seeds' order
            ready, left = ray.wait(left, num_returns=1)
            results[index[ready[0]]] = ray.get(ready[0])
            if progress is not None:
                progress(len(results), runs, float(results[index[ready[0]]].mean()))
        per_run = [results[i] for i in range(runs)]
    else:
        per_run = []
        for s in seeds:
            per_run.append(_eval_run(checkpoint, perturb, episodes, s, d, threat, attack))
            if progress is not None:
                progress(len(per_run), runs, float(per_run[-1].mean()))
    allr = np.concatenate(per_run)
    means = np.array([r.mean() for r in per_run])
    return {"perturb": perturb, "episodes": int(episodes), "runs": int(runs),
            "mean": float(allr.mean()), "std_episodes": float(allr.std()),
            "std_runs": float(means.std()), "run_means": means.tolist()}


def result_metrics(k: str, res: dict) -> list:
    """A test result as MLflow metrics ``test/<k>/...`` (step 0; ``run_mean`` at step r): what the report reads."""
    ts = int(time.time() * 1000)
    ms = [Metric(f"test/{k}/{name}", float(res[src]), ts, 0) for name, src in
          (("mean", "mean"), ("std_episodes", "std_episodes"), ("std_runs", "std_runs"),
           ("episodes", "episodes"), ("runs", "runs"))]
    ms += [Metric(f"test/{k}/run_mean", float(v), ts, r) for r, v in enumerate(res["run_means"])]
    return ms
