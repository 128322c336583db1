"""The command line: real subprocesses, one-line errors with exit code 2, no tracebacks."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest


def run(*args, **kw):
    return subprocess.run([sys.executable, "-m", "rma3c_ray.cli", *args], capture_output=True, text=True,
                          timeout=120, **kw)


@pytest.mark.unit
def test_toy_json_has_appendix_values():
    out = run("toy", "--json")
    assert out.returncode == 0, out.stderr
    rep = json.loads(out.stdout)
    g = 0.99
    pol = rep["policies"]
    assert pol["no-adversary optimum"]["V_no_adversary"] == pytest.approx([100, 100], rel=1e-12)
    assert pol["no-adversary optimum"]["Vbar"] == pytest.approx([0, 0], abs=1e-9)
    assert pol["uniform stochastic"]["Vbar"] == pytest.approx([50, 50], rel=1e-12)
    assert pol["always differ"]["Vbar"] == pytest.approx([0, 100], abs=1e-9)
    assert pol["always agree"]["Vbar"] == pytest.approx([1 / (1 - g * g), g / (1 - g * g)], rel=1e-12)
    assert rep["robust_agent_policy"]["p0=s2"]["value"] == pytest.approx(100, rel=1e-12)


@pytest.mark.unit
def test_toy_plain_text():
    out = run("toy")
    assert out.returncode == 0 and "Robust agent policy" in out.stdout and "Thm 4.7" in out.stdout


@pytest.mark.unit
def test_envs_listing_and_rollout():
    out = run("envs")
    assert out.returncode == 0
    for t in ("cn ", "cn4", "cn6", "et ", "ka ", "pd "):
        assert t in out.stdout
    out = run("envs", "cn", "ka", "--rollout", "5", "--json")
    rows = json.loads(out.stdout)
    assert [r["task"] for r in rows] == ["cn", "ka"]
    assert rows[0]["agents"]["agent_0"]["obs"] == [18]
    assert rows[0]["random_return"]["episodes"] == 5 and rows[0]["random_return"]["mean"] < 0


@pytest.mark.unit
@pytest.mark.parametrize("args, needle", [
    (["envs", "nope"], "unknown task"),
    (["envs", "--rollout", "-3"], "positive integer"),
    (["envs", "--reward-mode", "x"], "invalid choice"),
    (["toy", "--gamma", "1.5"], "gamma"),
    (["toy", "--gamma", "abc"], "invalid float"),
    (["solve", "/nonexistent/game.json"], "cannot read"),
    (["frobnicate"], "invalid choice"),
    ([], "required"),
])
def test_bad_input_one_line_exit_2(args, needle):
    out = run(*args)
    assert out.returncode == 2
    assert "Traceback" not in out.stderr
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0], out.stderr


@pytest.mark.unit
@pytest.mark.parametrize("content, needle", [
    ("{", "not valid JSON"),
    ('{"P": [[1]], "R": [1], "adm": "all", "gamma": 0.9}', "P"),
    # probabilities that do not sum to one
    ('{"P": [[[0.5, 0.4]], [[0.0, 1.0]]], "R": [[1.0], [0.0]], "adm": "all", "gamma": 0.9}', "sum"),
    # ragged arrays
    ('{"P": [[[1.0, 0.0]], [[0.0]]], "R": [[1.0], [0.0]], "adm": "all", "gamma": 0.9}', "P"),
])
def test_solve_bad_game_files(tmp_path, content, needle):
    f = tmp_path / "game.json"
    f.write_text(content)
    out = run("solve", str(f))
    assert out.returncode == 2 and "Traceback" not in out.stderr
    assert len(out.stderr.strip().splitlines()) == 1 and needle in out.stderr, out.stderr


@pytest.mark.unit
def test_solve_round_trip(tmp_path):
    from rma3c_ray.theory import two_state_game

    f = tmp_path / "game.json"
    data = two_state_game().to_dict()
    data["p0"] = [0.0, 1.0]
    f.write_text(json.dumps(data))
    out = run("solve", str(f))
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout)["value"] == pytest.approx(100, rel=1e-12)


@pytest.mark.integration
def test_a_user_error_raised_in_a_ray_task_is_reported_in_one_line(monkeypatch, capsys):
    """Ray re-raises a task's exception as a RayTaskError that is also an instance of the original class, with
    the remote traceback as its text: the CLI reports the original's one line."""
    import argparse

    from ray.exceptions import RayTaskError

    from rma3c_ray import cli
    from rma3c_ray.errors import UserError

    err = RayTaskError("_eval_run", "Traceback (most recent call last):\n  File \"x.py\", line 1\nUserError: bad",
                       UserError("bad source")).as_instanceof_cause()
    assert isinstance(err, UserError) and "\n" in str(err)

    def fail(_):
        raise err

    class Parser:
        def parse_args(self, argv):
            return argparse.Namespace(func=fail)

    monkeypatch.setattr(cli, "build_parser", Parser)
    assert cli.main([]) == 2
    assert capsys.readouterr().err == "rma3c-ray: error: bad source\n"


@pytest.mark.integration
def test_sigterm_stops_any_command_like_ctrl_c():
    """Every command, not just those that start Ray jobs: SIGTERM gives one line and exit 130 (evaluate
    printed a C++ stack and exited 1)."""
    import signal
    import time

    p = subprocess.Popen([sys.executable, "-m", "rma3c_ray.cli", "envs", "cn", "--rollout", "1000000"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)

    def catches_sigterm() -> bool:  # the kernel's view: a handler for SIGTERM is installed
        status = open(f"/proc/{p.pid}/status").read()
        mask = int(next(line for line in status.splitlines() if line.startswith("SigCgt:")).split()[1], 16)
        return bool(mask >> (signal.SIGTERM - 1) & 1)

    deadline = time.time() + 60
    while p.poll() is None and not catches_sigterm() and time.time() < deadline:
        time.sleep(0.1)
    time.sleep(0.5)  # into the rollout
    assert p.poll() is None
    p.send_signal(signal.SIGTERM)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 130 and err == "rma3c-ray: interrupted\n", err


@pytest.mark.unit
def test_version_is_the_packages():
    from importlib.metadata import version

    r = run("--version")
    assert r.returncode == 0 and r.stdout.strip() == f"rma3c-ray {version('rma3c-ray')}"


@pytest.mark.unit
def test_an_interrupt_inside_database_code_waits_until_the_code_is_done(tmp_path):
    """SIGTERM mid-write used to raise inside SQLAlchemy's session code, which could leave the connection holding
    sqlite's write lock, so the run's own end_run(KILLED) failed on "database is locked" with a traceback.
    The handler now lets the database code finish: the signal, raised here inside a real SQLAlchemy execute
    on a real sqlite file, arrives after the commit, and another connection can write at once."""
    import signal
    import time

    import sqlalchemy as sa

    from rma3c_ray.errors import raise_interrupt

    engine = sa.create_engine(f"sqlite:///{tmp_path / 'db.sqlite'}", connect_args={"timeout": 0.1})
    with engine.begin() as c:
        c.execute(sa.text("create table t (x integer)"))
    events = []

    def signal_mid_write(conn, cursor, statement, *rest):
        if statement.lower().startswith("insert"):
            signal.raise_signal(signal.SIGTERM)
            for _ in range(10000):  # bytecode boundaries, where Python runs the handler
                pass
            events.append("insert ran on")

    old = signal.signal(signal.SIGTERM, raise_interrupt)
    sa.event.listen(engine, "before_cursor_execute", signal_mid_write)
    try:
        with pytest.raises(KeyboardInterrupt):
            with engine.begin() as c:
                c.execute(sa.text("insert into t values (1)"))
            events.append("committed")
            deadline = time.time() + 5
            while time.time() < deadline:  # plain code: the deferred signal arrives here
                time.sleep(0.005)
    finally:
        signal.signal(signal.SIGTERM, old)
        sa.event.remove(engine, "before_cursor_execute", signal_mid_write)
    assert events == ["insert ran on", "committed"]
    other = sa.create_engine(f"sqlite:///{tmp_path / 'db.sqlite'}", connect_args={"timeout": 0.1})
    with other.begin() as c:  # no lock left behind
        c.execute(sa.text("insert into t values (2)"))
        assert c.execute(sa.text("select count(*) from t")).scalar() == 2
