"""``rma3c-ray tune --objective worst-case``: a trial scored by its policies' robustness, not their training return.

Issue #32 asks the baselines to get the tuning effort the robust variants got, with the objective the comparison
itself uses: a trial trains once per seed of ``--seeds`` (under ``--perturb``: MADDPG w/ N trains under noise),
tests each policy clean and under each per-state attack of ``--attacks`` (``test_episodes`` episodes each), and
scores

    objective = mean over seeds of (min over the attacks of the attack's test mean),

the robustness table's per-seed worst case restricted to the per-state attacks. The clean return is recorded
beside it (the trial's user attributes; each seed's MLflow run holds its tests under the sweep's metric names),
so a configuration that buys its worst case with its clean return shows it. The tests play episodes of their own
seeds (``TEST_SEED_OFFSET``), which no sweep test plays: a configuration chosen on them is then reported on
episodes that did not choose it.

Pruning is off for this objective: the only intermediate values are clean training returns, and stopping a trial
on them would favour clean return over robustness, the opposite of what the search is for. The best response is
not an attack here: at a budget that makes it strong (docs/results/br_budget) it costs about 21 CPU-minutes per
policy, more than the training it scores.
"""

from __future__ import annotations

import json

from rma3c_ray.errors import UserError
from rma3c_ray.orchestration.evaluate_cli import ATTACKS as PER_STATE  # the per-state attacks, without torch
from rma3c_ray.orchestration.sweep.spec import EVAL_METRIC_KEY

OBJECTIVES = ("train", "worst-case")
DEFAULT_TEST_EPISODES = 400
TEST_SEED_OFFSET = 300_000  # sweeps test from 100_000 + seed (+ 1000 per run), restarts select from 10_100_000


def objective_record(spec, objective: str, perturb: str, seed: int, seeds: list | None, attacks: list | None,
                     test_episodes: int | None) -> dict:
    """The study's objective as checked, pinned and recorded: ``{"objective", "perturb"}`` and, for
    ``worst-case``, its ``seeds``, ``attacks`` and ``test_episodes``. Bad input is a UserError."""
    if objective not in OBJECTIVES:
        raise UserError(f"--objective must be one of {', '.join(OBJECTIVES)}, got {objective!r}")
    if perturb not in ("none", "noise"):
        raise UserError(f"--perturb must be none or noise (a trial trains one policy per seed), got {perturb!r}")
    rec = {"objective": objective, "perturb": perturb}
    if objective == "train":
        extra = [f for f, v in (("--seeds", seeds), ("--attacks", attacks), ("--test-episodes", test_episodes))
                 if v is not None]
        if extra:
            raise UserError(f"{extra[0]} belongs to --objective worst-case (the training return has no tests)")
        return rec
    if isinstance(attacks, str) or isinstance(seeds, str):
        raise UserError("--attacks and --seeds take lists (A,A,... and S,S,... on the command line)")
    if any(isinstance(x, bool) or not isinstance(x, int) or not 0 <= x < 2**32 for x in seeds or ()):
        raise UserError(f"--seeds: each seed must be an integer in [0, 2**32), got {seeds!r}")
    seeds = [seed] if seeds is None else sorted(seeds)
    if not seeds or len(set(seeds)) != len(seeds):
        raise UserError(f"--seeds must name distinct seeds, got {','.join(map(str, seeds))}")
    attacks = list(spec.attacks) if attacks is None else list(attacks)
    for a in attacks:
        if a not in PER_STATE:
            raise UserError(f"--attacks takes per-state attacks ({', '.join(PER_STATE)}), got {a!r}"
                            + (": a best response per trial costs more than the training it scores"
                               if a == "best-response" else ""))
        if a not in spec.attacks:
            raise UserError(f"the {a} attack is not available for {spec.name.upper()} policies (its attacks: "
                            f"{', '.join(spec.attacks)})")
    if not attacks or len(set(attacks)) != len(attacks):
        raise UserError(f"--attacks must name distinct attacks, got {','.join(attacks)}")
    attacks = sorted(attacks, key=PER_STATE.index)  # the same set pins the same study in any order
    test_episodes = DEFAULT_TEST_EPISODES if test_episodes is None else test_episodes
    if isinstance(test_episodes, bool) or not isinstance(test_episodes, int) or test_episodes < 1:
        raise UserError(f"--test-episodes must be a positive integer, got {test_episodes!r}")
    return {**rec, "seeds": seeds, "attacks": attacks, "test_episodes": test_episodes}


def pinned(rec: dict) -> str:
    """The record as the study pins it (a study made before objectives were recorded reads as LEGACY)."""
    return json.dumps(rec, sort_keys=True)


LEGACY = pinned({"objective": "train", "perturb": "none"})


def worst_case_score(rec: dict, train_seed, tracking_uri: str) -> dict:
    """Train one policy per seed (``train_seed(seed) -> train summary``: the trial's training, run by the
    caller), test each, and score the trial; returns ``{"value", "clean", "worst_case", "per_seed"}``.
    ``per_seed[i]``: that seed's clean and per-attack test means, and which attack was its worst."""
    from mlflow.tracking import MlflowClient  # deferred: MLflow, torch and RLlib are slow to import

    from rma3c_ray.orchestration.evaluation import evaluate_protocol, result_metrics  # deferred: torch, RLlib

    client = MlflowClient(tracking_uri)
    per_seed = []
    for seed in rec["seeds"]:
        summary = train_seed(seed)
        means = {}
        for mode in ("none", *rec["attacks"]):
            res = evaluate_protocol(summary["checkpoint"], mode, episodes=rec["test_episodes"], runs=1,
                                    seed=TEST_SEED_OFFSET + seed, parallel=False)
            key = EVAL_METRIC_KEY[mode]  # the sweep's metric names
            client.log_batch(summary["run_id"], metrics=result_metrics(key, res))
            client.set_tag(summary["run_id"], f"test/{key}/protocol", f"1x{rec['test_episodes']}")
            client.set_tag(summary["run_id"], f"test/{key}/seed", str(TEST_SEED_OFFSET + seed))
            means[mode] = res["mean"]
        worst = min(rec["attacks"], key=lambda a: means[a])
        # not test/worst/...: a report would read that as one more attack
        client.log_metric(summary["run_id"], "tune/worst_case", means[worst])
        client.set_tag(summary["run_id"], "tune/worst_attack", worst)
        per_seed.append({"seed": seed, "clean": means["none"], "attacks": {a: means[a] for a in rec["attacks"]},
                         "worst_attack": worst, "worst_case": means[worst], "run_id": summary["run_id"]})
    n = len(per_seed)
    worst_case = sum(p["worst_case"] for p in per_seed) / n
    return {"value": worst_case, "worst_case": worst_case, "clean": sum(p["clean"] for p in per_seed) / n,
            "per_seed": per_seed}
