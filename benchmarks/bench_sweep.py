"""Sweep throughput: the smoke sweep (sweeps/smoke.yaml) on a local Ray cluster of 1 vs 2 CPUs (worker
processes), run one after the other from this process. Prints wall times, the ratio, and the largest number
of trainings / evaluations that ran at once (from the sweep's own summary: trial start/end times).

    python benchmarks/bench_sweep.py [--sweep sweeps/smoke.yaml] [--cpus 1 2] [--quick] [--reuse | --overlap]

``--reuse``: instead, the sweep on the largest --cpus with Tune's trial actors reused (the default) and with a
fresh process per job (RMA3C_RAY_TUNE_REUSE_ACTORS=0), one after the other; the ratio is fresh / reused.

``--overlap``: instead, the sweep (default: the demo's) on the largest --cpus with the chi* trainings and the
first evaluations in one stage (the default) and with the chi* trainings alone (RMA3C_RAY_SWEEP_OVERLAP=0), one
after the other; the ratio is separate / overlapped.

``--quick``: a two-trial sweep (MADDPG, 1 seed, tiny budgets) on 1 CPU: a check that it runs, not a measurement.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
QUICK_SWEEP = """name: quick
algorithms: [maddpg]
tasks: [cn]
seeds: 1
train_modes: [none, noise]
episodes: 12
settings: {warmup_steps: 256, buffer_size: 5000, train_batch_size_per_learner: 64, steps_per_iteration: 100,
           hidden: [16, 16], num_envs_per_env_runner: 2}
eval: {modes: [none], episodes: 4, runs: 1}
"""


def run(sweep: Path, cpus: int, reuse: bool = True, overlap: bool = True) -> dict:
    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        env = {**os.environ, "RMA3C_RAY_TUNE_REUSE_ACTORS": "1" if reuse else "0",
               "RMA3C_RAY_SWEEP_OVERLAP": "1" if overlap else "0"}
        r = subprocess.run([sys.executable, "-m", "rma3c_ray.cli", "sweep", str(sweep), "--num-cpus", str(cpus),
                            "--out", d, "--tracking-uri", f"sqlite:///{d}/mlflow.db", "--quiet"],
                           capture_output=True, text=True, cwd=d, env=env)
        wall = time.perf_counter() - t0
        if r.returncode:
            sys.exit(f"sweep failed with {cpus} CPUs: {r.stderr.strip().splitlines()[-1:]}")
        s = json.loads(r.stdout.strip().splitlines()[-1])
        return {"cpus": cpus, "wall_s": wall, "sweep_s": s["seconds"], "trials": s["trials"],
                "max_concurrent_trainings": s["max_concurrent_trainings"],
                "max_concurrent_evaluations": s["max_concurrent_evaluations"]}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sweep", default=None, help="default sweeps/smoke.yaml; with --overlap the demo's")
    ap.add_argument("--cpus", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--quick", action="store_true", help="a two-trial sweep on 1 CPU: check that it runs")
    ap.add_argument("--reuse", action="store_true", help="reused trial actors vs a fresh process per job")
    ap.add_argument("--overlap", action="store_true", help="chi* trainings overlapped with evaluations vs alone")
    a = ap.parse_args()
    demo = ROOT / "rma3c_ray" / "orchestration" / "sweep" / "demo.yaml"
    with tempfile.TemporaryDirectory() as d:
        sweep = Path(a.sweep or (demo if a.overlap else ROOT / "sweeps" / "smoke.yaml")).resolve()
        if a.quick:
            sweep, a.cpus = Path(d) / "quick.yaml", [1]
            sweep.write_text(QUICK_SWEEP)
        if a.reuse:
            rows = [run(sweep, max(a.cpus), reuse) for reuse in (False, True)]
            fresh, reused = rows[0]["wall_s"], rows[1]["wall_s"]
            print(f"fresh process per job {fresh:.1f} s, reused trial actors {reused:.1f} s: "
                  f"fresh / reused = {fresh / reused:.2f}")
            print(json.dumps(rows))
            return
        if a.overlap:
            rows = [run(sweep, max(a.cpus), overlap=overlap) for overlap in (False, True)]
            alone, over = rows[0]["wall_s"], rows[1]["wall_s"]
            print(f"chi* trainings alone {alone:.1f} s, overlapped with the evaluations {over:.1f} s: "
                  f"separate / overlapped = {alone / over:.2f}")
            print(json.dumps(rows))
            return
        rows = [run(sweep, c) for c in a.cpus]
    base = rows[0]["wall_s"]
    print(f"{'CPUs':>4} {'wall s':>8} {'sweep s':>8} {'speed-up':>8} {'trainings at once':>18} {'evals at once':>14}")
    for r in rows:
        print(f"{r['cpus']:>4} {r['wall_s']:>8.1f} {r['sweep_s']:>8.1f} {base / r['wall_s']:>8.2f} "
              f"{r['max_concurrent_trainings']:>18} {r['max_concurrent_evaluations']:>14}")
    print(json.dumps(rows))


if __name__ == "__main__":
    main()
