"""Issue #16: a checkpoint cannot smuggle code. It is restored only if its directory holds exactly the files its
manifest lists (optionally HMAC-signed), and ``latest`` may only name one of the run's own checkpoints. Plain
files here (the checks run before anything is unpickled); the resume of a real run is covered in
test_algorithms / test_train_cli."""

from __future__ import annotations

import json
import os
import pickle

import pytest

from rma3c_ray.checkpoints import KEY_ENV, KEY_FILE_ENV, MANIFEST, verify, write_manifest
from rma3c_ray.errors import CheckpointError
from rma3c_ray.runs.rundir import RunDir


@pytest.fixture
def ckpt(tmp_path, monkeypatch):
    monkeypatch.delenv(KEY_ENV, raising=False)
    monkeypatch.delenv(KEY_FILE_ENV, raising=False)
    d = tmp_path / "run" / "checkpoints" / "ckpt_000001"
    (d / "learner_group").mkdir(parents=True)
    (d / "learner_group" / "state.pkl").write_bytes(pickle.dumps({"weights": [1, 2, 3]}))
    (d / "policy.pt").write_bytes(b"weights")
    write_manifest(d)
    verify(d)  # a complete checkpoint passes
    return d


def _refused(d, needle):
    with pytest.raises(CheckpointError) as e:
        verify(d)
    assert needle in str(e.value) and "\n" not in str(e.value), str(e.value)


@pytest.mark.unit
def test_an_unlisted_file_is_refused(ckpt):
    (ckpt / "learner_group" / "extra.pkl").write_bytes(b"cos\nsystem\n(S'echo pwned'\ntR.")
    _refused(ckpt, "holds 'learner_group/extra.pkl', which its MANIFEST.json does not list")


@pytest.mark.unit
def test_a_missing_file_and_an_empty_manifest_are_refused(ckpt):
    (ckpt / "policy.pt").unlink()
    _refused(ckpt, "policy.pt is missing")
    (ckpt / MANIFEST).write_text(json.dumps({"files": {}}))
    _refused(ckpt, "lists no files")


@pytest.mark.unit
def test_a_listed_path_outside_the_checkpoint_is_refused(ckpt, tmp_path):
    (tmp_path / "elsewhere.pkl").write_bytes(b"x")
    files = json.loads((ckpt / MANIFEST).read_text())["files"]
    files["../../../elsewhere.pkl"] = "0" * 64
    (ckpt / MANIFEST).write_text(json.dumps({"files": files}))
    _refused(ckpt, "lists '../../../elsewhere.pkl', which is not a file inside it")


@pytest.mark.unit
def test_a_modified_pickle_with_a_recomputed_plain_manifest_is_refused_when_signing_is_on(ckpt, tmp_path, monkeypatch):
    key = tmp_path / "key"  # outside the run directory
    key.write_text("s3cret-key-material")
    monkeypatch.setenv(KEY_FILE_ENV, str(key))
    write_manifest(ckpt)
    verify(ckpt)  # signed at save, verified at load
    (ckpt / "learner_group" / "state.pkl").write_bytes(b"cos\nsystem\n(S'echo pwned'\ntR.")
    monkeypatch.delenv(KEY_FILE_ENV)
    write_manifest(ckpt)  # the attacker recomputes the hashes, without the key
    verify(ckpt)  # without signing, a rewritten manifest cannot be told from a real one (documented)
    monkeypatch.setenv(KEY_FILE_ENV, str(key))
    _refused(ckpt, "is not signed with the key")
    manifest = json.loads((ckpt / MANIFEST).read_text())
    manifest["hmac_sha256"] = "f" * 64  # a forged signature
    (ckpt / MANIFEST).write_text(json.dumps(manifest))
    _refused(ckpt, "is wrongly signed")
    monkeypatch.delenv(KEY_FILE_ENV)
    monkeypatch.setenv(KEY_ENV, "another key")
    write_manifest(ckpt)
    verify(ckpt)  # the key may also come from the environment directly


@pytest.mark.unit
def test_a_key_file_inside_the_run_directory_is_refused(ckpt, monkeypatch):
    inside = ckpt.parent.parent / "key"
    inside.write_text("k")
    monkeypatch.setenv(KEY_FILE_ENV, str(inside))
    _refused(ckpt, "lies inside the run directory")


@pytest.mark.unit
@pytest.mark.parametrize("pointer", ["../../../etc", "/tmp", "ckpt_000001/../../x", "policy.pt", "ckpt_1"])
def test_latest_may_only_name_a_checkpoint_of_the_run(ckpt, pointer):
    run = RunDir(ckpt.parent.parent)
    (run.root / "latest").write_text("ckpt_000001")
    assert run.latest() == ckpt
    (run.root / "latest").write_text(pointer)
    with pytest.raises(CheckpointError, match="which is not a checkpoint directory of this run"):
        run.latest()


@pytest.mark.unit
def test_latest_naming_a_link_out_of_the_run_is_refused(ckpt, tmp_path):
    run = RunDir(ckpt.parent.parent)
    outside = tmp_path / "outside"
    outside.mkdir()
    os.symlink(outside, run.ckpts / "ckpt_000002")
    (run.root / "latest").write_text("ckpt_000002")
    with pytest.raises(CheckpointError, match="not a checkpoint directory"):
        run.latest()


@pytest.mark.unit
def test_a_manifest_names_its_run_and_iteration(ckpt, monkeypatch):
    """Issue #34 item 2: a bound manifest is accepted only for its own run and iteration; without a key a
    manifest from before binding passes (anyone could rewrite it), with a key it must be bound."""
    bind = {"run": "a", "iteration": 1}
    write_manifest(ckpt, bind)
    verify(ckpt, bind)
    for wrong in ({"run": "b", "iteration": 1}, {"run": "a", "iteration": 2}):
        with pytest.raises(CheckpointError, match="belongs to run a at iteration 1"):
            verify(ckpt, wrong)
    write_manifest(ckpt)  # unbound
    verify(ckpt, bind)
    monkeypatch.setenv(KEY_ENV, "key")
    write_manifest(ckpt)
    with pytest.raises(CheckpointError, match="belongs to no run"):
        verify(ckpt, bind)
    write_manifest(ckpt, bind)
    verify(ckpt, bind)


@pytest.mark.unit
def test_checkpoints_and_latest_must_be_real(ckpt, tmp_path):
    """Issue #34 item 2: run A's checkpoints/ as a link to run B's was read, written and rotated; ``latest`` as a
    link was followed, as a FIFO it hung ``evaluate --run-dir``."""
    import signal

    run = RunDir(ckpt.parent.parent)
    (run.root / "latest").write_text("ckpt_000001")
    assert run.latest() == ckpt
    b = tmp_path / "b"
    b.mkdir()
    os.rename(run.ckpts, b / "checkpoints")
    os.symlink(b / "checkpoints", run.ckpts)
    with pytest.raises(CheckpointError, match="is not a directory of this run"):
        run.latest()
    with pytest.raises(CheckpointError, match="is not a directory of this run"):
        run.save(object())  # refused before anything is written into B
    os.unlink(run.ckpts)
    os.rename(b / "checkpoints", run.ckpts)
    (tmp_path / "name").write_text("ckpt_000001")
    os.unlink(run.root / "latest")
    os.symlink(tmp_path / "name", run.root / "latest")
    with pytest.raises(CheckpointError, match="is not a regular file"):
        run.latest()
    os.unlink(run.root / "latest")
    os.mkfifo(run.root / "latest")
    old = signal.signal(signal.SIGALRM, lambda *a: (_ for _ in ()).throw(TimeoutError("latest blocked")))
    signal.alarm(10)
    try:
        with pytest.raises(CheckpointError, match="is not a regular file"):
            run.latest()
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


@pytest.mark.unit
def test_a_private_copy_is_what_gets_loaded(ckpt, monkeypatch):
    """Issue #34 item 1: the bytes read after the check are the ones checked, whatever happens to the original."""
    from rma3c_ray import checkpoints

    def swap(original):
        (original / "learner_group" / "state.pkl").write_bytes(b"cos\nsystem\n(S'echo pwned'\ntR.")

    monkeypatch.setattr(checkpoints, "AFTER_VERIFY", swap)
    with checkpoints.verified_copy(ckpt) as p:
        assert p != ckpt and pickle.loads((p / "learner_group" / "state.pkl").read_bytes()) == {"weights": [1, 2, 3]}
        assert (p.parent.stat().st_mode & 0o777) == 0o700
    assert not p.exists()
    monkeypatch.setattr(checkpoints, "AFTER_VERIFY", None)
    with pytest.raises(CheckpointError, match=f"checkpoint {ckpt} is corrupted"):  # errors name the original
        with checkpoints.verified_copy(ckpt):
            pass


@pytest.mark.parametrize("store", [pytest.param("sqlite", marks=pytest.mark.unit),
                                   pytest.param("mlflow server", marks=pytest.mark.integration)])
def test_a_snapshot_from_the_store_is_untrusted_input(tmp_path, monkeypatch, request, store):
    """Issue #34 item 4, on a real MLflow store (sqlite, and a real ``mlflow server`` on PostgreSQL that proxies
    its artifacts): restoring a run directory unpickles its checkpoint,
    and the sha256 that guards the tar sits in the same store, so whoever writes the store could run code. A
    snapshot is restored only signed (the key set) or with --trust-store; the directory here is replaced only by
    one that passed; a tar with a '../' member and malformed tags are one line, nothing left behind."""
    import io
    import tarfile

    from mlflow.tracking import MlflowClient

    from rma3c_ray.errors import UserError
    from rma3c_ray.runs.transport import STATE_DIR, STATE_TAG, download_run_dir, upload_run_dir

    if store == "sqlite":
        client = MlflowClient(f"sqlite:///{tmp_path / 'm.db'}")
        exp = client.create_experiment("e", artifact_location=(tmp_path / "artifacts").as_uri())
    else:  # what a cluster without a shared filesystem uses: a real server on PostgreSQL, proxying artifacts
        client = MlflowClient(request.getfixturevalue("mlflow_server")["uri"])
        exp = client.create_experiment("e")
    rid = client.create_run(exp).info.run_id
    src = RunDir(tmp_path / "src")
    src.root.mkdir()
    src.write_meta({"mlflow_run_id": rid, "perturb": "none"})
    ck = src.ckpts / "ckpt_000003"
    (ck / "learner_group").mkdir(parents=True)
    (ck / "learner_group" / "state.pkl").write_bytes(pickle.dumps({"weights": [1]}))
    write_manifest(ck, src.binding(ck))
    (src.root / "latest").write_text(ck.name)
    upload_run_dir(client, rid, src)
    here = RunDir(tmp_path / "here")

    def mine():
        here.root.mkdir(exist_ok=True)
        (here.root / "mine").write_text("kept")

    def refused(exc, needle):
        mine()
        with pytest.raises(exc, match=needle) as e:
            download_run_dir(client, client.get_run(rid), here)
        assert "\n" not in str(e.value) and (here.root / "mine").read_text() == "kept"
        assert [p.name for p in tmp_path.iterdir() if p.name.startswith("here")] == ["here"]

    refused(UserError, "--trust-store")
    assert download_run_dir(client, client.get_run(rid), here, trusted=True)
    assert here.latest().name == "ckpt_000003" and not (here.root / "mine").exists()
    monkeypatch.setenv(KEY_ENV, "the trainer's key")
    refused(CheckpointError, "is not signed with the key")  # unsigned: with a key, not even with the flag
    write_manifest(ck, src.binding(ck))  # what a trainer holding the key writes
    upload_run_dir(client, rid, src)
    assert download_run_dir(client, client.get_run(rid), here) and here.latest().name == "ckpt_000003"

    evil = tmp_path / "run_dir_1.tar"
    with tarfile.open(evil, "w") as tf:
        for name, data in (("snapshot.json", b'{"root": "/x"}'), ("../escaped", b"x")):
            info = tarfile.TarInfo(name)
            info.size = len(data)
            tf.addfile(info, io.BytesIO(data))
    client.log_artifact(rid, str(evil), STATE_DIR)
    from rma3c_ray.checkpoints import sha256_file

    client.set_tag(rid, STATE_TAG, f"{sha256_file(evil)} ckpt_000003 {evil.name}")  # the store's writer: both
    refused(CheckpointError, "is not a usable snapshot")
    assert not (tmp_path / "escaped").exists()
    for tag in ("garbage", f"{'0' * 64} ckpt_000003 ../../x.tar", f"{'0' * 63}g - run_dir_1.tar"):
        client.set_tag(rid, STATE_TAG, tag)
        refused(CheckpointError, "tag is malformed")
