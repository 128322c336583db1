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

Trust: the sha256 sits in the same store as the tar, so it catches a broken transfer, not a writer of the store.
A checkpoint holds RLlib's pickled state, and restoring it runs whatever the pickle says; so a snapshot is
restored only when its checkpoints' manifests are signed with the key this process holds
(``RMA3C_RAY_CHECKPOINT_KEY``, ``checkpoints``: the trainer signed them with the same key), or when the user
says they trust whoever can write to the store (``--trust-store``). Unpacked and verified aside first: the run
directory here is replaced only by a snapshot that passed.

Cost: the replay buffer goes up with every snapshot (its next_obs stored by reference, about 300 bytes per row on
cn: ``algorithms.common.buffer``), each one's size logged as the run's ``snapshot_bytes`` metric; the final
checkpoint is not logged again beside it. ``snapshot_every`` k (``train --snapshot-every``, a sweep's
``snapshot_every``) uploads every k-th checkpoint and the final one: the bytes sent fall k-fold, and a resume on
another node continues from the last uploaded checkpoint (up to k - 1 checkpoints of training are done again); the
metrics of the checkpoints in between reach MLflow with the next upload, so the history never runs ahead of what a
resume restores. With a shared filesystem none of this runs."""

from __future__ import annotations

import json
import os
import shutil
import tarfile
import tempfile
import time
from pathlib import Path

from rma3c_ray.checkpoints import KEY_ENV, KEY_FILE_ENV, MANIFEST, sha256_file, signing_key, verify
from rma3c_ray.errors import CheckpointError, UserError
from rma3c_ray.runs.rundir import CHI_STAR_DIR, RunDir

STATE_DIR = "state"
STATE_TAG = "rma3c.state"  # "<sha256 of the tar> <latest checkpoint name or -> <file name under state/>"
_ROOT_FILE = "snapshot.json"  # inside the tar: the directory it was taken from


def upload_run_dir(client, run_id: str, run_dir: RunDir) -> tuple[str, int]:
    """Snapshot ``run_dir`` into its MLflow run (see the module doc); returns the checkpoint name it holds and
    the bytes sent."""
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
        size = tar.stat().st_size
        client.log_artifact(run_id, str(tar), STATE_DIR)
        held = latest.name if latest is not None else "-"
        client.set_tag(run_id, STATE_TAG, f"{sha256_file(tar)} {held} {tar.name}")  # after the upload: a complete file
    for old in client.list_artifacts(run_id, STATE_DIR):  # the previous one, and any a killed writer left
        if Path(old.path).name != tar.name:
            _delete(client, run_id, old.path)
    return held, size


def _delete(client, run_id: str, path: str) -> None:
    """Best effort (not every artifact store deletes): a leftover old snapshot costs space, not correctness."""
    # deferred: MLflow is slow to import
    from mlflow.store.artifact.artifact_repository_registry import get_artifact_repository

    try:
        get_artifact_repository(client.get_run(run_id).info.artifact_uri).delete_artifacts(path)
    except Exception:  # noqa: BLE001
        pass


def has_snapshot(run) -> bool:
    return STATE_TAG in run.data.tags


TRUST_HINT = (f"set {KEY_ENV} (or {KEY_FILE_ENV}) to the key the run was trained with, or pass --trust-store if "
              f"everyone who can write to the MLflow store is trusted")


def check_snapshot_trust(trusted: bool, what: str) -> None:
    """Refuse, in one line, to restore run directories from a store without a signing key or ``--trust-store``
    (restoring unpickles the checkpoint: see the module doc)."""
    if not trusted and signing_key() is None:
        raise UserError(f"{what} restores run directories from the MLflow store, whose checkpoints run code when "
                        f"unpickled: {TRUST_HINT}")


def _parse_tag(tag: str, run_id: str) -> tuple[str, str]:
    parts = tag.split()
    if (len(parts) != 3 or len(parts[0]) != 64 or any(c not in "0123456789abcdef" for c in parts[0])
            or not (parts[2].startswith("run_dir_") and parts[2].endswith(".tar")) or "/" in parts[2]):
        raise CheckpointError(f"MLflow run {run_id}: its {STATE_TAG} tag is malformed ({tag[:80]!r}): refused")
    return parts[0], parts[2]


def download_run_dir(client, run, run_dir: RunDir, trusted: bool = False) -> bool:
    """Rebuild ``run_dir`` from the snapshot of MLflow run ``run``; False when it has none. The snapshot is
    fetched, checked and unpacked beside the run directory, and its checkpoints verified (signed, when a key is
    set), before the old directory is replaced; ``trusted`` (``--trust-store``) lets unsigned ones through.
    Paths inside run.json that pointed into the snapshot's old directory are moved to the new one."""
    tag = run.data.tags.get(STATE_TAG)
    if not tag:
        return False
    rid = run.info.run_id
    check_snapshot_trust(trusted, f"the snapshot of MLflow run {rid}")
    sha, name = _parse_tag(tag, rid)
    tmp = run_dir.root.with_name(run_dir.root.name + ".fetch")
    shutil.rmtree(tmp, ignore_errors=True)
    try:
        with tempfile.TemporaryDirectory() as d:
            try:
                path = Path(client.download_artifacts(rid, f"{STATE_DIR}/{name}", d))
            except Exception as e:  # noqa: BLE001 - artifact store unreachable or the file gone
                raise CheckpointError(f"cannot fetch the run directory of MLflow run {rid}: "
                                      f"{str(e).strip().splitlines()[0][:200]}") from None
            if sha256_file(path) != sha:
                raise CheckpointError(f"the run directory snapshot of MLflow run {rid} does not match the sha256 "
                                      f"its {STATE_TAG} tag records: refused")
            tmp.mkdir(parents=True)
            try:
                with tarfile.open(path) as tf:
                    tf.extractall(tmp, filter="data")  # no absolute paths, links out, or devices
                old = json.loads((tmp / _ROOT_FILE).read_text())["root"]
                meta = json.loads((tmp / "run.json").read_text())
                if not isinstance(old, str) or not isinstance(meta, dict):
                    raise ValueError("not a snapshot")
            except (tarfile.TarError, OSError, ValueError, KeyError, TypeError) as e:
                raise CheckpointError(f"the run directory snapshot of MLflow run {rid} is not a usable snapshot "
                                      f"({type(e).__name__}: {str(e).strip()[:120]}): refused") from None
        (tmp / _ROOT_FILE).unlink()
        fetched = RunDir(tmp)
        bind = {"run": rid}
        for ck in sorted(fetched.ckpts.iterdir()) if fetched.ckpts.is_dir() else ():
            if ck.is_dir() and (ck / MANIFEST).exists():
                verify(ck, {**bind, "iteration": int(ck.name.split("_")[1].split(".")[0])} if signing_key()
                       else None)
        if (tmp / CHI_STAR_DIR).is_dir():
            verify(tmp / CHI_STAR_DIR)
        if meta.get("mlflow_run_id") != rid:
            raise CheckpointError(f"the run directory snapshot of MLflow run {rid} holds run "
                                  f"{meta.get('mlflow_run_id')}: refused")
        aside = run_dir.root.with_name(run_dir.root.name + ".replaced")
        shutil.rmtree(aside, ignore_errors=True)
        if run_dir.root.exists():
            os.replace(run_dir.root, aside)
        os.replace(tmp, run_dir.root)
        shutil.rmtree(aside, ignore_errors=True)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    if old != str(run_dir.root):
        meta = run_dir.read_meta()
        for k in ("perturb",):
            mode, sep, src = str(meta.get(k, "")).partition(":")
            if sep and src.startswith(old + "/"):
                meta[k] = f"{mode}:{run_dir.root}{src[len(old):]}"
        run_dir.write_meta(meta)
    return True
