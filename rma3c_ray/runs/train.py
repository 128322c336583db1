"""One training run on a local Ray cluster, tracked in MLflow, checkpointed, resumable: ``train(TrainArgs)``.

The pieces: ``settings`` (TrainArgs, --config / --set, the algorithm config), ``rundir`` (the run directory
and its lock), ``resume`` (what a resume may not change), ``loop`` (the training loop's phases), ``metrics``
(what reaches MLflow, and when), ``tracking`` (the MLflow store), ``command`` (``rma3c-ray train``).
"""

from __future__ import annotations

from pathlib import Path

from rma3c_ray.argtypes import safe_name
from rma3c_ray.errors import UserError
from rma3c_ray.runs.loop import run_training
from rma3c_ray.runs.resume import refuse_changes_on_resume
from rma3c_ray.runs.rundir import RunDir, ensure_writable
from rma3c_ray.runs.settings import TrainArgs, build_config, given_settings, parse_overrides
from rma3c_ray.runs.tracking import (DEFAULT_EXPERIMENT, absolute_uri, check_tracking_server, default_tracking_uri,
                                     export_secret, redact, reveal)
from rma3c_ray.runs.transport import STATE_TAG, check_snapshot_trust, download_run_dir

# Still imported from here by modules outside the runs layer; their home is runs.settings / runs.rundir.
_parse_overrides = parse_overrides
__all__ = ["TrainArgs", "train", "RunDir", "build_config"]


def train(args: TrainArgs) -> dict:
    """Run (or resume) one training; returns a summary dict."""
    if not (args.episodes is None and args.from_run) and (not isinstance(args.episodes, int) or args.episodes < 1):
        raise UserError(f"--episodes must be a positive integer, got {args.episodes!r}")
    if args.checkpoint_every < 1:
        raise UserError(f"--checkpoint-every must be >= 1, got {args.checkpoint_every}")
    if isinstance(args.snapshot_every, bool) or not isinstance(args.snapshot_every, int) or args.snapshot_every < 1:
        raise UserError(f"--snapshot-every must be an integer >= 1, got {args.snapshot_every!r}")
    if args.name is not None and safe_name(args.name) is None:  # it becomes a directory under --out
        raise UserError(f"--name must be letters, digits, '_', '-' or '.' (not first), at most 128, got {args.name!r}")
    if args.from_run is not None:
        if not args.resume:
            raise UserError("--from-run continues a run: give it with --resume")
        _fetch_run_dir(args)
    run_dir = RunDir(Path(args.out).resolve() / args.run_name())
    if args.resume:
        meta = _take_the_runs_own(args, run_dir)
        settings = meta["settings"]
    else:
        meta, settings = None, _start_new(args, run_dir)
    args.tracking_uri = absolute_uri(args.tracking_uri or default_tracking_uri())
    export_secret(args.tracking_uri)  # the env runners and learners (Ray workers) inherit it
    args.experiment = args.experiment or DEFAULT_EXPERIMENT
    cfg = build_config(args.algo, args.env, args.seed, args.perturb, settings)

    ensure_writable(run_dir.root, "run directory")
    with run_dir.lock():
        return run_training(args, run_dir, meta, settings, cfg)


def _take_the_runs_own(args: TrainArgs, run_dir: RunDir) -> dict:
    """A resume: ``args`` take the run's algorithm, task, seed, perturbation, MLflow store and experiment (another
    one given is refused); returns its run.json."""
    if not run_dir.meta_file.exists():
        raise UserError(f"nothing to resume at {run_dir.root} (no run.json); start without --resume")
    meta = run_dir.read_meta()
    refuse_changes_on_resume(args, meta, run_dir.root.name)
    args.mlflow_state = args.mlflow_state or bool(meta.get("snapshots"))  # a run with snapshots keeps taking them
    args.algo, args.env, args.seed, args.perturb = meta["algo"], meta["env"], meta["seed"], meta["perturb"]
    # the run's own MLflow store and experiment (a resume from elsewhere used to open ./mlflow.db)
    args.tracking_uri = reveal(meta["tracking_uri"]) if meta.get("tracking_uri") else args.tracking_uri
    args.experiment = meta.get("experiment") or args.experiment
    args.episodes = max(args.episodes, meta["episodes"]) if args.episodes else meta["episodes"]
    return meta


def _fetch_run_dir(args: TrainArgs) -> None:
    """``--resume --from-run ID``: the run directory of MLflow run ID under --out (named --name, else the run's
    name), rebuilt from the run's latest snapshot (``runs.transport``). A directory here that holds the same run
    at the snapshot's checkpoint or later is used as it is (the fast path); one holding another run is refused."""
    from mlflow.tracking import MlflowClient  # deferred: MLflow is slow to import

    uri = absolute_uri(reveal(args.tracking_uri) if args.tracking_uri else default_tracking_uri())
    check_tracking_server(uri)
    try:
        run = MlflowClient(uri).get_run(args.from_run)
    except Exception as e:  # noqa: BLE001 - unknown id, unusable store
        raise UserError(f"no MLflow run {args.from_run!r} in {redact(uri)}: "
                        f"{str(e).strip().splitlines()[0][:160]}") from None
    tag = run.data.tags.get(STATE_TAG)
    if not tag:
        raise UserError(f"MLflow run {args.from_run} has no run-directory snapshot (train with --snapshots "
                        "to continue a run on another machine)")
    args.name = args.name or run.info.run_name
    if safe_name(args.name) is None:
        raise UserError(f"MLflow run {args.from_run} is named {args.name!r}, not a directory name; pass --name")
    run_dir = RunDir(Path(args.out).resolve() / args.name)
    if run_dir.meta_file.exists():
        here = run_dir.read_meta().get("mlflow_run_id")
        if here != args.from_run:
            raise UserError(f"{run_dir.root} holds another run (MLflow run {here}); pass another --out or --name")
        latest = run_dir.latest()
        if latest is not None and latest.name >= tag.split()[1]:
            return  # this machine's directory is as far as the snapshot (names ckpt_<iteration>: they sort)
        with run_dir.lock():  # refused while a live process trains it; the rebuild below replaces it
            pass
    check_snapshot_trust(args.trust_store, f"--from-run {args.from_run}")  # before anything is written here
    ensure_writable(run_dir.root.parent, "--out directory")
    download_run_dir(MlflowClient(uri), run, run_dir, args.trust_store)
    run_dir.write_meta({**run_dir.read_meta(), "tracking_uri": redact(uri), "snapshots": True})  # the store it came
    #                                                                      from; it travels on with snapshots


def _start_new(args: TrainArgs, run_dir: RunDir) -> dict:
    """A new run: the defaults of what was not given; returns its settings."""
    if run_dir.meta_file.exists():
        raise UserError(f"run directory {run_dir.root} already holds a run; use --resume or another --name")
    args.seed = 0 if args.seed is None else args.seed
    args.perturb = args.perturb or "none"
    return given_settings(args)
