"""Commands never join a stranger's Ray (issue "Cluster hygiene", item 1): without --address each one starts a
local cluster of its own in a private temp dir, beside a cluster that `ray start` or ray.cluster_utils registered
on the machine (/tmp/ray/ray_current_cluster), or a stale registration of a dead one; and commands started
together on a new sqlite store do not break each other's table creation."""

from __future__ import annotations

import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest
import yaml

pytestmark = pytest.mark.integration

CLI = [sys.executable, "-m", "rma3c_ray.cli"]
TINY = ["--set", "warmup_steps=256", "--set", "steps_per_iteration=100", "--set", "train_batch_size_per_learner=64",
        "--set", "hidden=[16,16]"]


@pytest.fixture
def registration():
    """The machine's Ray registration file, restored after the test (whatever it held before)."""
    from ray._common.utils import get_ray_address_file

    f = Path(get_ray_address_file(None))
    before = f.read_text() if f.is_file() else None
    yield f
    if before is None:
        f.unlink(missing_ok=True)
    else:
        f.write_text(before)


def _train(tmp_path, name: str) -> subprocess.CompletedProcess:
    return subprocess.run(CLI + ["train", "--algo", "maddpg", "--env", "cn", "--episodes", "40", "--num-cpus", "1",
                                 "--name", name, "--tracking-uri", f"sqlite:///{tmp_path / 'mlflow.db'}", *TINY],
                          cwd=tmp_path, capture_output=True, text=True, timeout=300)


def test_commands_start_their_own_ray_beside_a_registered_cluster(tmp_path, registration):
    import ray
    from ray.cluster_utils import Cluster

    if ray.is_initialized():  # a module's cluster: one at a time on 2 cores
        ray.shutdown()
    temp_dirs = set(Path("/tmp").glob("rma3c-local-*"))
    other = tempfile.mkdtemp(prefix="other-ray-")  # private, and short: Ray's socket paths must fit 107 bytes
    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 1, "include_dashboard": False,
                                                            "temp_dir": other})
    try:
        assert registration.read_text() == cluster.address  # a plain ray.init() on this machine would join it
        r = _train(tmp_path, "beside")
        assert r.returncode == 0, r.stderr[-2000:]
        (tmp_path / "s.yaml").write_text(yaml.safe_dump({
            "name": "hy", "algorithms": ["maddpg"], "tasks": ["cn"], "seeds": [0], "train_modes": ["none"],
            "episodes": 40, "settings": {"warmup_steps": 256, "steps_per_iteration": 100, "hidden": [16, 16],
                                         "train_batch_size_per_learner": 64},
            "eval": {"modes": ["none"], "episodes": 4, "runs": 1}}))
        s = subprocess.run(CLI + ["sweep", str(tmp_path / "s.yaml"), "--out", str(tmp_path / "out"), "--num-cpus", "1",
                                  "--tracking-uri", f"sqlite:///{tmp_path / 'mlflow.db'}"],
                           cwd=tmp_path, capture_output=True, text=True, timeout=600)
        assert s.returncode == 0, s.stderr[-2000:]
        ray.init(address=cluster.address, log_to_driver=False)
        try:  # the other cluster saw one driver: this test's, none of the commands'
            assert len(ray._private.state.jobs()) == 1
        finally:
            ray.shutdown()
    finally:
        cluster.shutdown()
        shutil.rmtree(other, ignore_errors=True)
    registration.write_text("127.0.0.1:9")  # a dead cluster's registration (one that died without its shutdown)
    r = _train(tmp_path, "stale")
    assert r.returncode == 0 and "cannot reach Ray" not in r.stderr, r.stderr[-2000:]
    assert set(Path("/tmp").glob("rma3c-local-*")) <= temp_dirs  # each command removed its cluster's temp dir


def test_an_empty_address_is_local_and_the_private_dir_follows_ray_tmpdir(registration):
    """``--address ""`` (an unset variable in a script) starts a local cluster like no address, not a join of the
    registered (here: dead) one; the cluster's private temp dir lies under $RAY_TMPDIR when it is set (Ray's own
    variable for its root), and is gone when the command exits."""
    import os

    root = tempfile.mkdtemp(prefix="rt-")  # short: Ray's socket paths must fit 107 bytes
    registration.write_text("127.0.0.1:9")
    code = ("import ray; from rma3c_ray.runs.ray_utils import init_ray; init_ray(address='', num_cpus=1); "
            "print(ray._private.worker._global_node.get_session_dir_path())")
    try:
        r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=180,
                           env={**os.environ, "RAY_TMPDIR": root})
        assert r.returncode == 0, r.stderr[-2000:]
        session = Path(r.stdout.strip().splitlines()[-1])
        assert session.parent.parent == Path(root) and session.parent.name.startswith("rma3c-local-")
        assert list(Path(root).iterdir()) == []  # removed at exit
    finally:
        shutil.rmtree(root, ignore_errors=True)


def test_plain_postgresql_urls_work_with_the_installed_drivers(pg_database):
    """``postgresql://`` as cluster/README.md and kuberay/mlflow.yaml write it: SQLAlchemy 2.1 reads it as psycopg 3,
    which the project now installs (before: "No module named 'psycopg'"), for MLflow's store and Optuna's storage
    on the machine's real PostgreSQL."""
    import optuna
    from mlflow.tracking import MlflowClient

    plain = pg_database.replace("postgresql+psycopg2://", "postgresql://")
    assert plain.startswith("postgresql://")
    client = MlflowClient(plain)
    run = client.create_run(client.create_experiment("plain-url"))
    client.log_metric(run.info.run_id, "x", 1.5)
    assert MlflowClient(plain).get_run(run.info.run_id).data.metrics == {"x": 1.5}
    import psycopg

    from conftest import PG

    name = plain.rsplit("/", 1)[1] + "_optuna"  # its own database: MLflow and Optuna both keep alembic_version
    with psycopg.connect(host=PG["host"], port=PG["port"], user=PG["user"], dbname=PG["dbname"],
                         autocommit=True) as con:
        con.execute(f'CREATE DATABASE "{name}"')
    try:
        url = plain.rsplit("/", 1)[0] + "/" + name
        study = optuna.create_study(storage=url, study_name="plain-url")
        study.optimize(lambda t: t.suggest_float("a", 0, 1), n_trials=2)
        assert len(optuna.load_study(study_name="plain-url", storage=url).trials) == 2
    finally:
        with psycopg.connect(host=PG["host"], port=PG["port"], user=PG["user"], dbname=PG["dbname"],
                             autocommit=True) as con:
            con.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')


OPEN_AT = """
import sys, time
from rma3c_ray.runs.tracking import open_experiment
start = float(sys.argv[2])
while time.time() < start:  # every process opens the store in the same few milliseconds
    time.sleep(0.002)
client, exp = open_experiment(sys.argv[1], "rma3c-ray")
print(exp)
"""


def test_commands_opening_a_new_sqlite_store_together_all_succeed(tmp_path):
    """Four processes (as four `train` started together) open a fresh sqlite store at once, the way every
    command does (runs.tracking.open_experiment): all succeed, with one experiment. Without the lock around the
    store's first opening, 3 of 4 failed in each of 3 rounds (MLflow's table creation and migration racing:
    `duplicate column name: step`)."""
    import time

    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    start = time.time() + 6  # past the imports of all four
    procs = [subprocess.Popen([sys.executable, "-c", OPEN_AT, uri, str(start)], stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for _ in range(4)]
    outs = [p.communicate(timeout=120) for p in procs]
    assert [p.returncode for p in procs] == [0] * 4, [e[-300:] for _, e in outs]
    assert len({o.strip() for o, _ in outs}) == 1  # one experiment id for all
