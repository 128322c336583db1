"""MLflow helpers shared by the commands.

Runs whose process died: a run records the host and pid that drive it; any later command on that host
that opens the experiment marks the RUNNING runs of dead processes FAILED, so no run stays RUNNING forever.
(``--resume`` reopens such a run: FAILED -> RUNNING -> FINISHED.)"""

from __future__ import annotations

import os
import socket

from rma3c_ray.errors import UserError

HOST_TAG, PID_TAG = "rma3c.host", "rma3c.pid"


def owner_tags() -> dict:
    return {HOST_TAG: socket.gethostname(), PID_TAG: str(os.getpid())}


def pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's process: alive
        return True
    return True


def close_dead_runs(client, experiment_id: str, keep: str | None = None) -> list[str]:
    """Mark FAILED the RUNNING runs of ``experiment_id`` driven by a process of this host that no longer exists."""
    host = socket.gethostname()
    closed = []
    runs = client.search_runs([experiment_id], "attributes.status = 'RUNNING'", max_results=50000)
    for r in runs:
        tags = r.data.tags
        if r.info.run_id == keep or tags.get(HOST_TAG) != host or not tags.get(PID_TAG, "").isdigit():
            continue
        pid = int(tags[PID_TAG])
        if not pid_alive(pid):
            client.set_tag(r.info.run_id, "failure_reason",
                           f"its process {pid} on {host} ended without closing the run (killed?); resume it with --resume")
            client.set_terminated(r.info.run_id, "FAILED")
            closed.append(r.info.run_id)
    return closed


def checkpoint_of_run(run_id: str, tracking_uri: str | None) -> str:
    """The final checkpoint a finished ``rma3c-ray train`` run recorded in its ``checkpoint_path`` tag."""
    from mlflow.tracking import MlflowClient

    from rma3c_ray.runs.train import DEFAULT_TRACKING_URI, absolute_uri

    uri = absolute_uri(tracking_uri or DEFAULT_TRACKING_URI)
    try:
        run = MlflowClient(uri).get_run(run_id)
    except Exception as e:  # noqa: BLE001 - unknown id, unusable store
        raise UserError(f"no MLflow run {run_id!r} in {uri}: {str(e).strip().splitlines()[0][:160]}") from None
    path = run.data.tags.get("checkpoint_path")
    if not path:
        raise UserError(f"MLflow run {run_id} has no final checkpoint (status {run.info.status}); "
                        "evaluate a finished training, or use --run-dir for its latest checkpoint")
    return path
