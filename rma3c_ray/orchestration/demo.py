"""``rma3c-ray demo``: the README's main job on embedded defaults (local Ray, sqlite MLflow).

Runs the demo sweep (``rma3c_ray/orchestration/sweep/demo.yaml``: RMA3C and MADDPG on cn, 3 seeds, MADDPG trained w/ N
and
w/ chi*, everything tested clean / under N / under chi*), writes the report, prints its tables and which
methods clearly beat a uniformly random policy, and the command that opens the MLflow UI on the runs.
Rerunning it continues (or just re-reports) the same sweep.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

from rma3c_ray.orchestration.report import build_report, resolve_sweep
from rma3c_ray.orchestration.sweep.run import run_sweep
from rma3c_ray.orchestration.sweep.state import SWEEP_FILE
from rma3c_ray.orchestration.sweep.spec import load_spec
from rma3c_ray.orchestration.ui import DEFAULT_PORTS, mlflow_runs_url
from rma3c_ray.orchestration.ui_checks import DEFAULT_HOST

DEMO_SPEC = Path(__file__).parent / "sweep" / "demo.yaml"


def add_demo_parser(sub) -> None:
    p = sub.add_parser("demo", help="small RMA3C vs MADDPG sweep on cn + report (about 6 minutes on 2 cores)")
    p.add_argument("--out", default="sweeps_out", help="parent of the sweep's output directory")
    p.add_argument("--tracking-uri", default=None,
                   help="MLflow store (default sqlite:///mlflow.db; a continued demo: its own)")
    p.add_argument("--num-cpus", type=int, default=None, help="CPUs of the local Ray cluster (default: all)")
    p.set_defaults(func=_cmd_demo)


def _cmd_demo(a) -> int:
    t0 = time.time()
    name = load_spec(DEMO_SPEC).name
    sweep_dir = Path(a.out).resolve() / name
    resume = (sweep_dir / SWEEP_FILE).is_file()
    print(f"== rma3c-ray demo: sweep {DEMO_SPEC} {'(continuing)' if resume else ''}", flush=True)
    summary = run_sweep(str(DEMO_SPEC), out=a.out, resume=resume, tracking_uri=a.tracking_uri, num_cpus=a.num_cpus)
    print(f"== sweep {summary['status']} in {summary['seconds']:.0f} s "
          f"({summary['trainings_done']}/{summary['trials']} trainings, "
          f"up to {summary['max_concurrent_trainings']} at once)", flush=True)
    print("== report", flush=True)
    sweep = resolve_sweep(str(sweep_dir))
    rep = build_report(sweep, sweep_dir / "report")
    for table in ("table1_train", "table3_test_chistar"):
        md = sweep_dir / "report" / f"{table}.md"
        if md.is_file():
            print(md.read_text(), flush=True)
    rep_summary = json.loads((sweep_dir / "report" / "summary.json").read_text())
    for k, v in rep_summary.get("random_policy", {}).items():
        print(f"reference: a uniformly random policy on {k}: {v['mean']:.2f} +- {v['std']:.2f}", flush=True)
    vs_random = sweep_dir / "report" / "vs_random.md"
    if vs_random.is_file():
        print(vs_random.read_text(), flush=True)
    learned = sorted({f"{r['method']} ({r['evaluation']})" for r in rep_summary.get("vs_random", [])
                      if r["clearly_above"]})
    total = time.time() - t0
    print(f"== demo done in {total:.0f} s. Report: {sweep_dir / 'report' / 'report.md'} "
          f"({len(rep['files'])} files, also logged to the sweep's parent MLflow run)", flush=True)
    exe = Path(sys.executable).with_name("rma3c-ray")  # the venv's command: a fresh shell has no venv on PATH
    print(f"== open the MLflow UI on these runs:  {exe if exe.is_file() else 'rma3c-ray'} ui --tracking-uri "
          f"{summary['tracking_uri']}", flush=True)
    # the experiment's own page opens MLflow's GenAI overview; this view lists the sweep's trials as rows
    base = f"http://{DEFAULT_HOST}:{DEFAULT_PORTS['mlflow']}"
    if sweep.get("experiment_id") and sweep.get("parent_run_id"):
        url = mlflow_runs_url(base, sweep["experiment_id"], sweep["parent_run_id"])
        print(f"   then its trials: {url}", flush=True)
    print(json.dumps({"status": summary["status"], "seconds": total, "sweep_seconds": summary["seconds"],
                      "dir": str(sweep_dir), "clearly_above_random": learned}), flush=True)
    return 0 if summary["status"] == "FINISHED" else 1
