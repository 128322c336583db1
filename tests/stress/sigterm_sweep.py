"""Stress check of the fault table's promise (docs/operations.md) (not a timed test; pytest does not collect it): a
sweep stopped by
SIGTERM (or SIGINT) to its process group ends with exit 130, the one line ``rma3c-ray: interrupted`` and no
MLflow run left RUNNING. Runs the scenario of tests/test_sweep.py's
``test_a_live_sweep_refuses_a_second_driver_and_sigterm_to_its_group_is_one_line`` N times (a 4-trial sweep on
1 CPU, caught mid-training) and prints one line per round and the count.

    .venv/bin/python tests/stress/sigterm_sweep.py [-n 30] [--signal TERM|INT] [--keep DIR]
"""

from __future__ import annotations

import argparse
import os
import signal
import sqlite3
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml

CLI = [sys.executable, "-m", "rma3c_ray.cli"]
TINY = {"warmup_steps": 256, "buffer_size": 5000, "train_batch_size_per_learner": 64, "steps_per_iteration": 100,
        "hidden": [16, 16], "num_envs_per_env_runner": 2}
SWEEP = {"name": "kt", "algorithms": ["rma3c", "maddpg"], "tasks": ["cn"], "seeds": 2, "train_modes": ["chi*"],
         "episodes": {"rma3c": 120, "maddpg": 40}, "d": 0.5, "settings": TINY,
         "algo_settings": {"rma3c": {"gda_steps": 1}}, "eval": {"modes": ["none", "chi*"], "episodes": 8, "runs": 2},
         "checkpoint_every": 1}


def _mid_training(run_dir: Path) -> bool:
    """A checkpoint written, far from the end (as the test's ``_mid_training``)."""
    try:
        return 2 <= int((run_dir / "latest").read_text().split("_")[1]) <= 15
    except (OSError, ValueError, IndexError):
        return False


def one_round(work: Path, sig: int) -> tuple[bool, str]:
    """(ok, what happened) of one sweep started, caught mid-training and signalled as a group."""
    (work / "sweep.yaml").write_text(yaml.safe_dump(SWEEP))
    out = work / "out"
    p = subprocess.Popen(CLI + ["sweep", str(work / "sweep.yaml"), "--out", str(out), "--num-cpus", "1"], cwd=work,
                         text=True, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    trials, deadline = out / "kt" / "trials", time.time() + 300
    while time.time() < deadline and p.poll() is None:
        if any(_mid_training(d) for d in trials.glob("*") if not (d / "done.json").exists()):
            break
        time.sleep(0.3)
    if p.poll() is not None:
        return False, f"ended before it was caught (exit {p.returncode})"
    os.killpg(p.pid, sig)
    try:
        _, err = p.communicate(timeout=120)
    except subprocess.TimeoutExpired:
        os.killpg(p.pid, signal.SIGKILL)
        return False, "still running 120 s after the signal"
    last = err.strip().splitlines()[-1] if err.strip() else ""
    con = sqlite3.connect(work / "mlflow.db")
    try:
        running = con.execute("select count(*) from runs where status = 'RUNNING'").fetchone()[0]
    finally:
        con.close()
    ok = p.returncode == 130 and last == "rma3c-ray: interrupted" and running == 0
    return ok, f"exit {p.returncode}, last line {last[:120]!r}, RUNNING runs {running}"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-n", type=int, default=30)
    ap.add_argument("--signal", choices=("TERM", "INT"), default="TERM")
    ap.add_argument("--keep", default=None, help="keep each round's directory under DIR (default: a temp dir)")
    a = ap.parse_args(argv)
    sig = getattr(signal, "SIG" + a.signal)
    root = Path(a.keep or tempfile.mkdtemp(prefix="sigterm_sweep_"))
    good = 0
    for k in range(a.n):
        work = root / f"round{k:02d}"
        work.mkdir(parents=True, exist_ok=True)
        t0 = time.time()
        ok, what = one_round(work, sig)
        good += ok
        print(f"round {k + 1}/{a.n}: {'ok' if ok else 'FAILED'} ({what}; {time.time() - t0:.0f} s)", flush=True)
    print(f"{good} of {a.n} ended with exit 130, one line and no RUNNING run (SIG{a.signal} to the group)")
    return 0 if good == a.n else 1


if __name__ == "__main__":
    raise SystemExit(main())
