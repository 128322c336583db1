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
import sys
import tempfile
import time
from pathlib import Path

from rma3c_ray.argtypes import add_json_flag, name_list, print_result, seed_list
from rma3c_ray.errors import UserError, redact_log_records
from rma3c_ray.orchestration.sweep.spec import (ATTACK_MODES, CHI_MODES, EVAL_METRIC_KEY, SweepSpec, Trial, load_spec,
                                                parse_spec, select_chunk)
from rma3c_ray.runs.ray_utils import init_ray, leave_ray
from rma3c_ray.runs.rundir import RunDir, ensure_writable, lock_dir
from rma3c_ray.runs.settings import TrainArgs, build_config
from rma3c_ray.runs.tracking import (DEFAULT_TRACKING_URI, TRACKING_ENV, absolute_uri, check_tracking_server,
                                    close_dead_runs, default_tracking_uri, export_secret, get_or_create_experiment,
                                    redact, reveal)

# Ray, MLflow and the training / evaluation modules (torch) are imported inside the functions that use them:
# the CLI imports this module to build its parser.

DEFAULT_OUT = "sweeps_out"
DEFAULT_SCRATCH = os.path.join(tempfile.gettempdir(), "rma3c-ray-scratch")  # --no-shared-fs: on each node
SWEEP_FILE = "sweep.json"
DONE_FILE = "done.json"
CHI_DIR = "chi"  # the sweep's chi* adversaries, one checkpoint-like directory per RMA3C trial key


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
    """The sweep's record on a filesystem every node shares: done.json and eval files under the output dir."""

    def __init__(self, root: Path):
        self.root = root

    def trial_dir(self, key: str) -> Path:
        return self.root / "trials" / key

    def done(self, key: str) -> dict | None:
        return _read_json(self.trial_dir(key) / DONE_FILE)

    def eval_file(self, key: str, mode: str) -> Path:
        return self.root / "eval" / key / f"{EVAL_METRIC_KEY[mode]}.json"

    def eval_result(self, key: str, mode: str) -> dict | None:
        return _read_json(self.eval_file(key, mode))

    def evals_done(self, t: Trial) -> bool:
        return all(self.eval_file(t.key, m).is_file() for m in t.eval_modes)

    def run_id(self, key: str) -> str | None:
        """The MLflow run of trial ``key`` (its run.json's), None before its training started."""
        meta = _read_json(self.trial_dir(key) / "run.json")
        return meta["mlflow_run_id"] if meta else None

    def refresh(self) -> None:
        """Nothing cached: every question reads the files."""


DONE_TAG = "rma3c.done"  # no shared FS: a finished training's done record (JSON), on its MLflow run
EVAL_TAG = "rma3c.eval/{}"  # ... and each finished evaluation's result (JSON), by its metric key


class MlflowSweepState:
    """The sweep's record in MLflow, for clusters without a shared filesystem (``sweep --no-shared-fs``): what
    SweepDir keeps in files is kept in tags of each trial's MLflow run (``DONE_TAG``, ``EVAL_TAG``), the run
    directories travel as snapshots (``runs.transport``) and the policies as MLflow models (``runs.models``).
    The trial runs are read in one search under the sweep's parent run and cached until ``refresh``."""

    def __init__(self, client, experiment_id: str, parent_run_id: str):
        self.client, self.experiment_id, self.parent_run_id = client, experiment_id, parent_run_id
        self._runs: dict | None = None

    def refresh(self) -> None:
        self._runs = None

    def runs(self) -> dict[str, list]:
        """Trial key -> its MLflow runs (a training killed before its first snapshot leaves one behind)."""
        if self._runs is None:
            found = self.client.search_runs([self.experiment_id],
                                            f"tags.`mlflow.parentRunId` = '{self.parent_run_id}'", max_results=50000)
            self._runs = {}
            for r in found:
                if "trial" in r.data.tags:
                    self._runs.setdefault(r.data.tags["trial"], []).append(r)
        return self._runs

    def run(self, key: str):
        """The run trial ``key`` continues in: its finished one, else the newest with a snapshot, else None."""
        from rma3c_ray.runs.transport import has_snapshot

        rs = sorted(self.runs().get(key, []), key=lambda r: r.info.start_time, reverse=True)
        for pick in (lambda r: DONE_TAG in r.data.tags, has_snapshot):
            for r in rs:
                if pick(r):
                    return r
        return None

    def done(self, key: str) -> dict | None:
        r = self.run(key)
        return json.loads(r.data.tags[DONE_TAG]) if r is not None and DONE_TAG in r.data.tags else None

    def eval_result(self, key: str, mode: str) -> dict | None:
        r = self.run(key)
        tag = EVAL_TAG.format(EVAL_METRIC_KEY[mode])
        return json.loads(r.data.tags[tag]) if r is not None and tag in r.data.tags else None

    def evals_done(self, t: Trial) -> bool:
        return all(self.eval_result(t.key, m) is not None for m in t.eval_modes)

    def run_id(self, key: str) -> str | None:
        r = self.run(key)
        return r.info.run_id if r is not None else None


def sweep_state(ctx: dict, client=None):
    """The record of the sweep of ``ctx``: its directory, or (no shared FS) its MLflow runs."""
    if not ctx.get("no_shared_fs"):
        return SweepDir(Path(ctx["dir"]))
    if client is None:
        from mlflow.tracking import MlflowClient

        client = MlflowClient(reveal(ctx["tracking_uri"]))
    return MlflowSweepState(client, ctx["experiment_id"], ctx["parent_run_id"])


SCRATCH_ENV = "RMA3C_RAY_SCRATCH"  # a node's own scratch root (set where the node starts), over --scratch


def scratch_dir(ctx: dict, key: str, node_id: str) -> Path:
    """A job's node-local working directory (no shared FS), emptied before and removed after the job: under the
    node's ``$RMA3C_RAY_SCRATCH`` when its raylet has one, else the sweep's --scratch."""
    return Path(os.environ.get(SCRATCH_ENV) or ctx["scratch"]) / node_id[:12] / ctx["name"] / key


# ------------------------------------------------------------------------------------------ jobs (in Tune)
def _rma3c_checkpoint(sd: SweepDir, t: Trial, ctx: dict) -> str:
    """The chi* source of trial ``t``: its chi trial's final checkpoint, else (``--chi-from``) its copy."""
    key = t.chi_key
    done = sd.done(key)
    if done is None:
        if key in ctx.get("chi_sources", {}):
            return ctx["chi_sources"][key]
        raise RuntimeError(f"{t.key} needs the adversary of {key}, which has not finished")
    return done["checkpoint"]


def _local_policy(ref: str, ctx: dict) -> str:
    """A finished training's policy as a local path: itself, or (no shared FS) its MLflow model, fetched."""
    from rma3c_ray.runs.models import fetch_policy, is_model_uri  # deferred: MLflow, torch (see train_job)

    return fetch_policy(ref, reveal(ctx["tracking_uri"])) if is_model_uri(ref) else ref


def _fetch_trial_dir(sd: MlflowSweepState, t: Trial, ctx: dict, node: str) -> tuple[Path, bool]:
    """(the trial's node-local run directory, whether it resumes): rebuilt from its run's MLflow snapshot when
    an earlier attempt (another node, a killed driver) left one, else empty."""
    from rma3c_ray.runs.transport import download_run_dir  # deferred, as in train_job

    run_dir = scratch_dir(ctx, t.key, node)
    shutil.rmtree(run_dir, ignore_errors=True)  # what a killed attempt on this node left: MLflow has the truth
    run = sd.run(t.key)
    resumed = run is not None and download_run_dir(sd.client, run, RunDir(run_dir), bool(ctx.get("trust_store")))
    run_dir.parent.mkdir(parents=True, exist_ok=True)
    return run_dir, resumed


def train_job(config: dict, ctx: dict) -> None:
    """One training trial (a Tune function trainable): fresh, resumed, or skipped when already done."""
    redact_log_records()  # this Ray worker's log records, as the driver's
    # deferred for start-up time: the training loop brings torch, RLlib and MLflow, which `sweep --check` and
    # `--help` never need (this runs in the Tune worker)
    import ray
    from ray import tune

    from rma3c_ray.runs.resolve import resolve_perturb
    from rma3c_ray.runs.train import train

    sd = sweep_state(ctx)
    t = Trial(**{**ctx["trials"][config["key"]], "eval_modes": ()})
    if sd.done(t.key):
        tune.report({"episodes": t.episodes, "skipped": 1})
        return
    perturb = {"none": "none", "noise": "noise", "chi*-random": f"adversary:random:{t.seed}"}.get(t.train_mode) \
        or f"adversary:{_rma3c_checkpoint(sd, t, ctx)}"
    node = ray.get_runtime_context().get_node_id()
    tracking_uri = reveal(ctx["tracking_uri"])
    tags = {"rma3c.role": "trial", "group": t.group, "trial": t.key, "train_mode": t.train_mode, "d": f"{t.d:g}",
            "sweep": ctx["name"], "node_id": node}
    if t.chi_only:
        tags["chi_only"] = "true"  # the report leaves it out; the MLflow UI says why it has no tests
    remote = bool(ctx.get("no_shared_fs"))
    if remote:  # a node-local directory, from MLflow; chi* from the RMA3C run's model, fetched here
        run_dir, resume = _fetch_trial_dir(sd, t, ctx, node)
        if resume:
            perturb = None  # the run's own (its chi* copy came back with its directory)
        elif perturb.startswith("adversary:models:/"):
            tags["chi_star_model"] = perturb.split(":", 1)[1]
            perturb = resolve_perturb(perturb, tracking_uri)
    else:
        run_dir = sd.trial_dir(t.key)
        resume = (run_dir / "run.json").is_file()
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

    args = TrainArgs(algo=t.algo, env=t.task, episodes=t.episodes, seed=t.seed, perturb=perturb,
                     settings=dict(t.settings), tracking_uri=tracking_uri, experiment=ctx["experiment"],
                     out=str(run_dir.parent), name=t.key, checkpoint_every=ctx["checkpoint_every"],
                     resume=resume, quiet=True, parent_run_id=ctx["parent_run_id"], tags=tags,
                     on_iteration=progress, mlflow_state=remote)
    try:
        summary = train(args)
    finally:
        if remote:
            shutil.rmtree(run_dir, ignore_errors=True)
    record = {"run_id": summary["run_id"], "checkpoint": summary["checkpoint"],
              "final_return": summary.get("final_return"), "started": started, "ended": time.time(),
              "node_id": node, "resumed_from": summary.get("resumed_from")}
    if remote:  # later stages on any node take the policy from its MLflow model
        record["checkpoint"] = sd.client.get_run(summary["run_id"]).data.tags["model/policy"]
        sd.client.set_tag(summary["run_id"], DONE_TAG, json.dumps(record))
    else:
        _write_json(run_dir / DONE_FILE, record)
        if any(u.needs_chi and u.chi_key == t.key for u in (Trial(**d) for d in ctx["trials"].values())):
            _keep_chi_copy(ctx, t.key, record["checkpoint"], record["run_id"])  # now: a chunk cut off later keeps it
    tune.report({"episodes": summary["episodes"], "done": 1})


def eval_job(config: dict, ctx: dict) -> None:
    """Evaluate one trained policy under each of its evaluation modes; each finished mode is logged to the
    trial's MLflow run and recorded (eval/<key>/<mode>.json; no shared FS: a tag of the run) and skipped when
    recorded."""
    redact_log_records()  # this Ray worker's log records, as the driver's
    # deferred for start-up time, as in train_job (evaluation brings torch and RLlib)
    import ray
    from mlflow.tracking import MlflowClient
    from ray import tune

    from mlflow.entities import Metric

    from rma3c_ray.orchestration.evaluation import (evaluate_protocol, result_metrics, strongest_adversary,
                                                    train_best_response)

    client = MlflowClient(reveal(ctx["tracking_uri"]))
    sd = sweep_state(ctx, client)
    t = Trial(**ctx["trials"][config["key"]])
    done = sd.done(t.key)
    if done is None:
        raise RuntimeError(f"{t.key} has no finished training to evaluate")
    remote = bool(ctx.get("no_shared_fs"))
    work = scratch_dir(ctx, t.key + ".eval", ray.get_runtime_context().get_node_id()) if remote else None
    started = time.time()
    try:
        policy = _local_policy(done["checkpoint"], ctx)
        for i, mode in enumerate(t.eval_modes):
            if sd.eval_result(t.key, mode) is not None:
                continue
            k = EVAL_METRIC_KEY[mode]
            if mode in ("none", "noise"):
                perturb = mode
            elif mode in ("chi*", "noise+chi*"):  # the chi group's RMA3C adversary (RMA3C in its own group: its own)
                perturb = f"{mode.replace('chi*', 'adversary')}:{_local_policy(_rma3c_checkpoint(sd, t, ctx), ctx)}"
            elif mode in ("own", "noise+own"):  # the policy's own co-trained adversary (the authors' RMA3C columns)
                perturb = f"{mode.replace('own', 'adversary')}:{policy}"
            elif mode == "chi*-random":  # a fresh, frozen adversary: what the authors' "w/ chi*" baselines faced
                perturb = f"adversary:random:{t.seed}"
            elif mode in ATTACK_MODES:  # per-state attacks on the policy's own networks
                perturb = mode
            else:  # best-response: fresh adversaries trained against this frozen policy (Prop 4.1's MDP)
                perturb = None
            if perturb is None:
                dirs = []
                for r in range(t.br_restarts):  # the strongest of br_restarts independently seeded adversaries
                    br_dir = ((work if remote else sd.eval_file(t.key, mode).parent)
                              / ("best_response_adversary" + (f"_r{r}" if r else "")))
                    train_best_response(policy, str(br_dir), episodes=t.br_episodes, seed=t.seed + r,
                                        settings=dict(t.br_settings))
                    if remote:  # kept with the run: nothing of the node-local directory survives the job
                        client.log_artifact(done["run_id"], str(br_dir / "policy.pt"),
                                            f"eval/{k}_adversary" + (f"_r{r}" if r else ""))
                    dirs.append(br_dir)
                chosen, select = (strongest_adversary(policy, dirs, episodes=t.eval_episodes, seed=100_000 + t.seed)
                                  if len(dirs) > 1 else (0, []))
                res = evaluate_protocol(policy, f"adversary:{dirs[chosen]}", episodes=t.eval_episodes,
                                        runs=t.eval_runs, seed=100_000 + t.seed, parallel=False)
                res.update(br_restarts=t.br_restarts, worst_restart=chosen, restart_select_means=select)
                if select:
                    client.log_batch(done["run_id"], metrics=[
                        Metric(f"test/{k}/restart_select_mean_r{r}", m, int(time.time() * 1000), 0)
                        for r, m in enumerate(select)])
            else:
                res = evaluate_protocol(policy, perturb, episodes=t.eval_episodes, runs=t.eval_runs,
                                        seed=100_000 + t.seed, parallel=False)
            client.log_batch(done["run_id"], metrics=result_metrics(k, res))
            client.set_tag(done["run_id"], f"test/{k}/protocol", f"{res['runs']}x{res['episodes']}")
            record = {**res, "mode": mode, "started": started, "ended": time.time()}
            if remote:
                record["perturb"] = mode  # its local paths mean nothing elsewhere
                client.set_tag(done["run_id"], EVAL_TAG.format(k), json.dumps(record))
            else:
                _write_json(sd.eval_file(t.key, mode), record)
            tune.report({"evaluated": i + 1, "of": len(t.eval_modes)})
    finally:
        if work is not None:
            shutil.rmtree(work, ignore_errors=True)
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


def job_bundles(t: Trial, cpus: float, training: bool) -> list[dict]:
    """What Tune reserves for one job, as placement-group bundles: the job's own process, and every env-runner
    and learner actor it starts (RLlib's defaults: 1 CPU each): a training's algorithm, an evaluation's
    best-response trainer (``br_settings`` over RMA3C's defaults; its restarts run one after another).
    Reserving only the first, a full cluster never fits the actors the jobs start, and waits forever; an actor
    beyond the reserved bundles fails ("placement group bundle index 1 is invalid")."""
    bundles = [{"CPU": cpus}]
    if training:
        cfg = build_config(t.algo, t.task, t.seed, "none", dict(t.settings))
    elif "best-response" in t.eval_modes:
        cfg = build_config("rma3c", t.task, t.seed, "none", dict(t.br_settings))
    else:
        return bundles
    per_learner = 1 if cfg.num_cpus_per_learner == "auto" else cfg.num_cpus_per_learner
    bundles += [{"CPU": cfg.num_cpus_per_env_runner}] * cfg.num_env_runners
    bundles += [{"CPU": per_learner}] * cfg.num_learners
    return bundles


def placement_problems(spec: SweepSpec, node_cpus: list[float]) -> list[str]:
    """The jobs whose placement group no cluster with these nodes' CPUs can hold (Tune would wait for it
    forever): more CPUs than the cluster has, or a bundle larger than its largest node (bundles may spread over
    nodes; each one sits on one)."""
    total, largest = sum(node_cpus), max(node_cpus, default=0.0)
    out = []
    for t in spec.trials:
        for training in (True, False):
            if not training and not t.eval_modes:
                continue
            b = [x["CPU"] for x in job_bundles(t, spec.cpus_per_trial, training)]
            if sum(b) > total or max(b) > largest:
                out.append(f"{'train' if training else 'eval'}:{t.key} needs {sum(b):g} CPUs ({len(b)} bundles, "
                           f"the largest {max(b):g}) and the cluster has {total:g} (largest node {largest:g})")
    return out


def check_placement(spec: SweepSpec, node_cpus: list[float]) -> None:
    """One-line UserError naming the first job that cannot be placed (and how many more)."""
    bad = placement_problems(spec, node_cpus)
    if bad:
        more = f" (and {len(bad) - 1} more job(s))" if len(bad) > 1 else ""
        raise UserError(f"cannot place {bad[0]}{more}: lower num_env_runners / num_learners in settings or "
                        f"br_settings, or add CPUs")


def alive_node_cpus() -> list[float]:
    import ray

    return [float(n["Resources"].get("CPU", 0)) for n in ray.nodes() if n["Alive"]]


JOBS = {"train": train_job, "eval": eval_job}


def sweep_job(config: dict, ctx: dict) -> None:
    """One Tune trial of a stage: config["job"] = "train:<key>" or "eval:<key>"."""
    kind, key = config["job"].split(":", 1)
    JOBS[kind]({"key": key}, ctx)


def _run_stage(stage: str, jobs: list[str], ctx: dict, spec: SweepSpec, quiet: bool) -> None:
    """Run ``jobs`` ("train:<key>" / "eval:<key>", in the order Tune should start them) as one Tune run."""
    if not jobs:
        return
    from ray import tune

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


def _mlflow_client(uri: str):
    from mlflow.tracking import MlflowClient

    check_tracking_server(uri)
    try:
        client = MlflowClient(uri)
        client.search_experiments(max_results=1)
        return client
    except Exception as e:  # noqa: BLE001 - an unreachable or invalid store is bad input
        raise UserError(f"MLflow tracking URI {uri!r} is not usable: {str(e).strip().splitlines()[0][:200]}") from None


def _close_stale_runs(client, sd, spec: SweepSpec, parent_id: str, exp_id: str) -> int:
    """Runs of this sweep left RUNNING by a killed driver: trials with a run.json (no shared FS: a snapshot)
    are resumed (their run is reopened by the training), anything else is marked FAILED."""
    owned = {sd.run_id(t.key) for t in spec.trials} - {None}
    n = 0
    for r in client.search_runs([exp_id], f"tags.`mlflow.parentRunId` = '{parent_id}'", max_results=50000):
        if r.info.status == "RUNNING" and r.info.run_id not in owned:
            client.set_tag(r.info.run_id, "failure_reason", "orphaned: its driver was killed before it was recorded")
            client.set_terminated(r.info.run_id, "FAILED")
            n += 1
    return n


def _mark_killed(client, sd, spec: SweepSpec, exp_id: str, parent_id: str) -> None:
    """On interrupt: unfinished trial runs become KILLED (resumable with --resume), never stay RUNNING; so does
    a run a job made in the last moment, before its run directory recorded it. Ray is left first (a local
    cluster's workers are gone then), and the store is searched twice: a worker of a remote cluster outlives its
    driver for a moment, and one caught between creating its run and its first write would be missed once."""
    leave_ray()
    sd.refresh()
    ids = {sd.run_id(t.key) for t in spec.trials if sd.done(t.key) is None} - {None}
    closed: set[str] = set()
    for search in range(2):
        if search:
            time.sleep(1.0)
        for attempt in range(3):  # a trial that was writing to a sqlite store may have held its lock
            try:
                ids |= {r.info.run_id for r in client.search_runs(
                    [exp_id], f"tags.`mlflow.parentRunId` = '{parent_id}' and attributes.status = 'RUNNING'")}
                break
            except Exception:  # noqa: BLE001 - the store went away too: --resume closes them
                time.sleep(0.5 * (attempt + 1))
        for run_id in ids - closed:
            for attempt in range(5):
                try:
                    client.set_terminated(run_id, "KILLED")
                    closed.add(run_id)
                    break
                except Exception:  # noqa: BLE001 - given up after the tries: --resume closes it
                    time.sleep(0.5 * (attempt + 1))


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
    stored = _read_json(p / SWEEP_FILE)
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
        from rma3c_ray.runs.transport import check_snapshot_trust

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
        client = _mlflow_client(tracking_uri)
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
    from rma3c_ray.perturbation.chi_star import POLICY_FILE

    return {p.name: str(p) for p in sorted(root.iterdir()) if (p / POLICY_FILE).is_file()}


def _chi_sources(spec: SweepSpec, provided: dict[str, str]) -> dict[str, str]:
    """The copies this chunk uses (the chi* trials it does not train itself), each integrity-checked now: a
    tampered or half-copied one is refused before anything runs."""
    from rma3c_ray.checkpoints import verify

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
            _keep_chi_copy(ctx, key, done["checkpoint"], done["run_id"])


def _keep_chi_copy(ctx: dict, key: str, checkpoint: str, run_id: str) -> None:
    """``<sweep dir>/chi/<key>/`` from the finished chi* trial ``key`` (its training job writes it as it ends,
    ``_export_chi`` any an older driver left out), once; ``origin.json`` tells a --train-chi source apart."""
    from rma3c_ray.runs.loop import keep_chi_star  # deferred: torch

    dst = Path(ctx["dir"]) / CHI_DIR / key
    if not dst.exists():
        origin = {"trial": key, "run_id": run_id, "sweep": ctx["name"],
                  "chi_only": bool(ctx["trials"].get(key, {}).get("chi_only"))}
        keep_chi_star(_local_policy(checkpoint, ctx), dst, origin)


def _chunk_text(values: list | None) -> str:
    return "all" if values is None else ",".join(map(str, values))


def _run_sweep_locked(spec: SweepSpec, out: SweepDir, path: str, stored: dict | None, tracking_uri: str, client,
                      quiet: bool, chunk: dict | None = None, transport: dict | None = None) -> dict:
    import ray

    transport = transport or {"no_shared_fs": False, "scratch": None, "chi_from": None, "chi_sources": {}}
    exp_id, parent_id = _open_parent_run(spec, out, path, stored, tracking_uri, client, quiet, chunk or {}, transport)
    ctx = {"dir": str(out.root), "name": spec.name, "tracking_uri": redact(tracking_uri),
           "experiment": spec.experiment, "experiment_id": exp_id, "parent_run_id": parent_id,
           "checkpoint_every": spec.checkpoint_every, "trials": {t.key: t.to_dict() for t in spec.trials}, **transport}
    sd = sweep_state(ctx, client)
    if stored is not None:
        stale = _close_stale_runs(client, sd, spec, parent_id, exp_id)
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
        client.log_batch(parent_id, metrics=_parent_metrics(summary))
        if not ok:
            client.set_tag(parent_id, "failure_reason", f"{summary['trainings_failed']} training(s) and "
                           f"{summary['evaluations_missing']} evaluation(s) unfinished; rerun with --resume")
        summary.update({"status": status, "dir": str(out.root), "parent_run_id": parent_id,
                        "experiment": spec.experiment, "tracking_uri": redact(tracking_uri),
                        "no_shared_fs": transport["no_shared_fs"]})
        _write_json(out.root / "summary.json", summary)
        return summary
    except KeyboardInterrupt:
        status = "KILLED"
        _mark_killed(client, sd, spec, exp_id, parent_id)
        raise
    finally:
        client.set_terminated(parent_id, status)


def _open_parent_run(spec: SweepSpec, sd: SweepDir, path: str, stored: dict | None, tracking_uri: str, client,
                     quiet: bool, chunk: dict | None = None, transport: dict | None = None) -> tuple[str, str]:
    """(experiment id, parent run id): a new sweep makes its parent MLflow run and writes sweep.json; a resumed
    one reopens its parent and closes what the killed driver left RUNNING."""
    if stored is None:
        exp_id = get_or_create_experiment(client, spec.experiment)
        tags = {"rma3c.role": "sweep", "sweep": spec.name, "sweep_file": str(Path(path).resolve())}
        chunk = chunk or {}
        tags.update({k: "true" if v is True else _chunk_text(v) for k, v in chunk.items() if v is not None})
        if (transport or {}).get("no_shared_fs"):
            tags["no_shared_fs"] = "true"
        if (transport or {}).get("chi_from"):
            tags["chi_from"] = transport["chi_from"]
        parent = client.create_run(exp_id, run_name=f"sweep-{spec.name}", tags=tags)
        parent_id = parent.info.run_id
        client.log_batch(parent_id, params=_params(spec))
        _write_json(sd.root / SWEEP_FILE, {
            "name": spec.name, "experiment": spec.experiment, "experiment_id": exp_id,
            "tracking_uri": redact(tracking_uri), "parent_run_id": parent_id,
            "spec": json.loads(json.dumps(spec.raw, default=str)), "seeds": chunk.get("seeds"),
            "groups": chunk.get("groups"), "train_chi": bool(chunk.get("train_chi")), **(transport or {}),
            "trials": [t.to_dict() for t in spec.trials], "skipped": spec.skipped})
        return exp_id, parent_id
    exp_id, parent_id = stored["experiment_id"], stored["parent_run_id"]
    client.update_run(parent_id, status="RUNNING")
    close_dead_runs(client, exp_id)  # the killed driver's trials: FAILED until their training resumes
    return exp_id, parent_id


def _print_plan(spec: SweepSpec, sd, tracking_uri: str, total_cpus: float | None) -> None:
    """``total_cpus``: the cluster's, None when nothing is left to run (no cluster started)."""
    n_done = sum(sd.done(t.key) is not None for t in spec.trials)
    where = (f"output {sd.root}" if isinstance(sd, SweepDir) else
             "no shared filesystem: jobs work in node-local scratch, everything through MLflow")
    n_chi = sum(t.chi_only for t in spec.trials)
    chi = f"; {n_chi} of the trainings for their chi* adversaries alone (--train-chi)" if n_chi else ""
    cluster = ("nothing left to run" if total_cpus is None else
               f"{spec.cpus_per_trial:g} CPU per job on a cluster of {total_cpus:g} CPUs")
    print(f"sweep {spec.name}: {len(spec.trials)} trainings ({n_done} already done{chi}), {cluster}; "
          f"MLflow {redact(tracking_uri)} experiment {spec.experiment!r}; {where}", flush=True)
    for what, why in spec.skipped:
        print(f"  skipped {what}: {why}", flush=True)


def _clean_scratch(ctx: dict) -> None:
    """No shared FS: remove this sweep's scratch on every live node (before the stages, what jobs of a killed
    driver left; after them, anything a failed job left). Nothing of the sweep runs at these points."""
    import ray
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

    _run_stage("train", [f"train:{t.key}" for t in spec.trials if t.depends_on is None and sd.done(t.key) is None],
               ctx, spec, quiet)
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


def _params(spec: SweepSpec) -> list:
    from mlflow.entities import Param

    tested = [t for t in spec.trials if not t.chi_only]  # chi*-only sources: their own param
    algos = sorted({t.algo for t in tested})
    tasks = sorted({t.task for t in tested})
    return [Param("trials", str(len(tested))), Param("algorithms", ",".join(algos)),
            Param("tasks", ",".join(tasks)), Param("cpus_per_trial", str(spec.cpus_per_trial)),
            Param("groups", ",".join(sorted({t.group for t in tested}))),
            Param("chi_only_trainings", str(len(spec.trials) - len(tested)))]


def _summary(sd, spec: SweepSpec, seconds: float) -> dict:
    done = {t.key: sd.done(t.key) for t in spec.trials}
    intervals = [(d["started"], d["ended"]) for d in done.values() if d]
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


def _parent_metrics(summary: dict):
    from mlflow.entities import Metric

    ts = int(time.time() * 1000)
    return [Metric(k, float(summary[k]), ts, 0) for k in
            ("trainings_done", "evaluations_done", "max_concurrent_trainings", "seconds")]


# ------------------------------------------------------------------------------------------ CLI
def add_sweep_parser(sub) -> None:
    p = sub.add_parser("sweep", help="run a sweep file's trials on a Ray cluster (Ray Tune), tracked in MLflow")
    p.add_argument("file", help="sweep YAML (see sweeps/); with --resume also a started sweep's directory")
    p.add_argument("--address", default=None, help="Ray cluster: auto | host:port | ray://host:port (default: local)")
    p.add_argument("--resume", action="store_true", help="continue an interrupted sweep (finished jobs are kept)")
    p.add_argument("--out", default=None, help=f"parent of the sweep's output directory (default {DEFAULT_OUT})")
    p.add_argument("--tracking-uri", default=None,
                   help=f"MLflow store (default ${TRACKING_ENV}, else {DEFAULT_TRACKING_URI}; --resume: the sweep's "
                        f"own; one with a password: give it in ${TRACKING_ENV}, not here, where ps shows it)")
    p.add_argument("--num-cpus", type=int, default=None, help="CPUs of the local cluster (default: all)")
    p.add_argument("--seeds", type=seed_list, default=None, metavar="S,S,...",
                   help="run only these seeds of the file: a chunk of a sweep too long for one sitting; the chunks' "
                        "reports combine with 'rma3c-ray report --merge' (a --resume keeps the chunk)")
    p.add_argument("--groups", type=name_list, default=None, metavar="G,G,...",
                   help="run only these groups of the file (a chunk, as --seeds; with its chi* tests' chi_group)")
    p.add_argument("--no-shared-fs", action="store_true", default=None,
                   help="the nodes share no filesystem: jobs work in node-local --scratch and pass checkpoints, "
                        "policies and results through the MLflow server (needs an http tracking URI with an "
                        "artifact store; cluster/README.md); a --resume keeps the mode")
    p.add_argument("--trust-store", action="store_true",
                   help="--no-shared-fs: restore trials' run directories from the MLflow store without a checkpoint "
                        "signing key ($RMA3C_RAY_CHECKPOINT_KEY on every node): their checkpoints are pickles, so "
                        "whoever can write to the store could run code on the nodes")
    p.add_argument("--scratch", default=None,
                   help=f"--no-shared-fs: each node's working directory (default {DEFAULT_SCRATCH})")
    p.add_argument("--chi-from", metavar="DIR", default=None,
                   help=f"take chi* for the trials whose chi group this chunk does not run from DIR/<RMA3C trial "
                        f"key>/ (an earlier chunk's <sweep dir>/{CHI_DIR}/, e.g. committed); a --resume keeps it")
    p.add_argument("--train-chi", action="store_true",
                   help="train the chi* sources this chunk's chi* tests need and --chi-from does not hold (the chi "
                        "group's RMA3C trials of its seeds), for their adversaries only: no tests, not reported, "
                        "so the chunk merges with the chunk that reported them; a --resume keeps it")
    p.add_argument("--check", action="store_true", help="validate the file and list its trials; run nothing")
    p.add_argument("--quiet", action="store_true")
    add_json_flag(p)
    p.set_defaults(func=_cmd_sweep)


def _cmd_sweep(a) -> int:
    if a.num_cpus is not None and a.num_cpus < 1:
        raise UserError(f"--num-cpus must be >= 1, got {a.num_cpus}")
    if a.check:
        spec = select_chunk(sweep_source(a.file, a.out, True)[0], a.seeds, a.groups,
                            frozenset(chi_copies(a.chi_from)), a.train_chi)
        for t in spec.trials:
            tests = "for its chi* adversaries only, no tests" if t.chi_only else f"eval {', '.join(t.eval_modes)}"
            print(f"{t.key}: {t.episodes} episodes, {tests}")
        for what, why in spec.skipped:
            print(f"skipped {what}: {why}")
        print(f"{len(spec.trials)} trainings")
        # what the jobs' placement groups need against the cluster named (--address) or this machine's CPUs
        if a.address:
            init_ray(a.address, None)
            nodes = alive_node_cpus()
        else:
            nodes = [float(a.num_cpus or os.cpu_count() or 1)]
        check_placement(spec, nodes)
        return 0
    summary = run_sweep(a.file, out=a.out, address=a.address, resume=a.resume, tracking_uri=a.tracking_uri,
                        num_cpus=a.num_cpus, quiet=a.quiet, seeds=a.seeds, groups=a.groups,
                        no_shared_fs=a.no_shared_fs, scratch=a.scratch, chi_from=a.chi_from,
                        train_chi=a.train_chi, trust_store=a.trust_store)
    print_result(summary)
    if summary["status"] != "FINISHED":
        print(f"rma3c-ray: error: sweep unfinished: {summary['trainings_failed']} training(s), "
              f"{summary['evaluations_missing']} evaluation(s) missing; rerun with --resume", file=sys.stderr)
        return 1
    return 0
