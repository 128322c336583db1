"""``rma3c-ray tune``'s parser and command (the search itself: ``orchestration.search``)."""

from __future__ import annotations

from rma3c_ray.argtypes import add_json_flag, name_list, print_result, seed_list, seed_type
from rma3c_ray.orchestration.robust_objective import DEFAULT_TEST_EPISODES, OBJECTIVES
from rma3c_ray.orchestration.search import DEFAULT_EPISODES, DEFAULT_STORAGE, run_search
from rma3c_ray.runs.settings import parse_overrides
from rma3c_ray.runs.tracking import DEFAULT_TRACKING_URI, OPTUNA_ENV, TRACKING_ENV


def add_tune_parser(sub) -> None:
    p = sub.add_parser("tune", help="Optuna hyperparameter search (trials on Ray, tracked in MLflow)")
    p.add_argument("--algo", required=True)
    p.add_argument("--env", required=True)
    p.add_argument("--trials", type=int, required=True, help="new trials to run (0: only report / export)")
    p.add_argument("--episodes", type=int, default=DEFAULT_EPISODES,
                   help=f"training budget of every trial, the same for every algorithm (default {DEFAULT_EPISODES})")
    p.add_argument("--storage", default=None,
                   help=f"Optuna storage URL (sqlite for one machine, an RDB for a cluster; default ${OPTUNA_ENV}, "
                        f"else {DEFAULT_STORAGE}); one with a password: give it in ${OPTUNA_ENV}, not here, where ps "
                        f"shows it")
    p.add_argument("--study", default=None, help="study name (default ALGO-ENV); an existing study continues")
    p.add_argument("--seed", type=seed_type, default=0)
    p.add_argument("--parallel", type=int, default=None, help="trials at once (default: the cluster's CPUs)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="fixed setting for every trial (repeatable)")
    p.add_argument("--tracking-uri", default=None,
                   help=f"MLflow store (default ${TRACKING_ENV}, else {DEFAULT_TRACKING_URI}; one with a password: in "
                        f"${TRACKING_ENV})")
    p.add_argument("--out", default="tune_out", help="parent of the trials' run directories")
    p.add_argument("--address", default=None)
    p.add_argument("--num-cpus", type=int, default=None)
    p.add_argument("--export", default=None, metavar="SWEEP.yaml", help="write the best configuration as a sweep file")
    p.add_argument("--objective", choices=OBJECTIVES, default="train",
                   help="train: the last fifth's training return, with pruning (default); worst-case: per seed the "
                        "minimum test return over --attacks, averaged over --seeds, the clean return beside it, "
                        "no pruning")
    p.add_argument("--perturb", default="none", help="training perturbation of every trial: none (default) | noise")
    p.add_argument("--seeds", type=seed_list, default=None, metavar="S,S,...",
                   help="worst-case: the seeds each trial trains and tests (default: --seed)")
    p.add_argument("--attacks", type=name_list, default=None, metavar="A,A,...",
                   help="worst-case: the per-state attacks, at the trial's d and threat model (default: all the "
                        "algorithm's)")
    p.add_argument("--test-episodes", type=int, default=None,
                   help=f"worst-case: test episodes per attack and seed (default {DEFAULT_TEST_EPISODES})")
    p.add_argument("--quiet", action="store_true")
    add_json_flag(p)
    p.set_defaults(func=_cmd_tune)


def _cmd_tune(a) -> int:
    summary = run_search(a.algo, a.env, a.trials, episodes=a.episodes, storage=a.storage, study=a.study, seed=a.seed,
                         parallel=a.parallel, settings=parse_overrides(a.overrides), tracking_uri=a.tracking_uri,
                         out=a.out, address=a.address, num_cpus=a.num_cpus, export=a.export, quiet=a.quiet,
                         objective=a.objective, perturb=a.perturb, seeds=a.seeds, attacks=a.attacks,
                         test_episodes=a.test_episodes)
    print_result(summary)
    return 0
