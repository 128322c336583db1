"""``rma3c-ray sweep``: run a sweep file's trials on a Ray cluster through Ray Tune, in dependency order.

Stages: (1) every training that depends on nothing (RMA3C, baselines w/o perturbation or w/ N), (2) the
baselines trained w/ chi* (RMA3C's adversary of the same group/task/seed/d), (3) evaluation of every trained
policy. Each stage is one Tune run: one Tune trial per pending job with ``cpus_per_trial`` CPUs, so jobs run
concurrently up to the cluster's capacity and queue beyond it.

Output directory ``<out>/<name>/``: ``sweep.json`` (spec, MLflow ids, trial list), ``trials/<key>/`` (the run
directory of ``rma3c-ray train``: run.json, checkpoints, ``done.json`` once finished), ``eval/<key>/<mode>.json``
(one per finished evaluation). Resuming is idempotent: a job whose ``done.json``/eval file exists is skipped, a
training with a run.json resumes from its last checkpoint in the same MLflow run, the rest start fresh, so
every trial ends with exactly one MLflow run.
"""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path

from rma3c_ray.argtypes import add_json_flag, name_list, print_result, seed_list
from rma3c_ray.errors import UserError, redact_log_records
from rma3c_ray.orchestration.sweep.spec import (CHI_MODES, EVAL_METRIC_KEY, SweepSpec, Trial, load_spec,
                                                select_chunk)
from rma3c_ray.runs.ray_utils import init_ray
from rma3c_ray.runs.rundir import ensure_writable, lock_dir
from rma3c_ray.runs.settings import TrainArgs, build_config
from rma3c_ray.runs.tracking import (DEFAULT_TRACKING_URI, TRACKING_ENV, absolute_uri, check_tracking_server,
                                    close_dead_runs, default_tracking_uri, export_secret, get_or_create_experiment,
                                    redact, reveal)

# Ray, MLflow and the training / evaluation modules (torch) are imported inside the functions that use them:
# the CLI imports this module to build its parser.

DEFAULT_OUT = "sweeps_out"
SWEEP_FILE = "sweep.json"
DONE_FILE = "done.json"


def _write_json(path: Path, obj) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(obj, indent=2, default=str))
    os.replace(tmp, path)


def _read_json(path: Path):
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


class SweepDir:
    def __init__(self, root: Path):
        self.root = root

    def trial_dir(self, key: str) -> Path:
        return self.root / "trials" / key

    def done(self, key: str) -> dict | None:
        return _read_json(self.trial_dir(key) / DONE_FILE)

    def eval_file(self, key: str, mode: str) -> Path:
        return self.root / "eval" / key / f"{EVAL_METRIC_KEY[mode]}.json"

    def evals_done(self, t: Trial) -> bool:
        return all(self.eval_file(t.key, m).is_file() for m in t.eval_modes)


# ------------------------------------------------------------------------------------------ jobs (in Tune)
def _rma3c_checkpoint(sd: SweepDir, t: Trial) -> str:
    key = t.chi_key
    done = sd.done(key)
    if done is None:
        raise RuntimeError(f"{t.key} needs the adversary of {key}, which has not finished")
    return done["checkpoint"]


def train_job(config: dict, ctx: dict) -> None:
    """One training trial (a Tune function trainable): fresh, resumed, or skipped when already done."""
    redact_log_records()  # this Ray worker's log records, as the driver's
    # deferred for start-up time: the training loop brings torch, RLlib and MLflow, which `sweep --check` and
    # `--help` never need (this runs in the Tune worker)
    import ray
    from ray import tune

    from rma3c_ray.runs.train import train

    sd = SweepDir(Path(ctx["dir"]))
    t = Trial(**{**ctx["trials"][config["key"]], "eval_modes": ()})
    if sd.done(t.key):
        tune.report({"episodes": t.episodes, "skipped": 1})
        return
    perturb = {"none": "none", "noise": "noise", "chi*-random": f"adversary:random:{t.seed}"}.get(t.train_mode) \
        or f"adversary:{_rma3c_checkpoint(sd, t)}"
    run_dir = sd.trial_dir(t.key)
    started = time.time()
    last_report = [0.0]

    def progress(fam):
        now = time.time()
        if now - last_report[0] >= 2.0:
            last_report[0] = now
            r = {"episodes": fam["episodes_lifetime"], "env_steps_per_s": fam["env_steps_per_s"]}
            if "episode_return_mean" in fam:
                r["episode_return_mean"] = fam["episode_return_mean"]
            tune.report(r)

    node = ray.get_runtime_context().get_node_id()
    args = TrainArgs(algo=t.algo, env=t.task, episodes=t.episodes, seed=t.seed, perturb=perturb,
                     settings=dict(t.settings), tracking_uri=reveal(ctx["tracking_uri"]), experiment=ctx["experiment"],
                     out=str(run_dir.parent), name=t.key, checkpoint_every=ctx["checkpoint_every"],
                     resume=(run_dir / "run.json").is_file(), quiet=True, parent_run_id=ctx["parent_run_id"],
                     tags={"rma3c.role": "trial", "group": t.group, "trial": t.key, "train_mode": t.train_mode,
                           "d": f"{t.d:g}", "sweep": ctx["name"], "node_id": node},
                     on_iteration=progress)
    summary = train(args)
    _write_json(run_dir / DONE_FILE, {"run_id": summary["run_id"], "checkpoint": summary["checkpoint"],
                                      "final_return": summary.get("final_return"), "started": started,
                                      "ended": time.time(), "node_id": node,
                                      "resumed_from": summary.get("resumed_from")})
    tune.report({"episodes": summary["episodes"], "done": 1})


def eval_job(config: dict, ctx: dict) -> None:
    """Evaluate one trained policy under each of its evaluation modes; each finished mode is logged to the
    trial's MLflow run and recorded in eval/<key>/<mode>.json (skipped when it exists)."""
    redact_log_records()  # this Ray worker's log records, as the driver's
    # deferred for start-up time, as in train_job (evaluation brings torch and RLlib)
    from mlflow.tracking import MlflowClient
    from ray import tune

    from rma3c_ray.orchestration.evaluation import evaluate_protocol, result_metrics, train_best_response

    sd = SweepDir(Path(ctx["dir"]))
    t = Trial(**ctx["trials"][config["key"]])
    done = sd.done(t.key)
    if done is None:
        raise RuntimeError(f"{t.key} has no finished training to evaluate")
    client = MlflowClient(reveal(ctx["tracking_uri"]))
    started = time.time()
    for i, mode in enumerate(t.eval_modes):
        out = sd.eval_file(t.key, mode)
        if out.is_file():
            continue
        if mode in ("none", "noise"):
            perturb = mode
        elif mode in ("chi*", "noise+chi*"):  # the chi group's RMA3C adversary (for RMA3C in its own group: its own)
            perturb = f"{mode.replace('chi*', 'adversary')}:{_rma3c_checkpoint(sd, t)}"
        elif mode in ("own", "noise+own"):  # the policy's own co-trained adversary (the authors' RMA3C columns)
            perturb = f"{mode.replace('own', 'adversary')}:{done['checkpoint']}"
        elif mode == "chi*-random":  # a fresh, frozen adversary: what the authors' "w/ chi*" baselines faced
            perturb = f"adversary:random:{t.seed}"
        else:  # best-response: a fresh adversary trained against this frozen policy (Prop 4.1's MDP)
            br_dir = out.parent / "best_response_adversary"
            train_best_response(done["checkpoint"], str(br_dir), episodes=t.br_episodes, seed=t.seed)
            perturb = f"adversary:{br_dir}"
        res = evaluate_protocol(done["checkpoint"], perturb, episodes=t.eval_episodes, runs=t.eval_runs,
                                seed=100_000 + t.seed, parallel=False)
        k = EVAL_METRIC_KEY[mode]
        client.log_batch(done["run_id"], metrics=result_metrics(k, res))
        client.set_tag(done["run_id"], f"test/{k}/protocol", f"{res['runs']}x{res['episodes']}")
        _write_json(out, {**res, "mode": mode, "started": started, "ended": time.time()})
        tune.report({"evaluated": i + 1, "of": len(t.eval_modes)})
    client.set_tag(done["run_id"], "eval_modes", ",".join(t.eval_modes))
    tune.report({"evaluated": len(t.eval_modes), "of": len(t.eval_modes), "done": 1})


# ------------------------------------------------------------------------------------------ driver
class _Progress:
    """Tune callback: a line per finished/failed job and, at most every ``every`` s, one status line."""

    def __new__(cls, stage: str, total: int, quiet: bool, every: float = 10.0):
        from ray import tune

        class Progress(tune.Callback):
            def __init__(self):
                self.last = 0.0
                self.latest: dict = {}
                self.finished = self.failed = 0

            def _name(self, trial):
                return trial.config.get("key", str(trial))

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

        return Progress()


def job_bundles(t: Trial, cpus: float, training: bool) -> list[dict]:
    """What Tune reserves for one job, as placement-group bundles: the job's own process, and for a training
    every env-runner and learner actor its algorithm config starts (RLlib's defaults: 1 CPU each). Reserving
    only the first, a full cluster never fits the actors the jobs start, and waits forever."""
    bundles = [{"CPU": cpus}]
    if training:
        cfg = build_config(t.algo, t.task, t.seed, "none", dict(t.settings))
        per_learner = 1 if cfg.num_cpus_per_learner == "auto" else cfg.num_cpus_per_learner
        bundles += [{"CPU": cfg.num_cpus_per_env_runner}] * cfg.num_env_runners
        bundles += [{"CPU": per_learner}] * cfg.num_learners
    return bundles


def _run_stage(stage: str, fn, keys: list[str], ctx: dict, spec: SweepSpec, quiet: bool) -> None:
    from ray import tune

    if not keys:
        return
    if not quiet:
        print(f"[{stage}] {len(keys)} job(s)", flush=True)
    bundles = {k: job_bundles(spec.trial(k), spec.cpus_per_trial, training=fn is train_job) for k in keys}
    trainable = tune.with_resources(tune.with_parameters(fn, ctx=ctx),
                                    lambda config: tune.PlacementGroupFactory(bundles[config["key"]]))
    # A finished job's actor runs the next one: each trial process would otherwise import torch and RLlib again
    # (the demo: 269 s -> 168 s, identical results). RMA3C_RAY_TUNE_REUSE_ACTORS=0: a fresh process per job
    # (benchmarks/bench_sweep.py --reuse compares the two).
    reuse = os.environ.get("RMA3C_RAY_TUNE_REUSE_ACTORS", "1") != "0"
    tuner = tune.Tuner(
        trainable,
        param_space={"key": tune.grid_search(keys)},
        tune_config=tune.TuneConfig(max_concurrent_trials=spec.max_concurrent or 0, reuse_actors=reuse),
        run_config=tune.RunConfig(
            name=f"{stage}-{int(time.time())}", storage_path=str(Path(ctx["dir"]) / "tune"), verbose=0,
            failure_config=tune.FailureConfig(max_failures=1),  # a retry resumes from the trial's checkpoint
            callbacks=[_Progress(stage, len(keys), quiet)], log_to_file=True))
    tuner.fit()


def _mlflow_client(uri: str):
    from mlflow.tracking import MlflowClient

    check_tracking_server(uri)
    try:
        client = MlflowClient(uri)
        client.search_experiments(max_results=1)
        return client
    except Exception as e:  # noqa: BLE001 - an unreachable or invalid store is bad input
        raise UserError(f"MLflow tracking URI {uri!r} is not usable: {str(e).strip().splitlines()[0][:200]}") from None


def _close_stale_runs(client, sd: SweepDir, spec: SweepSpec, parent_id: str, exp_id: str) -> int:
    """Runs of this sweep left RUNNING by a killed driver: trials with a run.json are resumed (their run is
    reopened by the training), anything else (no run.json points at it) is marked FAILED."""
    owned = set()
    for t in spec.trials:
        meta = _read_json(sd.trial_dir(t.key) / "run.json")
        if meta:
            owned.add(meta["mlflow_run_id"])
    n = 0
    for r in client.search_runs([exp_id], f"tags.`mlflow.parentRunId` = '{parent_id}'", max_results=50000):
        if r.info.status == "RUNNING" and r.info.run_id not in owned:
            client.set_tag(r.info.run_id, "failure_reason", "orphaned: its driver was killed before it was recorded")
            client.set_terminated(r.info.run_id, "FAILED")
            n += 1
    return n


def _mark_killed(client, sd: SweepDir, spec: SweepSpec) -> None:
    """On interrupt: unfinished trial runs become KILLED (resumable with --resume), never stay RUNNING."""
    for t in spec.trials:
        meta = _read_json(sd.trial_dir(t.key) / "run.json")
        if meta and sd.done(t.key) is None:
            try:
                client.set_terminated(meta["mlflow_run_id"], "KILLED")
            except Exception:  # noqa: BLE001
                pass


def concurrency(intervals: list[tuple[float, float]]) -> int:
    """Largest number of overlapping [start, end) intervals."""
    events = sorted([(s, 1) for s, _ in intervals] + [(e, -1) for _, e in intervals], key=lambda x: (x[0], x[1]))
    cur = best = 0
    for _, d in events:
        cur += d
        best = max(best, cur)
    return best


def run_sweep(path: str, *, out: str = DEFAULT_OUT, address: str | None = None, resume: bool = False,
              tracking_uri: str | None = None, num_cpus: int | None = None, quiet: bool = False,
              seeds: list[int] | None = None, groups: list[str] | None = None) -> dict:
    """Run (or with ``resume`` continue) a sweep file. ``tracking_uri``: default sqlite:///mlflow.db; a resumed
    sweep stays in its own store (another one given is an error). ``seeds`` / ``groups``: run only the trials of
    these seeds and groups (a chunk of the sweep; a resume keeps the chunk it started with)."""
    spec = load_spec(path)
    sd = SweepDir(Path(out).resolve() / spec.name)
    sweep_file = sd.root / SWEEP_FILE
    stored = _read_json(sweep_file)
    if resume:
        if stored is None:
            raise UserError(f"nothing to resume: {sd.root} holds no {SWEEP_FILE}; start without --resume")
        if stored["spec"] != json.loads(json.dumps(spec.raw, default=str)):
            raise UserError(f"{path} changed since the sweep in {sd.root} started; resume with the same file, "
                            "or start a new sweep (another name or --out)")
        for flag, given in (("seeds", seeds), ("groups", groups)):
            if given is not None and given != stored.get(flag):
                raise UserError(f"the sweep in {sd.root} runs {flag} {_chunk_text(stored.get(flag))}; --{flag} "
                                f"{_chunk_text(given)} differs (leave it out to resume the same chunk)")
        seeds, groups = stored.get("seeds"), stored.get("groups")
        if tracking_uri is not None and redact(absolute_uri(tracking_uri)) != stored["tracking_uri"]:
            raise UserError(f"the sweep in {sd.root} is tracked in {stored['tracking_uri']}; --tracking-uri "
                            f"{tracking_uri} differs (leave it out to resume there)")
        tracking_uri = tracking_uri or reveal(stored["tracking_uri"])  # sweep.json holds no password
    elif stored is not None or (sd.root / "trials").exists():
        raise UserError(f"{sd.root} already holds sweep {spec.name!r}; use --resume, or another --out / name")
    spec = select_chunk(spec, seeds, groups)
    tracking_uri = absolute_uri(tracking_uri or default_tracking_uri())
    export_secret(tracking_uri)  # the trials get the redacted URI and reveal it from their inherited environment
    os.environ.setdefault("RAY_AIR_NEW_OUTPUT", "0")
    os.environ.setdefault("TUNE_DISABLE_AUTO_CALLBACK_LOGGERS", "1")
    init_ray(address, num_cpus)  # before anything is written: an unreachable cluster leaves no trace
    client = _mlflow_client(tracking_uri)
    ensure_writable(sd.root, "sweep directory")
    with lock_dir(sd.root, f"{sd.root} is in use: another rma3c-ray sweep is running it; wait for it to end or "
                           f"stop it, then --resume"):
        return _run_sweep_locked(spec, sd, path, stored, tracking_uri, client, quiet,
                                 {"seeds": seeds, "groups": groups})


def _chunk_text(values: list | None) -> str:
    return "all" if values is None else ",".join(map(str, values))


def _run_sweep_locked(spec: SweepSpec, sd: SweepDir, path: str, stored: dict | None, tracking_uri: str, client,
                      quiet: bool, chunk: dict | None = None) -> dict:
    import ray

    exp_id, parent_id = _open_parent_run(spec, sd, path, stored, tracking_uri, client, quiet, chunk or {})
    ctx = {"dir": str(sd.root), "name": spec.name, "tracking_uri": redact(tracking_uri), "experiment": spec.experiment,
           "parent_run_id": parent_id, "checkpoint_every": spec.checkpoint_every,
           "trials": {t.key: t.to_dict() for t in spec.trials}}
    if not quiet:
        _print_plan(spec, sd, tracking_uri, ray.cluster_resources().get("CPU", 0))
    t0 = time.time()
    status = "FAILED"
    try:
        _run_stages(spec, sd, ctx, quiet)
        summary = _summary(sd, spec, time.time() - t0)
        ok = summary["trainings_done"] == len(spec.trials) and summary["evaluations_done"] == len(spec.trials)
        status = "FINISHED" if ok else "FAILED"
        client.log_batch(parent_id, metrics=_parent_metrics(summary))
        if not ok:
            client.set_tag(parent_id, "failure_reason", f"{summary['trainings_failed']} training(s) and "
                           f"{summary['evaluations_missing']} evaluation(s) unfinished; rerun with --resume")
        summary.update({"status": status, "dir": str(sd.root), "parent_run_id": parent_id,
                        "experiment": spec.experiment, "tracking_uri": redact(tracking_uri)})
        _write_json(sd.root / "summary.json", summary)
        return summary
    except KeyboardInterrupt:
        status = "KILLED"
        _mark_killed(client, sd, spec)
        raise
    finally:
        client.set_terminated(parent_id, status)


def _open_parent_run(spec: SweepSpec, sd: SweepDir, path: str, stored: dict | None, tracking_uri: str, client,
                     quiet: bool, chunk: dict | None = None) -> tuple[str, str]:
    """(experiment id, parent run id): a new sweep makes its parent MLflow run and writes sweep.json; a resumed
    one reopens its parent and closes what the killed driver left RUNNING."""
    if stored is None:
        exp_id = get_or_create_experiment(client, spec.experiment)
        tags = {"rma3c.role": "sweep", "sweep": spec.name, "sweep_file": str(Path(path).resolve())}
        chunk = chunk or {}
        tags.update({k: _chunk_text(v) for k, v in chunk.items() if v is not None})
        parent = client.create_run(exp_id, run_name=f"sweep-{spec.name}", tags=tags)
        parent_id = parent.info.run_id
        client.log_batch(parent_id, params=_params(spec))
        _write_json(sd.root / SWEEP_FILE, {
            "name": spec.name, "experiment": spec.experiment, "experiment_id": exp_id,
            "tracking_uri": redact(tracking_uri), "parent_run_id": parent_id,
            "spec": json.loads(json.dumps(spec.raw, default=str)), "seeds": chunk.get("seeds"),
            "groups": chunk.get("groups"),
            "trials": [t.to_dict() for t in spec.trials], "skipped": spec.skipped})
        return exp_id, parent_id
    exp_id, parent_id = stored["experiment_id"], stored["parent_run_id"]
    client.update_run(parent_id, status="RUNNING")
    close_dead_runs(client, exp_id)  # the killed driver's trials: FAILED until their training resumes
    stale = _close_stale_runs(client, sd, spec, parent_id, exp_id)
    if stale and not quiet:
        print(f"marked {stale} orphaned run(s) FAILED", flush=True)
    return exp_id, parent_id


def _print_plan(spec: SweepSpec, sd: SweepDir, tracking_uri: str, total_cpus: float) -> None:
    n_done = sum(sd.done(t.key) is not None for t in spec.trials)
    print(f"sweep {spec.name}: {len(spec.trials)} trainings ({n_done} already done), "
          f"{spec.cpus_per_trial:g} CPU per job on a cluster of {total_cpus:g} CPUs; "
          f"MLflow {redact(tracking_uri)} experiment {spec.experiment!r}; output {sd.root}", flush=True)
    for what, why in spec.skipped:
        print(f"  skipped {what}: {why}", flush=True)


def _run_stages(spec: SweepSpec, sd: SweepDir, ctx: dict, quiet: bool) -> None:
    """The three stages of the module doc, each with the jobs still pending once the one before has run."""
    first = [t.key for t in spec.trials if t.depends_on is None and sd.done(t.key) is None]
    _run_stage("train", train_job, first, ctx, spec, quiet)
    second = [t.key for t in spec.trials if t.depends_on is not None and sd.done(t.key) is None
              and sd.done(t.depends_on) is not None]
    _run_stage("train-chi*", train_job, second, ctx, spec, quiet)
    evals = [t.key for t in spec.trials if sd.done(t.key) is not None and not sd.evals_done(t)
             and all(sd.done(t.chi_key) is not None for m in t.eval_modes if m in CHI_MODES)]
    _run_stage("eval", eval_job, evals, ctx, spec, quiet)


def _params(spec: SweepSpec) -> list:
    from mlflow.entities import Param

    algos = sorted({t.algo for t in spec.trials})
    tasks = sorted({t.task for t in spec.trials})
    return [Param("trials", str(len(spec.trials))), Param("algorithms", ",".join(algos)),
            Param("tasks", ",".join(tasks)), Param("cpus_per_trial", str(spec.cpus_per_trial)),
            Param("groups", ",".join(sorted({t.group for t in spec.trials})))]


def _summary(sd: SweepDir, spec: SweepSpec, seconds: float) -> dict:
    done = {t.key: sd.done(t.key) for t in spec.trials}
    intervals = [(d["started"], d["ended"]) for d in done.values() if d]
    ev = []  # one interval per evaluation job (its modes run one after another)
    for t in spec.trials:
        rs = [r for r in (_read_json(sd.eval_file(t.key, m)) for m in t.eval_modes) if r]
        if rs:
            ev.append((min(r["started"] for r in rs), max(r["ended"] for r in rs)))
    n_done = sum(d is not None for d in done.values())
    n_eval = sum(sd.evals_done(t) for t in spec.trials)
    return {"trials": len(spec.trials), "trainings_done": n_done, "trainings_failed": len(spec.trials) - n_done,
            "evaluations_done": n_eval, "evaluations_missing": len(spec.trials) - n_eval,
            "seconds": seconds, "max_concurrent_trainings": concurrency(intervals),
            "max_concurrent_evaluations": concurrency(ev)}


def _parent_metrics(summary: dict):
    from mlflow.entities import Metric

    ts = int(time.time() * 1000)
    return [Metric(k, float(summary[k]), ts, 0) for k in
            ("trainings_done", "evaluations_done", "max_concurrent_trainings", "seconds")]


# ------------------------------------------------------------------------------------------ CLI
def add_sweep_parser(sub) -> None:
    p = sub.add_parser("sweep", help="run a sweep file's trials on a Ray cluster (Ray Tune), tracked in MLflow")
    p.add_argument("file", help="sweep YAML (see sweeps/)")
    p.add_argument("--address", default=None, help="Ray cluster: auto | host:port | ray://host:port (default: local)")
    p.add_argument("--resume", action="store_true", help="continue an interrupted sweep (finished jobs are kept)")
    p.add_argument("--out", default=DEFAULT_OUT, help=f"parent of the sweep's output directory (default {DEFAULT_OUT})")
    p.add_argument("--tracking-uri", default=None,
                   help=f"MLflow store (default ${TRACKING_ENV}, else {DEFAULT_TRACKING_URI}; --resume: the sweep's "
                        f"own; one with a password: give it in ${TRACKING_ENV}, not here, where ps shows it)")
    p.add_argument("--num-cpus", type=int, default=None, help="CPUs of the local cluster (default: all)")
    p.add_argument("--seeds", type=seed_list, default=None, metavar="S,S,...",
                   help="run only these seeds of the file: a chunk of a sweep too long for one sitting; the chunks' "
                        "reports combine with 'rma3c-ray report --merge' (a --resume keeps the chunk)")
    p.add_argument("--groups", type=name_list, default=None, metavar="G,G,...",
                   help="run only these groups of the file (a chunk, as --seeds; with its chi* tests' chi_group)")
    p.add_argument("--check", action="store_true", help="validate the file and list its trials; run nothing")
    p.add_argument("--quiet", action="store_true")
    add_json_flag(p)
    p.set_defaults(func=_cmd_sweep)


def _cmd_sweep(a) -> int:
    if a.num_cpus is not None and a.num_cpus < 1:
        raise UserError(f"--num-cpus must be >= 1, got {a.num_cpus}")
    if a.check:
        spec = select_chunk(load_spec(a.file), a.seeds, a.groups)
        for t in spec.trials:
            print(f"{t.key}: {t.episodes} episodes, eval {', '.join(t.eval_modes)}")
        for what, why in spec.skipped:
            print(f"skipped {what}: {why}")
        print(f"{len(spec.trials)} trainings")
        return 0
    summary = run_sweep(a.file, out=a.out, address=a.address, resume=a.resume, tracking_uri=a.tracking_uri,
                        num_cpus=a.num_cpus, quiet=a.quiet, seeds=a.seeds, groups=a.groups)
    print_result(summary)
    if summary["status"] != "FINISHED":
        print(f"rma3c-ray: error: sweep unfinished: {summary['trainings_failed']} training(s), "
              f"{summary['evaluations_missing']} evaluation(s) missing; rerun with --resume", file=sys.stderr)
        return 1
    return 0
