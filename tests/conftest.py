"""Shared fixtures. One local Ray cluster at a time (2 cores): module-scoped, shut down after the module."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

os.environ.setdefault("RAY_DEDUP_LOGS", "0")
os.environ.setdefault("PYTHONWARNINGS", "ignore::DeprecationWarning")

# tiny budgets: every algorithm updates within its first iterations (off-policy family / on-policy)
TINY = {"warmup_steps": 256, "buffer_size": 5000, "train_batch_size_per_learner": 64, "steps_per_iteration": 200,
        "train_every": 50, "gda_steps": 2, "num_envs_per_env_runner": 2, "hidden": (16, 16)}
TINY_ON_POLICY = {"steps_per_iteration": 200, "num_epochs": 2, "hidden": (16,)}


@pytest.fixture(autouse=True)
def _no_store_from_the_environment():
    """The commands default to $MLFLOW_TRACKING_URI / $OPTUNA_STORAGE, and ``mlflow.set_tracking_uri`` (called
    by tests reading a store back) sets the first in this process, which every later subprocess inherits: each
    test starts without them, so a CLI call without --tracking-uri uses its own default as the README states."""
    for k in STORE_VARS:
        os.environ.pop(k, None)
    yield
    for k in STORE_VARS:
        os.environ.pop(k, None)


# ``mlflow.set_registry_uri`` (``register``, ``models:/`` sources) sets the registry's the same way
STORE_VARS = ("MLFLOW_TRACKING_URI", "MLFLOW_REGISTRY_URI", "OPTUNA_STORAGE")
TIERS = ("unit", "integration", "learning")  # pyproject.toml's markers: each test carries exactly one


def pytest_collection_modifyitems(config, items):
    """Refuse a collection in which a test has no tier or two: ``-m unit`` must select what it says."""
    wrong = [f"{it.nodeid} ({', '.join(sorted(t)) or 'none'})" for it in items
             if len(t := [m.name for m in it.iter_markers() if m.name in TIERS]) != 1]
    if wrong:
        raise pytest.UsageError(f"{len(wrong)} test(s) without exactly one tier marker {TIERS}: "
                                + "; ".join(wrong[:10]))


RAY_FIXTURES = {"ray_local", "ray_per_test"}


@pytest.fixture(autouse=True)
def _no_ray_left_behind(request):
    """A test without a Ray fixture that builds an algorithm starts Ray anyway (RLlib's ``ray.put`` calls a
    default ``ray.init``: all CPUs, workers' output to this process's stdout) and nothing would stop it: the
    next test would then run on that cluster, its captured output mixed with the workers' (a failure only
    inside the full suite). Such a cluster is stopped after the test that started it."""
    ray = sys.modules.get("ray")
    before = ray is not None and ray.is_initialized()
    yield
    ray = sys.modules.get("ray")
    if not before and not RAY_FIXTURES & set(request.fixturenames) and ray is not None and ray.is_initialized():
        ray.shutdown()


def train_until(algo, done, timeout: float = 180.0, pause: float = 0.5) -> dict:
    """``algo.train()`` until ``done(result)`` or ``timeout`` seconds: a wait on something that happens in
    another process (a restarted env runner's start-up: a new Python importing torch and RLlib), which takes
    seconds on an idle machine and far more on a loaded one, so a count of iterations would be a guess.
    Returns the last result; the caller asserts on it."""
    deadline = time.time() + timeout
    while True:
        result = algo.train()
        if done(result) or time.time() > deadline:
            return result
        time.sleep(pause)


@pytest.fixture(scope="module")
def ray_local():
    import ray

    if not ray.is_initialized():
        ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, configure_logging=False)
    yield ray
    ray.shutdown()


def tiny_config(algo: str, task: str = "cn", seed: int = 0, perturb: str = "none", **extra):
    from rma3c_ray.algorithms import get_algorithm
    from rma3c_ray.runs.train import build_config

    spec = get_algorithm(algo)
    settings = dict(TINY_ON_POLICY if spec.on_policy else TINY)
    if not spec.has_adversary:
        settings.pop("gda_steps", None)
    settings.update(extra)
    return build_config(algo, task, seed, perturb, settings)


def side_by_side(cmds: list[list[str]], cwd, timeout: float) -> list[tuple[subprocess.CompletedProcess, float]]:
    """Commands that are refused before they start any work, run at once (each is mostly the CLI's start-up, on
    one core); per command its result and the seconds until it was seen to end (an upper bound). ``cwd``: one
    directory for all, or one per command."""
    cwds = list(cwd) if isinstance(cwd, (list, tuple)) else [cwd] * len(cmds)
    t0 = time.time()
    procs = [subprocess.Popen(c, cwd=Path(d), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for c, d in zip(cmds, cwds)]
    done = []
    try:
        for c, p in zip(cmds, procs):
            out, err = p.communicate(timeout=max(1.0, timeout - (time.time() - t0)))
            done.append((subprocess.CompletedProcess(c, p.returncode, out, err), time.time() - t0))
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()
    return done


PG = {"host": "127.0.0.1", "port": 5432, "user": "postgres", "dbname": "test"}  # the machine's PostgreSQL


@pytest.fixture
def pg_database():
    """The URL of a fresh database on the machine's PostgreSQL (trust auth; where a cluster keeps its MLflow
    backend store or Optuna storage), dropped afterwards; skipped where no server answers or psycopg2 is
    missing, so the suite still passes on a machine without one."""
    import secrets
    import socket

    try:
        socket.create_connection((PG["host"], PG["port"]), timeout=2).close()
    except OSError:
        pytest.skip(f"no PostgreSQL server on {PG['host']}:{PG['port']} (every machine of this project starts one)")
    psycopg2 = pytest.importorskip("psycopg2", reason="psycopg2 is missing: no driver for PostgreSQL")
    name = f"rma3c_test_{secrets.token_hex(4)}"
    con = psycopg2.connect(**PG)
    con.autocommit = True
    with con.cursor() as cur:
        cur.execute(f'CREATE DATABASE "{name}"')
    try:
        yield f"postgresql+psycopg2://{PG['user']}@{PG['host']}:{PG['port']}/{name}"
    finally:
        with con.cursor() as cur:
            cur.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')
        con.close()


def has_reference_line(img) -> bool:
    """Whether a plot (an RGB(A) float image) shows the random-policy reference: a row or a column in which at
    least 20% of the pixels are neutral mid-gray (matplotlib's "gray", 0.5, dashed: the dashes cover about 70%
    of an axis, and a figure of two panels draws it at two heights). Plots without it stay below 15%."""
    import numpy as np

    rgb = img[..., :3]
    neutral = (np.ptp(rgb, axis=-1) < 0.03) & (rgb.mean(-1) > 0.35) & (rgb.mean(-1) < 0.65)
    # a 1-pixel line between two pixel rows is anti-aliased into both, each then half-neutral: pairs count
    rows, cols = neutral[:-1] | neutral[1:], neutral[:, :-1] | neutral[:, 1:]
    return bool(rows.mean(1).max() >= 0.2 or cols.mean(0).max() >= 0.2)


@pytest.fixture(scope="session")
def demo(tmp_path_factory):
    """The README's main job as it states it: the installed console script ``rma3c-ray demo`` on its default
    paths (./sweeps_out, MLflow in sqlite:///mlflow.db), in a scratch working directory. Session-scoped: the
    demo's tests read its runs and report, and the learning tests assert thresholds on its trainings."""
    d = tmp_path_factory.mktemp("demo")
    exe = Path(sys.executable).parent / "rma3c-ray"
    assert exe.is_file(), f"the console script is not installed next to {sys.executable}"
    t0 = time.time()
    r = subprocess.run([str(exe), "demo"], cwd=d, capture_output=True, text=True, timeout=1800)
    return {"dir": d, "proc": r, "seconds": time.time() - t0, "uri": f"sqlite:///{d / 'mlflow.db'}",
            "sweep": d / "sweeps_out" / "demo"}


@pytest.fixture
def ray_per_test(tmp_path):
    """One local Ray cluster (2 CPUs) for one test, started in the test's directory as a command would start
    it, and shut down after the test: the commands ``cli_in_process`` runs share it (one cluster at a time)."""
    with own_ray_cluster(tmp_path) as ray:
        yield ray


@contextlib.contextmanager
def own_ray_cluster(cwd):
    """``ray_per_test``'s cluster, for a test that may start it only part way through (after a subprocess
    that ran its own cluster has ended: one cluster at a time)."""
    import ray

    if ray.is_initialized():  # a module's cluster (``ray_local``): this test's own starts in its directory
        ray.shutdown()
    here = os.getcwd()
    os.chdir(cwd)
    try:
        ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, configure_logging=False)
    finally:
        os.chdir(here)
    try:
        yield ray
    finally:
        ray.shutdown()


def cli_in_process(args: list[str], cwd) -> subprocess.CompletedProcess:
    """``rma3c-ray ARGS`` in this process, in directory ``cwd``: the console script's code path (``cli.main``)
    without the interpreter's start-up and, with ``ray_per_test``, without starting a Ray cluster per command.
    Returns what a subprocess would: the exit code, stdout and stderr. Process-level behaviour (signals, exit
    codes of a real process, a traceback reaching the terminal) stays with the subprocess tests."""
    import io

    from rma3c_ray.cli import main

    out, err, here = io.StringIO(), io.StringIO(), os.getcwd()
    os.chdir(cwd)
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                rc = main([str(a) for a in args])
            except SystemExit as e:  # argparse
                rc = e.code if isinstance(e.code, int) else 1
    finally:
        os.chdir(here)
    return subprocess.CompletedProcess(args, rc, out.getvalue(), err.getvalue())


@pytest.fixture(scope="session")
def trained(demo):
    """{(algo, train_mode, seed): {"checkpoint", "train", "clean", "episodes"}}: the demo's trials (sweep.json),
    their done records and their MLflow runs read with MLflow's client."""
    from mlflow.tracking import MlflowClient

    assert demo["proc"].returncode == 0, demo["proc"].stderr[-3000:]
    client = MlflowClient(demo["uri"])
    out = {}
    for t in json.loads((demo["sweep"] / "sweep.json").read_text())["trials"]:
        done = json.loads((demo["sweep"] / "trials" / t["key"] / "done.json").read_text())
        m = client.get_run(done["run_id"]).data.metrics
        out[(t["algo"], t["train_mode"], t["seed"])] = {
            "checkpoint": done["checkpoint"], "train": m["train/return_last1000"], "clean": m["test/none/mean"],
            "episodes": t["episodes"]}
    assert len(out) == 9
    return out


@pytest.fixture
def mlflow_server(tmp_path, pg_database):
    """A real ``mlflow server`` on PostgreSQL that proxies its artifact store (``--artifacts-destination``):
    the one thing every node of a cluster without a shared filesystem reaches."""
    import urllib.request

    from rma3c_ray.orchestration.ui_checks import free_port

    port = free_port()
    log = open(tmp_path / "mlflow_server.log", "w")
    proc = subprocess.Popen([sys.executable, "-m", "mlflow", "server", "--backend-store-uri", pg_database,
                             "--artifacts-destination", str(tmp_path / "artifact_store"), "--host", "127.0.0.1",
                             "--port", str(port), "--workers", "1"], stdout=log, stderr=subprocess.STDOUT,
                            start_new_session=True)
    uri = f"http://127.0.0.1:{port}"
    try:
        deadline = time.time() + 120
        while True:
            try:
                urllib.request.urlopen(uri + "/health", timeout=2)
                break
            except OSError:
                assert proc.poll() is None and time.time() < deadline, (tmp_path / "mlflow_server.log").read_text()
                time.sleep(0.5)
        yield {"uri": uri, "artifacts": tmp_path / "artifact_store"}
    finally:
        os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
        log.close()
