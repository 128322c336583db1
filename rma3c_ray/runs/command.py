"""``rma3c-ray train``: its parser and command; the run itself is ``runs.train.train``."""

from __future__ import annotations

import sys

from rma3c_ray.algorithms import ALGORITHMS
from rma3c_ray.argtypes import add_json_flag, print_result, seed_type
from rma3c_ray.envs import TASKS, parse_perturb
from rma3c_ray.errors import NumericalFault, UserError
from rma3c_ray.runs.settings import TrainArgs
from rma3c_ray.runs.tracking import DEFAULT_EXPERIMENT, DEFAULT_TRACKING_URI, TRACKING_ENV


def add_train_parser(sub) -> None:
    p = sub.add_parser("train", help="train one algorithm on one task (local Ray, MLflow tracking)")
    # required, except by --resume --from-run RUN, which takes all three from the run (checked in _cmd_train)
    p.add_argument("--algo", help=f"one of {', '.join(ALGORITHMS)}")
    p.add_argument("--env", help=f"task: one of {', '.join(TASKS)}")
    p.add_argument("--episodes", type=int, help="training budget in episodes")
    p.add_argument("--seed", type=seed_type, default=None, help="default 0; --resume: the run's own")
    p.add_argument("--perturb", default=None, help="training perturbation: none (default) | noise | "
                   "adversary:<RMA3C checkpoint, run directory or MLflow run id>; --resume: the run's own")
    p.add_argument("--config", dest="config_file", help="YAML file of settings (see the algorithm's config)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override one setting (repeatable), e.g. --set warmup_steps=5000")
    p.add_argument("--tracking-uri", default=None,
                   help=f"MLflow store (default ${TRACKING_ENV}, else {DEFAULT_TRACKING_URI}; --resume: the run's own; "
                        f"a store with a password: give it in ${TRACKING_ENV}, not here, where ps shows it)")
    p.add_argument("--experiment", default=None,
                   help=f"MLflow experiment (default {DEFAULT_EXPERIMENT}; --resume: the run's own)")
    p.add_argument("--out", default="runs", help="parent of the run directory (checkpoints, run.json)")
    p.add_argument("--name", help="run directory name (default algo-task-sSEED-mode)")
    p.add_argument("--checkpoint-every", type=int, default=10, help="iterations between checkpoints")
    p.add_argument("--snapshot-every", type=int, default=1,
                   help="with --snapshots: upload every k-th checkpoint (and the final one); a resume elsewhere "
                        "continues from the last uploaded one, and the metrics after it reach MLflow with the "
                        "next upload (default 1: every checkpoint)")
    p.add_argument("--resume", action="store_true",
                   help="continue the run in the run directory (its seed, perturbation and settings come from "
                        "run.json; --episodes may raise its budget)")
    p.add_argument("--snapshots", action="store_true",
                   help="after every checkpoint, upload the run directory (latest checkpoint with its replay buffer) "
                        "to the MLflow run, so that --resume --from-run continues it on another machine; needs an "
                        "artifact store that machine reaches (an mlflow server); a resumed run keeps doing it")
    p.add_argument("--from-run", metavar="RUN_ID", default=None,
                   help="with --resume: rebuild the run directory under --out from that MLflow run's latest "
                        "snapshot (see --snapshots) and continue the run (the same MLflow run); needs the "
                        "checkpoint signing key the run was trained with ($RMA3C_RAY_CHECKPOINT_KEY) or --trust-store")
    p.add_argument("--trust-store", action="store_true",
                   help="with --from-run: restore the snapshot without a signing key; its checkpoints are pickles, so "
                        "whoever can write to the MLflow store could run code here")
    p.add_argument("--num-cpus", type=int, default=None)
    p.add_argument("--address", default=None, help="Ray address (default: start a local cluster)")
    p.add_argument("--quiet", action="store_true")
    add_json_flag(p)
    p.set_defaults(func=_cmd_train)


def _cmd_train(a) -> int:
    # deferred for start-up time: both bring torch (and the loop MLflow), and every command builds this parser
    from rma3c_ray.runs.resolve import resolve_perturb, source_as_given
    from rma3c_ray.runs.train import train

    missing = [f for f, v in (("--algo", a.algo), ("--env", a.env), ("--episodes", a.episodes)) if v is None]
    if missing and not (a.resume and a.from_run):
        raise UserError(f"train needs {', '.join(missing)} (only --resume --from-run RUN takes them from the run)")
    if a.resume:  # seed and perturbation: the run's own (a different one given is refused); a malformed one errs
        seed, perturb = a.seed, (None if a.perturb is None else str(parse_perturb(a.perturb)))
    else:  # a run directory or MLflow run id as chi*'s source: its checkpoint, fixed once for every env runner
        seed, perturb = (0 if a.seed is None else a.seed), resolve_perturb(a.perturb or "none", a.tracking_uri)
    origin = source_as_given(a.perturb, perturb)
    args = TrainArgs(algo=a.algo, env=a.env, episodes=a.episodes, seed=seed, perturb=perturb,
                     config_file=a.config_file, overrides=a.overrides, tracking_uri=a.tracking_uri,
                     experiment=a.experiment, out=a.out, name=a.name, checkpoint_every=a.checkpoint_every,
                     resume=a.resume, num_cpus=a.num_cpus, address=a.address, quiet=a.quiet,
                     mlflow_state=a.snapshots, snapshot_every=a.snapshot_every, from_run=a.from_run,
                     trust_store=a.trust_store, perturb_origin=origin)
    try:
        summary = train(args)
    except NumericalFault as e:
        print(f"rma3c-ray: error: numerical fault, run stopped (marked FAILED in MLflow; last good checkpoint "
              f"kept): {e}", file=sys.stderr)
        return 1
    print_result(summary)
    return 0


def add_register_parser(sub) -> None:
    p = sub.add_parser("register", help="register a trained policy (or RMA3C adversary) in the MLflow model "
                                        "registry, with aliases; use it as models:/NAME@ALIAS")
    p.add_argument("--run-id", required=True, help="MLflow run id of a finished training")
    p.add_argument("--name", required=True, help="registered model name (a new version is added)")
    p.add_argument("--model", choices=("policy", "adversary"), default="policy",
                   help="which of the run's models: the actors (policy) or RMA3C's adversaries (chi*)")
    p.add_argument("--alias", action="append", default=[], metavar="ALIAS",
                   help="set this alias on the new version (repeatable), e.g. chi-cn-s0")
    p.add_argument("--tracking-uri", default=None,
                   help=f"MLflow store (default ${TRACKING_ENV}, else {DEFAULT_TRACKING_URI})")
    add_json_flag(p)
    p.set_defaults(func=_cmd_register)


def _cmd_register(a) -> int:
    from rma3c_ray.runs.models import register  # deferred: MLflow, torch (start-up time)
    from rma3c_ray.runs.tracking import absolute_uri, check_tracking_server, default_tracking_uri

    uri = absolute_uri(a.tracking_uri or default_tracking_uri())
    check_tracking_server(uri)
    out = register(a.run_id, name=a.name, what=a.model, aliases=tuple(a.alias), tracking_uri=uri)
    if not a.json:
        print(f"registered {out['name']} version {out['version']} ({out['model_uri']})"
              + "".join(f"; use it as models:/{out['name']}@{al}" for al in out["aliases"]), file=sys.stderr)
    print_result(out)
    return 0
