"""Store passwords are never persisted or printed (issue #16).

A password planted in the MLflow and Optuna URLs (real PostgreSQL databases on the machine's server, given the
way cluster/README.md says: in $MLFLOW_TRACKING_URI and $OPTUNA_STORAGE) goes through a sweep, its resume and
report, a study, an error message and both UIs. It must appear in none of: the MLflow store (a pg_dump of its
database), the Optuna storage, stdout/stderr, any file the commands wrote, the UI servers' command lines.
"""

from __future__ import annotations

import os
import secrets
import socket
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from conftest import TINY
from rma3c_ray.errors import redact
from rma3c_ray.runs.tracking import reveal

CLI = [sys.executable, "-m", "rma3c_ray.cli"]
PG = {"host": "127.0.0.1", "port": 5432, "user": "postgres", "dbname": "test"}
# a password SQLAlchemy takes as it is written in the URL: a space, '@' %-escaped (PW is what the server gets)
PW = f"planted {secrets.token_hex(6)}@pw"
PW_IN_URL = PW.replace("@", "%40")


@pytest.mark.unit
def test_redact_and_reveal_hand_values(monkeypatch):
    assert redact("postgresql+psycopg2://u:s3cr3t@h:5432/db") == "postgresql+psycopg2://u:***@h:5432/db"
    assert redact("a http://x:y@h/p and mysql://r:z@h/d.") == "a http://x:***@h/p and mysql://r:***@h/d."
    assert redact("postgresql://u:a/b@h/db") == "postgresql://u:***@h/db"  # SQLAlchemy takes '/' in a password
    assert redact("mysql://h/db?user=u&Password=zz&x=1") == "mysql://h/db?user=u&Password=***&x=1"
    for same in ("sqlite:////tmp/m.db", "postgresql://u@h/db", "http://h:5000", "git@github.com:o/r", "x:y@z",
                 "http://h:5000/p@x", "see http://localhost:5000/p then mail x@y.com"):
        assert redact(same) == same
    # a URL given whole is parsed: any characters (issue #34 item 6), as SQLAlchemy and urllib read them
    assert redact("postgresql://postgres:s3cret PW@127.0.0.1:5432/test") == "postgresql://postgres:***@127.0.0.1:5432/test"
    assert redact("http://u:p@ss word@h:5000/x") == "http://u:***@h:5000/x"  # urllib: the authority's last '@'
    assert redact("postgresql://u:p%40ss%25@h/db") == "postgresql://u:***@h/db"
    assert redact("mysql://h/db?user=u&password=a b&c;pwd=%20x&y=1") == "mysql://h/db?user=u&password=***&c;pwd=***&y=1"
    # inside a longer text, up to the '@' a host follows
    assert redact("cannot reach 'postgresql://u:s3 cret@h:5432/db': refused") == \
        "cannot reach 'postgresql://u:***@h:5432/db': refused"
    # a password this process was handed is masked wherever a library quotes it, in each spelling
    from rma3c_ray.errors import remember_secrets

    remember_secrets("postgresql://u:odd pass%2Fw@h/db")
    assert redact('password "odd pass/w" (odd%20pass%2Fw) rejected') == 'password "***" (***) rejected'
    import logging

    from rma3c_ray.errors import redact_log_records

    redact_log_records()
    record = logging.getLogRecordFactory()("x", logging.ERROR, __file__, 1, "cannot reach %s", ("http://a:b@h",), None)
    assert record.getMessage() == "cannot reach http://a:***@h"
    shown = "postgresql://u:***@h/db"
    monkeypatch.setenv("MLFLOW_TRACKING_URI", "postgresql://u:pw@h/db")
    assert reveal(shown) == "postgresql://u:pw@h/db" and reveal("sqlite:////x.db") == "sqlite:////x.db"
    monkeypatch.setenv("OPTUNA_STORAGE", "mysql://h/db?user=u&password=pw")
    assert reveal("mysql://h/db?user=u&password=***", "OPTUNA_STORAGE") == "mysql://h/db?user=u&password=pw"
    monkeypatch.setenv("MLFLOW_TRACKING_URI", "postgresql://u:pw@other/db")  # another store: not its password
    with pytest.raises(Exception, match=r"set MLFLOW_TRACKING_URI to that URL") as e:
        reveal(shown)
    assert "pw" not in str(e.value)


def _pg_up() -> bool:
    try:
        socket.create_connection((PG["host"], PG["port"]), timeout=2).close()
        return True
    except OSError:
        return False


@pytest.fixture(scope="module")
def databases():
    """Two fresh databases on the machine's PostgreSQL (trust auth: any password is accepted, so the planted
    one travels through every connection as a real one would), dropped afterwards."""
    if not _pg_up():
        pytest.skip("no PostgreSQL server on 127.0.0.1:5432 (every machine of this project starts one)")
    import psycopg2

    names = [f"rma3c_secret_{k}_{secrets.token_hex(3)}" for k in ("mlflow", "optuna")]
    con = psycopg2.connect(**PG)
    con.autocommit = True
    with con.cursor() as cur:
        for n in names:
            cur.execute(f'CREATE DATABASE "{n}"')
    try:
        yield {k: f"postgresql+psycopg2://postgres:{PW_IN_URL}@127.0.0.1:5432/{n}" for k, n in zip(("mlflow", "optuna"),
                                                                                            names)} | {"names": names}
    finally:
        with con.cursor() as cur:
            for n in names:
                cur.execute(f'DROP DATABASE IF EXISTS "{n}" WITH (FORCE)')
        con.close()


def _dump(dbname: str) -> str:
    r = subprocess.run(["pg_dump", "-h", PG["host"], "-U", PG["user"], "--data-only", dbname], capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-500:]
    return r.stdout


def _group_cmdlines(pgid: int) -> list[str]:
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            if int(stat.read_text().rsplit(")", 1)[1].split()[2]) == pgid:
                out.append((stat.parent / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace"))
        except (OSError, ValueError, IndexError):
            continue
    return out


@pytest.mark.integration
@pytest.mark.slow
def test_a_planted_password_appears_nowhere(databases, tmp_path):
    mlf, opt = databases["mlflow"], databases["optuna"]
    env = {**os.environ, "MLFLOW_TRACKING_URI": mlf, "OPTUNA_STORAGE": opt}
    sweep = tmp_path / "sw.yaml"
    sweep.write_text(yaml.safe_dump({"name": "sec", "algorithms": ["maddpg"], "tasks": ["cn"], "seeds": 1,
                                     "train_modes": ["none"], "episodes": 20,
                                     "settings": {k: v for k, v in TINY.items() if k != "gda_steps"},
                                     "eval": {"modes": ["none"], "episodes": 4, "runs": 1}}))

    def run(args, **kw):
        r = subprocess.run(CLI + args, cwd=tmp_path, capture_output=True, text=True, timeout=600,
                           env=kw.get("env", env))
        texts.append(r.stdout + r.stderr)
        return r

    texts: list[str] = []
    r = run(["sweep", str(sweep), "--num-cpus", "1"])
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    assert "postgres:***@127.0.0.1" in r.stdout  # the plan and the summary name the store, redacted
    # sweep.json does not hold the password: a resume takes it from the environment, and says so without it
    bare = {k: v for k, v in env.items() if k != "MLFLOW_TRACKING_URI"}
    r = run(["sweep", str(sweep), "--resume"], env=bare)
    assert r.returncode == 2 and "set MLFLOW_TRACKING_URI" in r.stderr and r.stderr.count("\n") == 1, r.stderr
    from mlflow.tracking import MlflowClient

    client = MlflowClient(mlf)
    exp = client.get_experiment_by_name("sweep-sec").experiment_id

    def trials():
        return {r.info.run_id: (r.info.status, r.info.end_time) for r in client.search_runs([exp])
                if r.data.tags.get("rma3c.role") == "trial"}

    before = trials()
    r = run(["sweep", str(sweep), "--resume", "--quiet"])
    assert r.returncode == 0, r.stderr[-2000:]
    # a finished sweep resumed again runs nothing: the same trial run, still FINISHED, not reopened
    assert len(before) == 1 and trials() == before and next(iter(before.values()))[0] == "FINISHED"
    r = run(["report", "sweeps_out/sec"])
    assert r.returncode == 0, r.stderr[-2000:]
    r = run(["tune", "--algo", "maddpg", "--env", "cn", "--trials", "1", "--episodes", "48", "--num-cpus", "1",
             "--quiet", "--set", "warmup_steps=1100", "--set", "hidden=[16,16]", "--set", "steps_per_iteration=100",
             "--set", "buffer_size=5000"])
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    assert '"storage": "postgresql+psycopg2://postgres:***@' in r.stdout
    # a URL given on the command line (the user's choice) still never comes back in an error
    r = run(["evaluate", "--run-id", "0" * 32, "--tracking-uri", mlf])
    assert r.returncode == 2 and "postgres:***@" in r.stderr, r.stderr

    from rma3c_ray.orchestration.ui import start_ui, stop_ui

    for kind, uri in (("mlflow", mlf), ("optuna", opt)):
        proc, _ = start_ui(uri, kind=kind)  # ready = it answered after reading the store
        try:
            lines = _group_cmdlines(proc.pid)
            assert lines and not [c for c in lines if PW.split()[1] in c], lines
        finally:
            stop_ui(proc)

    secret = PW.split()[1]  # the random part, in any spelling of the password
    leaks = [t for t in texts if secret in t]
    assert not leaks, leaks[0][-1500:]
    written = [p for p in tmp_path.rglob("*") if p.is_file()]
    assert any(p.name == "sweep.json" for p in written) and any(p.name == "run.json" for p in written)
    assert not [p for p in written if secret.encode() in p.read_bytes()]
    for name in databases["names"]:
        dump = _dump(name)
        assert "sec" in dump or "maddpg" in dump  # it holds the runs / the study
        assert secret not in dump, name
