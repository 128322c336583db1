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
from rma3c_ray.runs.tracking import DEFAULT_EXPERIMENT, absolute_uri, default_tracking_uri, export_secret, reveal

# Still imported from here by modules outside the runs layer; their home is runs.settings / runs.rundir.
_parse_overrides = parse_overrides
__all__ = ["TrainArgs", "train", "RunDir", "build_config"]


def train(args: TrainArgs) -> dict:
    """Run (or resume) one training; returns a summary dict."""
    if not isinstance(args.episodes, int) or args.episodes < 1:
        raise UserError(f"--episodes must be a positive integer, got {args.episodes!r}")
    if args.checkpoint_every < 1:
        raise UserError(f"--checkpoint-every must be >= 1, got {args.checkpoint_every}")
    if args.name is not None and safe_name(args.name) is None:  # it becomes a directory under --out
        raise UserError(f"--name must be letters, digits, '_', '-' or '.' (not first), at most 128, got {args.name!r}")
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
    args.algo, args.env, args.seed, args.perturb = meta["algo"], meta["env"], meta["seed"], meta["perturb"]
    # the run's own MLflow store and experiment (a resume from elsewhere used to open ./mlflow.db)
    args.tracking_uri = reveal(meta["tracking_uri"]) if meta.get("tracking_uri") else args.tracking_uri
    args.experiment = meta.get("experiment") or args.experiment
    args.episodes = max(args.episodes, meta["episodes"]) if args.episodes else meta["episodes"]
    return meta


def _start_new(args: TrainArgs, run_dir: RunDir) -> dict:
    """A new run: the defaults of what was not given; returns its settings."""
    if run_dir.meta_file.exists():
        raise UserError(f"run directory {run_dir.root} already holds a run; use --resume or another --name")
    args.seed = 0 if args.seed is None else args.seed
    args.perturb = args.perturb or "none"
    return given_settings(args)
