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


def test_an_unlisted_file_is_refused(ckpt):
    (ckpt / "learner_group" / "extra.pkl").write_bytes(b"cos\nsystem\n(S'echo pwned'\ntR.")
    _refused(ckpt, "holds 'learner_group/extra.pkl', which its MANIFEST.json does not list")


def test_a_missing_file_and_an_empty_manifest_are_refused(ckpt):
    (ckpt / "policy.pt").unlink()
    _refused(ckpt, "policy.pt is missing")
    (ckpt / MANIFEST).write_text(json.dumps({"files": {}}))
    _refused(ckpt, "lists no files")


def test_a_listed_path_outside_the_checkpoint_is_refused(ckpt, tmp_path):
    (tmp_path / "elsewhere.pkl").write_bytes(b"x")
    files = json.loads((ckpt / MANIFEST).read_text())["files"]
    files["../../../elsewhere.pkl"] = "0" * 64
    (ckpt / MANIFEST).write_text(json.dumps({"files": files}))
    _refused(ckpt, "lists '../../../elsewhere.pkl', which is not a file inside it")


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


def test_a_key_file_inside_the_run_directory_is_refused(ckpt, monkeypatch):
    inside = ckpt.parent.parent / "key"
    inside.write_text("k")
    monkeypatch.setenv(KEY_FILE_ENV, str(inside))
    _refused(ckpt, "lies inside the run directory")


@pytest.mark.parametrize("pointer", ["../../../etc", "/tmp", "ckpt_000001/../../x", "policy.pt", "ckpt_1"])
def test_latest_may_only_name_a_checkpoint_of_the_run(ckpt, pointer):
    run = RunDir(ckpt.parent.parent)
    (run.root / "latest").write_text("ckpt_000001")
    assert run.latest() == ckpt
    (run.root / "latest").write_text(pointer)
    with pytest.raises(CheckpointError, match="which is not a checkpoint directory of this run"):
        run.latest()


def test_latest_naming_a_link_out_of_the_run_is_refused(ckpt, tmp_path):
    run = RunDir(ckpt.parent.parent)
    outside = tmp_path / "outside"
    outside.mkdir()
    os.symlink(outside, run.ckpts / "ckpt_000002")
    (run.root / "latest").write_text("ckpt_000002")
    with pytest.raises(CheckpointError, match="not a checkpoint directory"):
        run.latest()
