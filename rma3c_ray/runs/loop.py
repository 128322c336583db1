"""The training loop of one run, in its phases: open the MLflow experiment, start Ray, copy chi*, restore the
latest checkpoint, start or continue the MLflow run, iterate to the episode budget (metrics logged after the
checkpoint that holds them, the adversary-collapse note), then finish, or tag the error."""

from __future__ import annotations

import json
import os
import shutil
import sys
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

import mlflow

from rma3c_ray.checkpoints import write_manifest
from rma3c_ray.errors import UserError
from rma3c_ray.perturbation.chi_star import POLICY_FILE
from rma3c_ray.perturbation.spec import parse_perturb
from rma3c_ray.runs.metrics import PENDING_FILE, WINDOW, WINDOW_FILE, MetricLog, log_checkpoint, log_curve
from rma3c_ray.runs.models import log_models
from rma3c_ray.runs.ray_utils import init_ray
from rma3c_ray.runs.rundir import CHI_STAR_DIR, RunDir
from rma3c_ray.runs.settings import TrainArgs, config_params
from rma3c_ray.runs.tracking import close_dead_runs, code_version, open_experiment, owner_tags, redact
from rma3c_ray.runs.transport import upload_run_dir

# RMA3C: the adversary counts as collapsed to a constant +-d shift when its perturbation barely varies over the
# batch while nearly every coordinate sits in the flat part of the tanh (see core.update.adversary_diagnostics)
COLLAPSE_SPREAD, COLLAPSE_SATURATION = 0.05, 0.95


def adversary_collapse_note(metrics: dict) -> str | None:
    """A warning when an RMA3C iteration's adversary diagnostics say its perturbation is a constant +-d shift."""
    spread, sat = metrics.get("adversary_spread"), metrics.get("adversary_saturation")
    if spread is None or sat is None or not (spread < COLLAPSE_SPREAD and sat > COLLAPSE_SATURATION):
        return None
    return (f"the adversary has collapsed to a constant shift of +-d ({sat:.0%} of coordinates saturated, spread "
            f"{spread:.3f}); the actor can undo a constant shift, so the training return under it says nothing "
            f"about robustness: test the policy with rma3c-ray evaluate (none, noise, best-response)")


@dataclass
class _Restored:
    """What a resumed run takes back from its latest checkpoint, besides the algorithm's own state."""
    window: deque = field(default_factory=lambda: deque(maxlen=WINDOW))  # returns of the last WINDOW episodes
    unsent: list = field(default_factory=list)  # metrics the checkpoint holds that a killed process may not have logged
    path: str | None = None


def run_training(args: TrainArgs, run_dir: RunDir, meta: dict | None, settings: dict, cfg) -> dict:
    """One run's phases, in order (``train`` validated the arguments and holds the run directory's lock).
    ``meta``: the run.json of a resumed run, None for a new one."""
    mlflow.set_tracking_uri(args.tracking_uri)
    client, exp_id = open_experiment(args.tracking_uri, args.experiment)
    init_ray(args.address, args.num_cpus)
    close_dead_runs(client, exp_id, keep=meta["mlflow_run_id"] if meta else None)
    source = _copy_chi_star(args, cfg, run_dir) if meta is None else None
    algo = cfg.build_algo()
    restored = _restore(algo, run_dir) if meta is not None else _Restored()
    if meta is not None:
        _continue_mlflow_run(client, args, run_dir, meta, restored.path)
    else:
        _start_mlflow_run(args, run_dir, exp_id, settings, cfg, source)
    run_id = mlflow.active_run().info.run_id
    if meta is None and args.mlflow_state:  # from the start, so that a resume elsewhere finds its run.json
        upload_run_dir(client, run_id, run_dir)
    summary = {"run_id": run_id, "run_dir": str(run_dir.root), "resumed_from": restored.path}
    log = MetricLog(client, run_id)
    log.send_unsent(restored.unsent)
    collapsed = "adversary_collapsed" in client.get_run(run_id).data.tags  # a resumed run keeps the first one
    return _train_and_finish(args, run_dir, algo, log, restored.window, collapsed, summary)


# ------------------------------------------------------------------------------------------ before the loop
ORIGIN_FILE = "origin.json"


def keep_chi_star(source: str, dst: Path, origin: dict | None = None) -> Path:
    """Copy the frozen chi* a baseline trains against into its own run directory (policy.pt + manifest, written
    aside and renamed into place). The source checkpoint may go later (its run rotates its checkpoints when it
    trains on): restarted env runners and ``--resume`` still find the same adversaries. ``origin``: where the
    adversaries come from (a sweep's copy: its trial and run), kept as ``origin.json`` under the manifest."""
    src = Path(source)
    src = src / POLICY_FILE if src.is_dir() else src
    tmp = dst.with_name(dst.name + ".tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    shutil.copy2(src, tmp / POLICY_FILE)
    if origin is not None:
        (tmp / ORIGIN_FILE).write_text(json.dumps(origin, indent=1, sort_keys=True))
    write_manifest(tmp)
    shutil.rmtree(dst, ignore_errors=True)
    os.replace(tmp, dst)
    return dst


def _copy_chi_star(args: TrainArgs, cfg, run_dir: RunDir) -> str | None:
    """A new "w/ chi*" run trains against a copy of its own (``keep_chi_star``); returns the source it copied.
    ``adversary:random[:seed]`` has no file to copy: its seed rebuilds the same frozen adversary anywhere."""
    spec = parse_perturb(args.perturb)
    if spec.mode != "adversary" or spec.random_seed is not None:
        return None
    source = spec.source
    args.perturb = cfg.train_perturb = f"adversary:{keep_chi_star(source, run_dir.root / CHI_STAR_DIR)}"
    return args.perturb_origin or source  # lineage: models:/... or the run id as given, not a local cache path


def _restore(algo, run_dir: RunDir) -> _Restored:
    restored = _Restored()
    ckpt = run_dir.latest()
    if ckpt is not None:
        read = algo.restore_from_path(str(ckpt), bind=run_dir.binding(ckpt),  # this run's own, at its iteration
                                      extras=(WINDOW_FILE, PENDING_FILE))
        restored.path = str(ckpt)
        restored.window.extend(read.get(WINDOW_FILE, ()))
        if PENDING_FILE in read:
            restored.unsent = read[PENDING_FILE]
    return restored


def _continue_mlflow_run(client, args: TrainArgs, run_dir: RunDir, meta: dict, resumed_from: str | None) -> None:
    """A resume reopens the run's own MLflow run (FAILED or KILLED -> RUNNING) and records the raised budget."""
    run_id = meta["mlflow_run_id"]
    try:
        run = client.get_run(run_id)
    except Exception as e:  # noqa: BLE001 - deleted run, store replaced
        raise UserError(f"MLflow run {run_id} of {run_dir.root.name} is not in {args.tracking_uri}: "
                        f"{str(e).strip().splitlines()[0][:160]}") from None
    mlflow.start_run(run_id=run_id)
    # the code that continues it: a table of results should know when one run was trained by two versions
    mlflow.set_tags({"resumed_from": resumed_from or "scratch", **owner_tags(), **code_version(prefix="resume_")})
    if args.episodes != meta["episodes"] or (args.mlflow_state and not meta.get("snapshots")):
        run_dir.write_meta({**meta, "episodes": args.episodes,  # the raised budget is the run's from now on
                            **({"snapshots": True} if args.mlflow_state else {})})
    if "failure_reason" in run.data.tags:  # set by a command that found the killed process gone
        mlflow.delete_tag("failure_reason")


def _start_mlflow_run(args: TrainArgs, run_dir: RunDir, exp_id: str, settings: dict, cfg, source: str | None) -> None:
    """A new run: its MLflow run (tags, params) and its run.json, which names that MLflow run."""
    tags = {"algo": args.algo, "task": args.env, "seed": str(args.seed), "train_mode": args.perturb,
            **({"chi_star_source": source} if source else {}),
            **{k: str(v) for k, v in args.tags.items()}, **owner_tags(), **code_version()}
    if args.parent_run_id:
        tags["mlflow.parentRunId"] = args.parent_run_id
    run = mlflow.start_run(experiment_id=exp_id, run_name=args.run_name(), tags=tags)
    mlflow.log_params(config_params(cfg))
    run_dir.write_meta({"algo": args.algo, "env": args.env, "seed": args.seed, "perturb": args.perturb,
                        **({"perturb_source": source} if source else {}),
                        "episodes": args.episodes, "settings": settings,
                        "mlflow_run_id": run.info.run_id, "tracking_uri": redact(args.tracking_uri),
                        "experiment": args.experiment, **({"snapshots": True} if args.mlflow_state else {})})


# ------------------------------------------------------------------------------------------ the loop
def _train_and_finish(args: TrainArgs, run_dir: RunDir, algo, log: MetricLog, window: deque, collapsed: bool,
                      summary: dict) -> dict:
    """Iterate, then finish; whatever happens the MLflow run ends (FINISHED, KILLED on an interrupt or Optuna's
    pruner, FAILED with the reason in a tag) and the algorithm stops."""
    status = "FAILED"
    try:
        t_start = time.time()
        reason = algo.config.no_update_reason(args.episodes)
        if reason:  # allowed (a pipeline check), but said: its "final return" is an untrained policy's
            mlflow.set_tag("untrained", reason)
            if not args.quiet:
                print(f"rma3c-ray: warning: {reason}", file=sys.stderr, flush=True)
        last = _iterate(args, run_dir, algo, log, window, collapsed)
        final = _finish(args, run_dir, algo, log, window)
        status = "FINISHED"
        summary.update({"iterations": algo.iteration, "episodes": algo.counters["episodes"],
                        "final_return": last.get("episode_return_mean"), "checkpoint": str(final),
                        "seconds": time.time() - t_start})
        return summary
    except KeyboardInterrupt:
        status = "KILLED"
        raise
    except Exception as e:
        status = _tag_failure(e, log.pending)
        raise
    finally:
        mlflow.end_run(status=status)
        algo.stop()


def _iterate(args: TrainArgs, run_dir: RunDir, algo, log: MetricLog, window: deque, collapsed: bool) -> dict:
    """Training iterations until the episode budget, a checkpoint every ``checkpoint_every`` (and the metrics it
    holds logged after it); returns the last iteration's family metrics."""
    last = {}
    while algo.counters["episodes"] < args.episodes:
        fam = algo.train()["family"]
        it = algo.iteration
        log.add(it, {k: float(v) for k, v in fam.items() if isinstance(v, (int, float))})
        window.extend(fam.get("episode_returns", ()))
        last = fam
        if args.on_iteration is not None:
            args.on_iteration(fam)
        if not args.quiet:
            _print_progress(args, it, fam)
        collapsed = collapsed or _note_collapse(args, it, fam)
        if it % args.checkpoint_every == 0:
            _checkpoint(run_dir, algo, window, log)
            if not args.mlflow_state:
                log.flush()
            elif (it // args.checkpoint_every) % args.snapshot_every == 0:
                # the copy a resume elsewhere restores first: metrics never run ahead of it, so those of the
                # checkpoints in between stay pending (saved in each checkpoint) until this upload
                _upload(log, run_dir)
                log.flush()
    return last


def _fmt(v) -> str:
    return f"{v:.3g}" if isinstance(v, float) else str(v)


def _print_progress(args: TrainArgs, it: int, fam: dict) -> None:
    ret = fam.get("episode_return_mean")
    losses = " ".join(f"{k.split('/')[-1]} {_fmt(v)}" for k, v in fam.items() if k.startswith("loss/"))
    print(f"[{args.run_name()}] iter {it} | episodes {fam['episodes_lifetime']}/{args.episodes} | "
          f"return {_fmt(ret) if ret is not None else '-'} | {fam['env_steps_per_s']:.0f} steps/s"
          f"{' | ' + losses if losses else ''}", flush=True)


def _note_collapse(args: TrainArgs, it: int, fam: dict) -> bool:
    """The first iteration whose adversary collapsed: a tag on the run and a note on stderr."""
    note = adversary_collapse_note(fam)
    if note:
        mlflow.set_tag("adversary_collapsed", f"iteration {it}")
        print(f"[{args.run_name()}] note: {note}", file=sys.stderr, flush=True)
    return note is not None


def _upload(log: MetricLog, run_dir: RunDir) -> None:
    """A snapshot of the run directory into the run (``runs.transport``); its size as ``snapshot_bytes``."""
    held, size = upload_run_dir(log.client, log.run_id, run_dir)
    log.client.log_metric(log.run_id, "snapshot_bytes", size, step=int(held.split("_")[1]) if held != "-" else 0)
    log.snapshot = held


def _uploaded(log: MetricLog, run_dir: RunDir) -> bool:
    """Whether the last snapshot holds the latest checkpoint."""
    latest = run_dir.latest()
    return latest is not None and log.snapshot == latest.name


def _checkpoint(run_dir: RunDir, algo, window: deque, log: MetricLog) -> Path:
    return run_dir.save(algo, extra={WINDOW_FILE: list(window), PENDING_FILE: log.pending})


# ------------------------------------------------------------------------------------------ after the loop
def _finish(args: TrainArgs, run_dir: RunDir, algo, log: MetricLog, window: deque) -> Path:
    """The final checkpoint (unless the last iteration just wrote it), the last metrics, the paper's
    last-1000-episodes return, the checkpoint (unless a snapshot holds it), model (``runs.models``) and curve
    artifacts and the ``checkpoint_path`` tag."""
    final = run_dir.latest()
    if final is None or final.name != f"ckpt_{algo.iteration:06d}":  # else just saved: not twice
        final = _checkpoint(run_dir, algo, window, log)
    if args.mlflow_state and not _uploaded(log, run_dir):  # as in _iterate: before its metrics
        _upload(log, run_dir)
    log.flush()
    if window:
        mlflow.log_metrics({f"train/return_last{WINDOW}": float(sum(window) / len(window)),
                            f"train/episodes_last{WINDOW}": float(len(window))}, step=algo.iteration)
    if not args.mlflow_state:  # else the last snapshot holds this checkpoint whole
        log_checkpoint(final)
    log_models(final)
    log_curve(log.client, log.run_id, args.run_name())
    mlflow.set_tag("checkpoint_path", str(final.resolve()))
    return final


def _tag_failure(e: Exception, pending: list) -> str:
    """Tags of a run stopped by ``e``; returns its MLflow status. The iterations since the last checkpoint are
    not logged (a resume recomputes them: logging them now would duplicate their steps); the last one's numbers
    go into a tag for diagnosis."""
    if pending:
        mlflow.set_tag("failure_last_metrics", json.dumps({"iteration": pending[-1][0], **pending[-1][1]})[:4900])
    if type(e).__name__ == "TrialPruned":  # stopped by Optuna's pruner: not a failure
        mlflow.set_tag("optuna_pruned", str(e)[:200] or "true")
        return "KILLED"
    mlflow.set_tag("failure_reason", redact(f"{type(e).__name__}: {str(e).strip()[:400]}"))
    return "FAILED"
