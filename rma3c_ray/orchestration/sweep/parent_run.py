"""A sweep's MLflow bookkeeping: the store's client, the parent run (made, or reopened on resume, with the
chunk's tags and the sweep's params and summary metrics), and the trial runs a killed driver left RUNNING."""

from __future__ import annotations

import json
import time
from pathlib import Path

from rma3c_ray.errors import UserError
from rma3c_ray.orchestration.sweep.spec import SweepSpec
from rma3c_ray.orchestration.sweep.state import SWEEP_FILE, SweepDir, write_json
from rma3c_ray.runs.ray_utils import leave_ray
from rma3c_ray.runs.tracking import (check_tracking_server, close_dead_runs, get_or_create_experiment, redact,
                                     store_init_lock)


def mlflow_client(uri: str):
    from mlflow.tracking import MlflowClient  # deferred: MLflow is slow to import

    check_tracking_server(uri)
    try:
        with store_init_lock(uri):
            client = MlflowClient(uri)
            client.search_experiments(max_results=1)
        return client
    except Exception as e:  # noqa: BLE001 - an unreachable or invalid store is bad input
        raise UserError(f"MLflow tracking URI {uri!r} is not usable: {str(e).strip().splitlines()[0][:200]}") from None


def close_stale_runs(client, sd, spec: SweepSpec, parent_id: str, exp_id: str) -> int:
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


def mark_killed(client, sd, spec: SweepSpec, exp_id: str, parent_id: str) -> None:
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


def chunk_text(values: list | None) -> str:
    return "all" if values is None else ",".join(map(str, values))


def open_parent_run(spec: SweepSpec, sd: SweepDir, path: str, stored: dict | None, tracking_uri: str, client,
                     quiet: bool, chunk: dict | None = None, transport: dict | None = None) -> tuple[str, str]:
    """(experiment id, parent run id): a new sweep makes its parent MLflow run and writes sweep.json; a resumed
    one reopens its parent and closes what the killed driver left RUNNING."""
    if stored is None:
        exp_id = get_or_create_experiment(client, spec.experiment)
        tags = {"rma3c.role": "sweep", "sweep": spec.name, "sweep_file": str(Path(path).resolve())}
        chunk = chunk or {}
        tags.update({k: "true" if v is True else chunk_text(v) for k, v in chunk.items() if v is not None})
        if (transport or {}).get("no_shared_fs"):
            tags["no_shared_fs"] = "true"
        if (transport or {}).get("chi_from"):
            tags["chi_from"] = transport["chi_from"]
        parent = client.create_run(exp_id, run_name=f"sweep-{spec.name}", tags=tags)
        parent_id = parent.info.run_id
        client.log_batch(parent_id, params=params(spec))
        write_json(sd.root / SWEEP_FILE, {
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


def params(spec: SweepSpec) -> list:
    from mlflow.entities import Param  # deferred: MLflow is slow to import

    tested = [t for t in spec.trials if not t.chi_only]  # chi*-only sources: their own param
    algos = sorted({t.algo for t in tested})
    tasks = sorted({t.task for t in tested})
    return [Param("trials", str(len(tested))), Param("algorithms", ",".join(algos)),
            Param("tasks", ",".join(tasks)), Param("cpus_per_trial", str(spec.cpus_per_trial)),
            Param("groups", ",".join(sorted({t.group for t in tested}))),
            Param("chi_only_trainings", str(len(spec.trials) - len(tested)))]


def parent_metrics(summary: dict):
    from mlflow.entities import Metric  # deferred: MLflow is slow to import

    ts = int(time.time() * 1000)
    return [Metric(k, float(summary[k]), ts, 0) for k in
            ("trainings_done", "evaluations_done", "max_concurrent_trainings", "seconds")]
