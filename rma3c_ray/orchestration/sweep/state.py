"""Where a sweep keeps its record: its directory (``SweepDir``) or, without a shared filesystem, its MLflow
runs (``MlflowSweepState``); and each job's node-local scratch directory."""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

from rma3c_ray.orchestration.sweep.spec import EVAL_METRIC_KEY, Trial
from rma3c_ray.runs.tracking import reveal
from rma3c_ray.runs.transport import has_snapshot

# MLflow is imported inside the function that uses it: the CLI imports this module to build its parser.

DEFAULT_OUT = "sweeps_out"
DEFAULT_SCRATCH = os.path.join(tempfile.gettempdir(), "rma3c-ray-scratch")  # --no-shared-fs: on each node
SWEEP_FILE = "sweep.json"
DONE_FILE = "done.json"
CHI_DIR = "chi"  # the sweep's chi* adversaries, one checkpoint-like directory per RMA3C trial key


def write_json(path: Path, obj) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(obj, indent=2, default=str))
    os.replace(tmp, path)


def read_json(path: Path):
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
        return read_json(self.trial_dir(key) / DONE_FILE)

    def eval_file(self, key: str, mode: str) -> Path:
        return self.root / "eval" / key / f"{EVAL_METRIC_KEY[mode]}.json"

    def eval_result(self, key: str, mode: str) -> dict | None:
        return read_json(self.eval_file(key, mode))

    def evals_done(self, t: Trial) -> bool:
        return all(self.eval_file(t.key, m).is_file() for m in t.eval_modes)

    def run_id(self, key: str) -> str | None:
        """The MLflow run of trial ``key`` (its run.json's), None before its training started."""
        meta = read_json(self.trial_dir(key) / "run.json")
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
        from mlflow.tracking import MlflowClient  # deferred: MLflow is slow to import

        client = MlflowClient(reveal(ctx["tracking_uri"]))
    return MlflowSweepState(client, ctx["experiment_id"], ctx["parent_run_id"])


SCRATCH_ENV = "RMA3C_RAY_SCRATCH"  # a node's own scratch root (set where the node starts), over --scratch


def scratch_dir(ctx: dict, key: str, node_id: str) -> Path:
    """A job's node-local working directory (no shared FS), emptied before and removed after the job: under the
    node's ``$RMA3C_RAY_SCRATCH`` when its raylet has one, else the sweep's --scratch."""
    return Path(os.environ.get(SCRATCH_ENV) or ctx["scratch"]) / node_id[:12] / ctx["name"] / key
