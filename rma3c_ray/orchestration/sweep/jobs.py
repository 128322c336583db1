"""The jobs a sweep runs as Tune trials (in Ray workers): a training, an evaluation, and what Tune must reserve
for each (placement-group bundles, checked against the cluster before anything starts)."""

from __future__ import annotations

import json
import shutil
import time
from pathlib import Path

from rma3c_ray.errors import UserError, redact_log_records
from rma3c_ray.orchestration.sweep.spec import ATTACK_MODES, EVAL_METRIC_KEY, THREAT_KEYS, SweepSpec, Trial
from rma3c_ray.orchestration.sweep.state import (CHI_DIR, DONE_FILE, DONE_TAG, EVAL_TAG, MlflowSweepState, SweepDir,
                                                 scratch_dir, sweep_state, write_json)
from rma3c_ray.runs.rundir import RunDir
from rma3c_ray.runs.settings import TrainArgs, build_config, config_params
from rma3c_ray.runs.tracking import owner_tags, reveal

# Ray, MLflow and the training / evaluation modules (torch) are imported inside the functions that use them:
# the CLI imports this module to build its parser.


def _rma3c_checkpoint(sd: SweepDir, t: Trial, ctx: dict) -> str:
    """The chi* source of trial ``t``: its chi trial's final checkpoint, else (``--chi-from``) its copy."""
    key = t.chi_key
    done = sd.done(key)
    if done is None:
        if key in ctx.get("chi_sources", {}):
            return ctx["chi_sources"][key]
        raise RuntimeError(f"{t.key} needs the adversary of {key}, which has not finished")
    return done["checkpoint"]


def local_policy(ref: str, ctx: dict) -> str:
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


def keep_chi_copy(ctx: dict, key: str, checkpoint: str, run_id: str) -> None:
    """``<sweep dir>/chi/<key>/`` from the finished chi* trial ``key`` (its training job writes it as it ends,
    ``_export_chi`` any an older driver left out), once; ``origin.json`` tells a --train-chi source apart."""
    from rma3c_ray.runs.loop import keep_chi_star  # deferred: torch

    dst = Path(ctx["dir"]) / CHI_DIR / key
    if not dst.exists():
        origin = {"trial": key, "run_id": run_id, "sweep": ctx["name"],
                  "chi_only": bool(ctx["trials"].get(key, {}).get("chi_only"))}
        keep_chi_star(local_policy(checkpoint, ctx), dst, origin)


def train_job(config: dict, ctx: dict) -> None:
    """One training trial (a Tune function trainable): fresh, resumed, or skipped when already done."""
    redact_log_records()  # this Ray worker's log records, as the driver's
    # deferred for start-up time: the training loop brings torch, RLlib and MLflow, which `sweep --check` and
    # `--help` never need (this runs in the Tune worker)
    import ray
    from ray import tune

    # deferred: torch, RLlib and MLflow are slow to import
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
                     on_iteration=progress, mlflow_state=remote, snapshot_every=ctx.get("snapshot_every", 1))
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
        write_json(run_dir / DONE_FILE, record)
        if any(u.needs_chi and u.chi_key == t.key for u in (Trial(**d) for d in ctx["trials"].values())):
            keep_chi_copy(ctx, t.key, record["checkpoint"], record["run_id"])  # now: a chunk cut off later keeps it
    tune.report({"episodes": summary["episodes"], "done": 1})


# what an adopting trial's run does not copy from the training's: its tests and the sweep's record of them
_OWN = ("test/", "rma3c.eval/", "eval_modes", DONE_TAG, "mlflow.runName")


def adopt_training(sd, t: Trial, ctx: dict) -> None:
    """Trial ``t`` shares the finished training of ``t.trained_by`` (``spec.share_trainings``): it gets an MLflow
    run of its own under the sweep's parent, with the training's params, tags and metric histories (its curve,
    its train/ metrics) and its own group, d and threat model, and a done record that points at the training's
    policy. Its tests then run on that policy under its own threat model (``eval_job``). In the driver, after
    the train stage; idempotent (a killed adoption leaves a run without a done record, closed FAILED and
    replaced)."""
    from mlflow.entities import Metric, Param  # deferred: MLflow is slow to import

    done = sd.done(t.trained_by)
    if done is None or sd.done(t.key) is not None:
        return
    client = sd.client if isinstance(sd, MlflowSweepState) else _client(ctx)
    src = client.get_run(done["run_id"])
    tags = {k: v for k, v in src.data.tags.items() if not k.startswith(_OWN)}
    tags.update({"trial": t.key, "group": t.group, "d": f"{t.d:g}", "trained_by": t.trained_by,
                 "trained_by_run": done["run_id"], **owner_tags()})
    run = client.create_run(src.info.experiment_id, run_name=t.key, tags=tags)
    rid = run.info.run_id
    # its params are the ones its own training would have logged: the same but for d and the threat model
    params = [Param(k, v) for k, v in config_params(build_config(t.algo, t.task, t.seed, "none",
                                                                 dict(t.settings))).items()]
    for i in range(0, len(params), 100):  # MLflow's batch limits
        client.log_batch(rid, params=params[i:i + 100])
    metrics = [Metric(k, m.value, m.timestamp, m.step) for k in src.data.metrics if not k.startswith("test/")
               for m in client.get_metric_history(done["run_id"], k)]
    for i in range(0, len(metrics), 1000):
        client.log_batch(rid, metrics=metrics[i:i + 1000])
    record = {**done, "run_id": rid, "trained_by": t.trained_by, "trained_by_run": done["run_id"]}
    if isinstance(sd, MlflowSweepState):
        client.set_tag(rid, DONE_TAG, json.dumps(record))
    else:
        write_json(sd.trial_dir(t.key) / "run.json", {"mlflow_run_id": rid, "trained_by": t.trained_by})
        write_json(sd.trial_dir(t.key) / DONE_FILE, record)
    client.set_terminated(rid, "FINISHED")


def _client(ctx: dict):
    from mlflow.tracking import MlflowClient  # deferred: MLflow is slow to import

    return MlflowClient(reveal(ctx["tracking_uri"]))


def eval_job(config: dict, ctx: dict) -> None:
    """Evaluate one trained policy under each of its evaluation modes; each finished mode is logged to the
    trial's MLflow run and recorded (eval/<key>/<mode>.json; no shared FS: a tag of the run) and skipped when
    recorded."""
    redact_log_records()  # this Ray worker's log records, as the driver's
    # deferred for start-up time, as in train_job (evaluation brings torch and RLlib)
    import ray
    from mlflow.tracking import MlflowClient
    from ray import tune

    from mlflow.entities import Metric  # deferred: MLflow is slow to import

    # deferred: torch and RLlib are slow to import
    from rma3c_ray.orchestration.evaluation import (evaluate_protocol, result_metrics, strongest_adversary,
                                                    train_best_response)

    client = MlflowClient(reveal(ctx["tracking_uri"]))
    sd = sweep_state(ctx, client)
    t = Trial(**ctx["trials"][config["key"]])
    done = sd.done(t.key)
    if done is None:
        raise RuntimeError(f"{t.key} has no finished training to evaluate")
    remote = bool(ctx.get("no_shared_fs"))
    # a shared training's policy carries the threat model of the trial that trained it: test under this one's
    over = {"d": t.d, "threat": {k: t.settings[k] for k in THREAT_KEYS[1:] if k in t.settings}} if t.trained_by \
        else {}
    work = scratch_dir(ctx, t.key + ".eval", ray.get_runtime_context().get_node_id()) if remote else None
    started = time.time()
    try:
        policy = local_policy(done["checkpoint"], ctx)
        for i, mode in enumerate(t.eval_modes):
            if sd.eval_result(t.key, mode) is not None:
                continue
            k = EVAL_METRIC_KEY[mode]
            if mode in ("none", "noise"):
                perturb = mode
            elif mode in ("chi*", "noise+chi*"):  # the chi group's RMA3C adversary (RMA3C in its own group: its own)
                perturb = f"{mode.replace('chi*', 'adversary')}:{local_policy(_rma3c_checkpoint(sd, t, ctx), ctx)}"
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
                                        settings=dict(t.br_settings), **over)
                    if remote:  # kept with the run: nothing of the node-local directory survives the job
                        client.log_artifact(done["run_id"], str(br_dir / "policy.pt"),
                                            f"eval/{k}_adversary" + (f"_r{r}" if r else ""))
                    dirs.append(br_dir)
                chosen, select = (strongest_adversary(policy, dirs, episodes=t.eval_episodes, seed=100_000 + t.seed,
                                                      **over) if len(dirs) > 1 else (0, []))
                res = evaluate_protocol(policy, f"adversary:{dirs[chosen]}", episodes=t.eval_episodes,
                                        runs=t.eval_runs, seed=100_000 + t.seed, parallel=False, **over)
                res.update(br_restarts=t.br_restarts, worst_restart=chosen, restart_select_means=select)
                if select:
                    client.log_batch(done["run_id"], metrics=[
                        Metric(f"test/{k}/restart_select_mean_r{r}", m, int(time.time() * 1000), 0)
                        for r, m in enumerate(select)])
            else:
                res = evaluate_protocol(policy, perturb, episodes=t.eval_episodes, runs=t.eval_runs,
                                        seed=100_000 + t.seed, parallel=False, **over)
            client.log_batch(done["run_id"], metrics=result_metrics(k, res))
            client.set_tag(done["run_id"], f"test/{k}/protocol", f"{res['runs']}x{res['episodes']}")
            record = {**res, "mode": mode, "started": started, "ended": time.time()}
            if remote:
                record["perturb"] = mode  # its local paths mean nothing elsewhere
                client.set_tag(done["run_id"], EVAL_TAG.format(k), json.dumps(record))
            else:
                write_json(sd.eval_file(t.key, mode), record)
            tune.report({"evaluated": i + 1, "of": len(t.eval_modes)})
    finally:
        if work is not None:
            shutil.rmtree(work, ignore_errors=True)
    client.set_tag(done["run_id"], "eval_modes", ",".join(t.eval_modes))
    tune.report({"evaluated": len(t.eval_modes), "of": len(t.eval_modes), "done": 1})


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
    import ray  # deferred: Ray is slow to import

    return [float(n["Resources"].get("CPU", 0)) for n in ray.nodes() if n["Alive"]]


JOBS = {"train": train_job, "eval": eval_job}


def sweep_job(config: dict, ctx: dict) -> None:
    """One Tune trial of a stage: config["job"] = "train:<key>" or "eval:<key>"."""
    kind, key = config["job"].split(":", 1)
    JOBS[kind]({"key": key}, ctx)
