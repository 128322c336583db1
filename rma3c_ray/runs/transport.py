"""A run directory that travels through MLflow: for clusters without a shared filesystem.

A training with ``TrainArgs.mlflow_state`` uploads a snapshot of its run directory (run.json, ``latest``, the
latest complete checkpoint with its replay buffer, the chi* copy) to its MLflow run's artifact store after it
starts and after every checkpoint, as one tar file under a new name (``state/run_dir_<time>.tar``), then
records that name and the file's sha256 in the run's tag ``rma3c.state``, then deletes the older files. A
later process on any node (``--resume`` of a sweep whose trial ran elsewhere) rebuilds the run directory from
the file the tag names: the download is checked against its sha256 before anything is unpacked, and each
checkpoint's own manifest is checked again before it is restored. A writer killed anywhere leaves the tag on a
complete file (a new name, not an overwrite: a file replaced under a tag that still names it would be half
new).

Cost: the replay buffer goes up with every checkpoint (a sweep's ``checkpoint_every`` sets how often); with a
shared filesystem none of this runs."""

from __future__ import annotations

import json
import os
import shutil
import tarfile
import tempfile
import time
from pathlib import Path

from rma3c_ray.checkpoints import sha256_file
from rma3c_ray.errors import CheckpointError
from rma3c_ray.runs.rundir import CHI_STAR_DIR, RunDir

STATE_DIR = "state"
STATE_TAG = "rma3c.state"  # "<sha256 of the tar> <latest checkpoint name or -> <file name under state/>"
_ROOT_FILE = "snapshot.json"  # inside the tar: the directory it was taken from


def upload_run_dir(client, run_id: str, run_dir: RunDir) -> str:
    """Snapshot ``run_dir`` into its MLflow run (see the module doc); returns the checkpoint name it holds."""
    latest = run_dir.latest()
    with tempfile.TemporaryDirectory() as d:
        tar, root = Path(d) / f"run_dir_{time.time_ns()}.tar", Path(d) / _ROOT_FILE
        root.write_text(json.dumps({"root": str(run_dir.root)}))
        with tarfile.open(tar, "w") as tf:
            tf.add(root, _ROOT_FILE)
            tf.add(run_dir.meta_file, "run.json")
            if latest is not None:
                name = (run_dir.root / "latest").read_text().strip()
                tf.add(run_dir.root / "latest", "latest")
                tf.add(latest, f"checkpoints/{name}")
            chi = run_dir.root / CHI_STAR_DIR
            if chi.is_dir():
                tf.add(chi, CHI_STAR_DIR)
        client.log_artifact(run_id, str(tar), STATE_DIR)
        held = latest.name if latest is not None else "-"
        client.set_tag(run_id, STATE_TAG, f"{sha256_file(tar)} {held} {tar.name}")  # after the upload: a complete file
    for old in client.list_artifacts(run_id, STATE_DIR):  # the previous one, and any a killed writer left
        if Path(old.path).name != tar.name:
            _delete(client, run_id, old.path)
    return held


def _delete(client, run_id: str, path: str) -> None:
    """Best effort (not every artifact store deletes): a leftover old snapshot costs space, not correctness."""
    from mlflow.store.artifact.artifact_repository_registry import get_artifact_repository

    try:
        get_artifact_repository(client.get_run(run_id).info.artifact_uri).delete_artifacts(path)
    except Exception:  # noqa: BLE001
        pass


def has_snapshot(run) -> bool:
    return STATE_TAG in run.data.tags


def download_run_dir(client, run, run_dir: RunDir) -> bool:
    """Rebuild ``run_dir`` (emptied first) from the snapshot of MLflow run ``run``; False when it has none.
    Paths inside run.json that pointed into the snapshot's old directory are moved to the new one."""
    tag = run.data.tags.get(STATE_TAG)
    if not tag:
        return False
    sha, _, name = tag.split()
    with tempfile.TemporaryDirectory() as d:
        try:
            path = Path(client.download_artifacts(run.info.run_id, f"{STATE_DIR}/{name}", d))
        except Exception as e:  # noqa: BLE001 - artifact store unreachable or the file gone
            raise CheckpointError(f"cannot fetch the run directory of MLflow run {run.info.run_id}: "
                                  f"{str(e).strip().splitlines()[0][:200]}") from None
        if sha256_file(path) != sha:
            raise CheckpointError(f"the run directory snapshot of MLflow run {run.info.run_id} does not match the "
                                  f"sha256 its {STATE_TAG} tag records: refused")
        shutil.rmtree(run_dir.root, ignore_errors=True)
        tmp = run_dir.root.with_name(run_dir.root.name + ".fetch")
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir(parents=True)
        with tarfile.open(path) as tf:
            tf.extractall(tmp, filter="data")  # no absolute paths, links out, or devices
        old = json.loads((tmp / _ROOT_FILE).read_text())["root"]
        (tmp / _ROOT_FILE).unlink()
        os.replace(tmp, run_dir.root)
    if old != str(run_dir.root):
        meta = run_dir.read_meta()
        for k in ("perturb",):
            mode, sep, src = meta[k].partition(":")
            if sep and src.startswith(old + "/"):
                meta[k] = f"{mode}:{run_dir.root}{src[len(old):]}"
        run_dir.write_meta(meta)
    return True
