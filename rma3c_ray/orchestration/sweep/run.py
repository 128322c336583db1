"""``rma3c-ray sweep``: run a sweep file's trials on a Ray cluster through Ray Tune, in dependency order.

Stages: (1) every training that depends on nothing (RMA3C, baselines w/o perturbation or w/ N), (2) the
baselines trained w/ chi* (RMA3C's adversary of the same group/task/seed/d) together with the evaluations of
stage 1's policies (they fill the CPUs a short list of chi* trainings would leave idle), (3) the evaluations
left. Each stage is one Tune run: one Tune trial per pending job with ``cpus_per_trial`` CPUs, trainings first,
so jobs run concurrently up to the cluster's capacity and queue beyond it.

Output directory ``<out>/<name>/``: ``sweep.json`` (spec, MLflow ids, trial list), ``trials/<key>/`` (the run
directory of ``rma3c-ray train``: run.json, checkpoints, ``done.json`` once finished), ``eval/<key>/<mode>.json``
(one per finished evaluation), ``chi/<key>/`` (each finished RMA3C trial that is some trial's chi*: its
policy.pt and manifest, small enough to commit; a later chunk takes them with ``--chi-from``, so it need not
train the chi group again). Resuming is idempotent: a job whose ``done.json``/eval file exists is skipped, a
training with a run.json resumes from its last checkpoint in the same MLflow run, the rest start fresh, so
every trial ends with exactly one MLflow run.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import time
from pathlib import Path

from rma3c_ray.checkpoints import verify
from rma3c_ray.errors import UserError
from rma3c_ray.orchestration.sweep.jobs import (adopt_training, alive_node_cpus, check_placement, job_bundles,
                                                keep_chi_copy, sweep_job)
from rma3c_ray.orchestration.sweep.parent_run import (chunk_text, close_stale_runs, mark_killed, mlflow_client,
                                                      open_parent_run, parent_metrics)
from rma3c_ray.orchestration.sweep.spec import CHI_MODES, SweepSpec, load_spec, parse_spec, select_chunk
from rma3c_ray.orchestration.sweep.state import (CHI_DIR, DEFAULT_OUT, DEFAULT_SCRATCH, SWEEP_FILE, SweepDir,
                                                 read_json, scratch_dir, sweep_state, write_json)
from rma3c_ray.runs.ray_utils import init_ray
from rma3c_ray.runs.rundir import ensure_writable, lock_dir
from rma3c_ray.runs.tracking import absolute_uri, default_tracking_uri, export_secret, redact, reveal
from rma3c_ray.runs.transport import check_snapshot_trust

# Ray, MLflow and the training / evaluation modules (torch) are imported inside the functions that use them:
# the CLI imports this module to build its parser.


class _Progress:
    """Tune callback: a line per finished/failed job and, at most every ``every`` s, one status line."""

    def __new__(cls, stage: str, total: int, quiet: bool, every: float = 10.0):
        from ray import tune  # deferred: Ray is slow to import

        class Progress(tune.Callback):
            def __init__(self):
                self.last = 0.0
                self.latest: dict = {}
                self.finished = self.failed = 0

            def _name(self, trial):
                return trial.config.get("job", str(trial)).split(":", 1)[-1]

            def on_trial_result(self, iteration, trials, trial, result, **info):
                self.latest[self._name(trial)] = result
                now = time.time()
                if not quiet and now - self.last >= every:
                    self.last = now
                    running = [t for t in trials if t.status == "RUNNING"]
                    parts = []
                    for tr in running[:4]:
                        r = self.latest.get(self._name(tr), {})
                        if "episodes" in r:
                            ret = r.get("episode_return_mean")
                            parts.append(f"{self._name(tr)} ep {r['episodes']}"
                                         + (f" ret {ret:.1f}" if ret is not None else ""))
                        elif "evaluated" in r:
                            parts.append(f"{self._name(tr)} eval {r['evaluated']}/{r['of']}")
                    print(f"[{stage}] {self.finished}/{total} done, {len(running)} running"
                          + (": " + "; ".join(parts) if parts else ""), flush=True)

            def on_trial_complete(self, iteration, trials, trial, **info):
                self.finished += 1
                if not quiet:
                    print(f"[{stage}] finished {self._name(trial)} ({self.finished}/{total})", flush=True)

            def on_trial_error(self, iteration, trials, trial, **info):
                self.failed += 1
                print(f"[{stage}] FAILED {self._name(trial)}: see {trial.local_path}", flush=True)

            def on_trial_recover(self, iteration, trials, trial, **info):  # Tune retries it (max_failures=1)
                print(f"[{stage}] RETRY {self._name(trial)} after a failure (its error: {trial.local_path})",
                      flush=True)

        return Progress()


def _run_stage(stage: str, jobs: list[str], ctx: dict, spec: SweepSpec, quiet: bool) -> None:
    """Run ``jobs`` ("train:<key>" / "eval:<key>", in the order Tune should start them) as one Tune run."""
    if not jobs:
        return
    from ray import tune  # deferred: Ray is slow to import

    if not quiet:
        print(f"[{stage}] {len(jobs)} job(s)", flush=True)
    bundles = {j: job_bundles(spec.trial(j.split(":", 1)[1]), spec.cpus_per_trial, training=j.startswith("train:"))
               for j in jobs}
    trainable = tune.with_resources(tune.with_parameters(sweep_job, ctx=ctx),
                                    lambda config: tune.PlacementGroupFactory(bundles[config["job"]]))
    # A finished job's actor runs the next one: each trial process would otherwise import torch and RLlib again
    # (the demo: 269 s -> 168 s, identical results). RMA3C_RAY_TUNE_REUSE_ACTORS=0: a fresh process per job
    # (benchmarks/bench_sweep.py --reuse compares the two).
    reuse = os.environ.get("RMA3C_RAY_TUNE_REUSE_ACTORS", "1") != "0"
    run_name = re.sub(r"[^a-z0-9]+", "-", stage)  # "train-chi* + eval" -> train-chi-eval (a directory)
    # Ctrl-C must reach the driver as KeyboardInterrupt, like SIGTERM (runs KILLED, one line, exit 130): Tune's
    # own SIGINT handler would end the stage "gracefully" and the sweep would report its trials FAILED
    os.environ["TUNE_DISABLE_SIGINT_HANDLER"] = "1"
    tuner = tune.Tuner(
        trainable,
        param_space={"job": tune.grid_search(jobs)},
        tune_config=tune.TuneConfig(max_concurrent_trials=spec.max_concurrent or 0, reuse_actors=reuse),
        run_config=tune.RunConfig(
            name=f"{run_name}-{int(time.time())}", storage_path=str(Path(ctx["dir"]) / "tune"), verbose=0,
            failure_config=tune.FailureConfig(max_failures=1),  # a retry resumes from the trial's checkpoint
            callbacks=[_Progress(stage, len(jobs), quiet)], log_to_file=True))
    tuner.fit()


def concurrency(intervals: list[tuple[float, float]]) -> int:
    """Largest number of overlapping [start, end) intervals."""
    events = sorted([(s, 1) for s, _ in intervals] + [(e, -1) for _, e in intervals], key=lambda x: (x[0], x[1]))
    cur = best = 0
    for _, d in events:
        cur += d
        best = max(best, cur)
    return best


def sweep_source(path: str, out: str | None, resume: bool) -> tuple[SweepSpec, str]:
    """The spec and output parent of ``sweep PATH``: PATH a sweep file (its output under ``out``), or, to resume,
    a started sweep's directory (the spec it stored, the directory's parent as ``out``: what ``report`` takes)."""
    p = Path(path)
    if not p.is_dir():
        return load_spec(path), out or DEFAULT_OUT
    stored = read_json(p / SWEEP_FILE)
    if stored is None:
        raise UserError(f"{path} is a directory without {SWEEP_FILE}: give a sweep file (sweeps/*.yaml) or a "
                        "started sweep's directory")
    if not resume:
        raise UserError(f"{path} holds a started sweep: continue it with --resume")
    spec = parse_spec(stored["spec"], str(p / SWEEP_FILE))
    if p.resolve().name != spec.name:
        raise UserError(f"{path} holds sweep {spec.name!r} but is named {p.resolve().name!r}: a sweep's directory "
                        "carries its name; rename it back to resume")
    if out is not None and Path(out).resolve() != p.resolve().parent:
        raise UserError(f"--out {out} differs from the parent of {path}: leave --out out to resume a directory")
    return spec, str(p.resolve().parent)


def run_sweep(path: str, *, out: str | None = None, address: str | None = None, resume: bool = False,
              tracking_uri: str | None = None, num_cpus: int | None = None, quiet: bool = False,
              seeds: list[int] | None = None, groups: list[str] | None = None, no_shared_fs: bool | None = None,
              scratch: str | None = None, chi_from: str | None = None, train_chi: bool = False,
              trust_store: bool = False) -> dict:
    """Run (or with ``resume`` continue) a sweep file. ``tracking_uri``: default sqlite:///mlflow.db; a resumed
    sweep stays in its own store (another one given is an error). ``seeds`` / ``groups``: run only the trials of
    these seeds and groups (a chunk of the sweep; a resume keeps the chunk it started with). ``no_shared_fs``:
    the jobs keep nothing under ``out`` (which only the driver's machine sees) but work in ``scratch`` on their
    node and pass everything through MLflow (``MlflowSweepState``); a resume keeps the mode. ``chi_from``: a
    directory of chi* copies (an earlier chunk's ``chi/``) for the chi* trials this chunk does not train;
    ``train_chi``: the chunk trains those itself, for their adversaries only (``select_chunk``).
    ``trust_store``: without a shared filesystem, restore trials' run directories from the store without a
    signing key (``runs.transport``: their checkpoints are pickles)."""
    spec, out = sweep_source(path, out, resume)
    sd = SweepDir(Path(out).resolve() / spec.name)
    sweep_file = sd.root / SWEEP_FILE
    stored = read_json(sweep_file)
    if resume:
        if stored is None:
            raise UserError(f"nothing to resume: {sd.root} holds no {SWEEP_FILE}; start without --resume")
        if stored["spec"] != json.loads(json.dumps(spec.raw, default=str)):
            raise UserError(f"{path} changed since the sweep in {sd.root} started; resume with the same file, "
                            "or start a new sweep (another name or --out)")
        for flag, given in (("seeds", seeds), ("groups", groups)):
            if given is not None and given != stored.get(flag):
                raise UserError(f"the sweep in {sd.root} runs {flag} {chunk_text(stored.get(flag))}; --{flag} "
                                f"{chunk_text(given)} differs (leave it out to resume the same chunk)")
        seeds, groups = stored.get("seeds"), stored.get("groups")
        if train_chi and not stored.get("train_chi"):
            raise UserError(f"the sweep in {sd.root} was started without --train-chi; it cannot change on resume "
                            "(leave it out)")
        train_chi = bool(stored.get("train_chi"))
        if chi_from is not None and str(Path(chi_from).resolve()) != stored.get("chi_from"):
            raise UserError(f"the sweep in {sd.root} takes chi* from {stored.get('chi_from') or 'its own trials'}; "
                            f"--chi-from {chi_from} differs (leave it out to resume the same way)")
        chi_from = stored.get("chi_from")
        if no_shared_fs is not None and no_shared_fs != bool(stored.get("no_shared_fs")):
            raise UserError(f"the sweep in {sd.root} runs {'without' if stored.get('no_shared_fs') else 'with'} a "
                            "shared filesystem; --no-shared-fs cannot change on resume (leave it out)")
        no_shared_fs, scratch = bool(stored.get("no_shared_fs")), scratch or stored.get("scratch")
        if tracking_uri is not None and redact(absolute_uri(tracking_uri)) != stored["tracking_uri"]:
            raise UserError(f"the sweep in {sd.root} is tracked in {stored['tracking_uri']}; --tracking-uri "
                            f"{tracking_uri} differs (leave it out to resume there)")
        tracking_uri = tracking_uri or reveal(stored["tracking_uri"])  # sweep.json holds no password
    elif stored is not None or (sd.root / "trials").exists():
        raise UserError(f"{sd.root} already holds sweep {spec.name!r}; use --resume, or another --out / name")
    if chi_from is not None and no_shared_fs:
        raise UserError("--chi-from reads files on this machine, which the jobs of a cluster without a shared "
                        "filesystem cannot see: register the adversaries (rma3c-ray register) or use a shared one")
    provided = chi_copies(chi_from)
    spec = select_chunk(spec, seeds, groups, frozenset(provided), train_chi)
    if resume:  # the chi* sources stay those the chunk started with, whatever --chi-from holds now
        was = sorted(t["key"] for t in stored.get("trials", []) if t.get("chi_only"))
        now = sorted(t.key for t in spec.trials if t.chi_only)
        if was != now:
            raise UserError(f"--chi-from {chi_from} changed since the sweep in {sd.root} started: it trained chi* "
                            f"for {', '.join(was) or 'none'} itself, now it would for {', '.join(now) or 'none'}; "
                            "restore that directory as it was to resume")
    tracking_uri = absolute_uri(tracking_uri or default_tracking_uri())
    transport = {"no_shared_fs": bool(no_shared_fs),
                 "scratch": str(Path(scratch or DEFAULT_SCRATCH).resolve()) if no_shared_fs else None,
                 "chi_from": str(Path(chi_from).resolve()) if chi_from else None,
                 "chi_sources": _chi_sources(spec, provided)}
    if no_shared_fs and not tracking_uri.startswith(("http://", "https://")):
        raise UserError(f"--no-shared-fs needs an MLflow tracking server (http://host:port) that every node reaches; "
                        f"{redact(tracking_uri)} is not one (its artifacts would stay on the node that wrote them)")
    if no_shared_fs:
        check_snapshot_trust(trust_store, "sweep --no-shared-fs")  # before anything runs, not in each trial
        transport["trust_store"] = bool(trust_store)
    export_secret(tracking_uri)  # the trials get the redacted URI and reveal it from their inherited environment
    os.environ.setdefault("RAY_AIR_NEW_OUTPUT", "0")
    os.environ.setdefault("TUNE_DISABLE_AUTO_CALLBACK_LOGGERS", "1")
    in_use = f"{sd.root} is in use: another rma3c-ray sweep is running it; wait for it to end or stop it, then --resume"
    # a resume's directory exists: a second driver is refused before it starts Ray (the flock writes nothing)
    held = lock_dir(sd.root, in_use) if resume else None
    try:
        # a resumed sweep with every job done (shared FS: its files say so) needs no cluster: it only closes
        # and re-summarises its runs, so it starts none (seconds, not the ~10-20 s of a local Ray start)
        if not (resume and not transport["no_shared_fs"] and _nothing_left(spec, sd)):
            init_ray(address, num_cpus)  # before anything is written: an unreachable cluster leaves no trace
            check_placement(spec, alive_node_cpus())  # a job the cluster cannot hold: refused, not waited for
        client = mlflow_client(tracking_uri)
        ensure_writable(sd.root, "sweep directory")
        with held or lock_dir(sd.root, in_use):
            return _run_sweep_locked(spec, sd, path, stored, tracking_uri, client, quiet,
                                     {"seeds": seeds, "groups": groups, "train_chi": train_chi or None}, transport)
    finally:
        if held is not None:
            held.release()


def _nothing_left(spec: SweepSpec, sd: SweepDir) -> bool:
    """Every training of the sweep done and every tested one's evaluations too: what makes it FINISHED."""
    summary = _summary(sd, spec, 0.0)
    return summary["trainings_failed"] == 0 and summary["evaluations_missing"] == 0


def chi_copies(chi_from: str | None) -> dict[str, str]:
    """``--chi-from DIR``: {RMA3C trial key: DIR/<key>} for every chi* copy in DIR (as a sweep writes them under
    ``chi/``: policy.pt + manifest)."""
    if chi_from is None:
        return {}
    root = Path(chi_from).resolve()
    if not root.is_dir():
        raise UserError(f"--chi-from {chi_from}: not a directory (give an earlier sweep's {CHI_DIR}/ directory)")
    from rma3c_ray.perturbation.chi_star import POLICY_FILE  # deferred: torch is slow to import

    return {p.name: str(p) for p in sorted(root.iterdir()) if (p / POLICY_FILE).is_file()}


def _chi_sources(spec: SweepSpec, provided: dict[str, str]) -> dict[str, str]:
    """The copies this chunk uses (the chi* trials it does not train itself), each integrity-checked now: a
    tampered or half-copied one is refused before anything runs."""
    keys = {t.key for t in spec.trials}
    used = {k: provided[k] for k in sorted({t.chi_key for t in spec.trials if t.needs_chi} - keys)}
    for path in used.values():
        verify(path)
    return used


def _export_chi(spec: SweepSpec, sd, ctx: dict) -> None:
    """Copy every finished chi* trial's adversaries (its final policy.pt) to ``<sweep dir>/chi/<key>/`` once
    (its training job did, unless a driver before this one ran it). Not without a shared filesystem: there the
    adversaries are MLflow models already (``rma3c-ray register``)."""
    if ctx.get("no_shared_fs"):
        return
    for key in sorted({t.chi_key for t in spec.trials if t.needs_chi}):
        done = sd.done(key)
        if done is not None:
            keep_chi_copy(ctx, key, done["checkpoint"], done["run_id"])


def _run_sweep_locked(spec: SweepSpec, out: SweepDir, path: str, stored: dict | None, tracking_uri: str, client,
                      quiet: bool, chunk: dict | None = None, transport: dict | None = None) -> dict:
    import ray  # deferred: Ray is slow to import

    transport = transport or {"no_shared_fs": False, "scratch": None, "chi_from": None, "chi_sources": {}}
    exp_id, parent_id = open_parent_run(spec, out, path, stored, tracking_uri, client, quiet, chunk or {}, transport)
    ctx = {"dir": str(out.root), "name": spec.name, "tracking_uri": redact(tracking_uri),
           "experiment": spec.experiment, "experiment_id": exp_id, "parent_run_id": parent_id,
           "checkpoint_every": spec.checkpoint_every, "snapshot_every": spec.snapshot_every,
           "trials": {t.key: t.to_dict() for t in spec.trials}, **transport}
    sd = sweep_state(ctx, client)
    if stored is not None:
        stale = close_stale_runs(client, sd, spec, parent_id, exp_id)
        if stale and not quiet:
            print(f"marked {stale} orphaned run(s) FAILED", flush=True)
    if not quiet:
        _print_plan(spec, sd, tracking_uri, ray.cluster_resources().get("CPU", 0) if ray.is_initialized() else None)
    t0 = time.time()
    status = "FAILED"
    try:
        _run_stages(spec, sd, ctx, quiet)
        sd.refresh()
        summary = _summary(sd, spec, time.time() - t0)
        ok = summary["trainings_failed"] == 0 and summary["evaluations_missing"] == 0
        status = "FINISHED" if ok else "FAILED"
        client.log_batch(parent_id, metrics=parent_metrics(summary))
        if not ok:
            client.set_tag(parent_id, "failure_reason", f"{summary['trainings_failed']} training(s) and "
                           f"{summary['evaluations_missing']} evaluation(s) unfinished; rerun with --resume")
        summary.update({"status": status, "dir": str(out.root), "parent_run_id": parent_id,
                        "experiment": spec.experiment, "tracking_uri": redact(tracking_uri),
                        "no_shared_fs": transport["no_shared_fs"]})
        write_json(out.root / "summary.json", summary)
        return summary
    except KeyboardInterrupt:
        status = "KILLED"
        mark_killed(client, sd, spec, exp_id, parent_id)
        raise
    finally:
        client.set_terminated(parent_id, status)


def _print_plan(spec: SweepSpec, sd, tracking_uri: str, total_cpus: float | None) -> None:
    """``total_cpus``: the cluster's, None when nothing is left to run (no cluster started)."""
    n_done = sum(sd.done(t.key) is not None for t in spec.trials)
    where = (f"output {sd.root}" if isinstance(sd, SweepDir) else
             "no shared filesystem: jobs work in node-local scratch, everything through MLflow")
    n_chi = sum(t.chi_only for t in spec.trials)
    chi = f"; {n_chi} of the trainings for their chi* adversaries alone (--train-chi)" if n_chi else ""
    n_shared = sum(bool(t.trained_by) for t in spec.trials)
    if n_shared:  # spec.share_trainings
        chi += f"; {n_shared} share another group's identical training and are only tested"
    cluster = ("nothing left to run" if total_cpus is None else
               f"{spec.cpus_per_trial:g} CPU per job on a cluster of {total_cpus:g} CPUs")
    print(f"sweep {spec.name}: {len(spec.trials)} trainings ({n_done} already done{chi}), {cluster}; "
          f"MLflow {redact(tracking_uri)} experiment {spec.experiment!r}; {where}", flush=True)
    for what, why in spec.skipped:
        print(f"  skipped {what}: {why}", flush=True)


def _clean_scratch(ctx: dict) -> None:
    """No shared FS: remove this sweep's scratch on every live node (before the stages, what jobs of a killed
    driver left; after them, anything a failed job left). Nothing of the sweep runs at these points."""
    import ray  # deferred: Ray is slow to import
    from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

    def clean(node_id: str) -> None:  # on the node: its own scratch root
        shutil.rmtree(scratch_dir(ctx, "", node_id), ignore_errors=True)

    task = ray.remote(num_cpus=0)(clean)
    refs = [task.options(scheduling_strategy=NodeAffinitySchedulingStrategy(n["NodeID"], soft=False)).remote(
        n["NodeID"]) for n in ray.nodes() if n["Alive"]]
    ray.get(refs, timeout=300)


def _run_stages(spec: SweepSpec, sd, ctx: dict, quiet: bool) -> None:
    """The three stages of the module doc, each with the jobs still pending once the one before has run."""
    if ctx.get("no_shared_fs"):
        _clean_scratch(ctx)

    def chi_ready(key: str) -> bool:  # its RMA3C trial finished here, or --chi-from holds its copy
        return sd.done(key) is not None or key in ctx.get("chi_sources", {})

    def evals() -> list[str]:
        return [f"eval:{t.key}" for t in spec.trials if sd.done(t.key) is not None and not sd.evals_done(t)
                and all(chi_ready(t.chi_key) for m in t.eval_modes if m in CHI_MODES)]

    _run_stage("train", [f"train:{t.key}" for t in spec.trials
                         if t.depends_on is None and not t.trained_by and sd.done(t.key) is None], ctx, spec, quiet)
    sd.refresh()
    shared = [t for t in spec.trials if t.trained_by and sd.done(t.key) is None]
    for t in shared:  # the trials that share a finished training: a run of their own, tested under their d
        adopt_training(sd, t, ctx)
    if shared:
        sd.refresh()
    _export_chi(spec, sd, ctx)
    second = [f"train:{t.key}" for t in spec.trials if t.depends_on is not None and sd.done(t.key) is None
              and chi_ready(t.depends_on)]
    # RMA3C_RAY_SWEEP_OVERLAP=0: the chi* trainings alone (benchmarks/bench_sweep.py --overlap compares the two)
    overlap = evals() if os.environ.get("RMA3C_RAY_SWEEP_OVERLAP", "1") != "0" else []
    _run_stage("train-chi* + eval" if second and overlap else "train-chi*" if second else "eval", second + overlap,
               ctx, spec, quiet)
    sd.refresh()
    _run_stage("eval", evals(), ctx, spec, quiet)
    if ctx.get("no_shared_fs"):
        _clean_scratch(ctx)


def _summary(sd, spec: SweepSpec, seconds: float) -> dict:
    done = {t.key: sd.done(t.key) for t in spec.trials}
    intervals = [(d["started"], d["ended"]) for d in done.values() if d and not d.get("trained_by")]
    ev = []  # one interval per evaluation job (its modes run one after another)
    for t in spec.trials:
        rs = [r for r in (sd.eval_result(t.key, m) for m in t.eval_modes) if r]
        if rs:
            ev.append((min(r["started"] for r in rs), max(r["ended"] for r in rs)))
    n_done = sum(d is not None for d in done.values())
    tested = [t for t in spec.trials if not t.chi_only]
    n_eval = sum(sd.evals_done(t) for t in tested)
    return {"trials": len(spec.trials), "trainings_done": n_done, "trainings_failed": len(spec.trials) - n_done,
            "chi_only_trainings": len(spec.trials) - len(tested),
            "evaluations_done": n_eval, "evaluations_missing": len(tested) - n_eval,
            "seconds": seconds, "max_concurrent_trainings": concurrency(intervals),
            "max_concurrent_evaluations": concurrency(ev)}


