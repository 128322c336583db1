"""Best-response strength against its own training budget (issue #31, item 3): for each policy, R independently
seeded best-response adversaries (RMA3C's adversary update against the frozen policy, Prop 4.1's MDP), each
trained to the largest budget with a copy saved at every smaller one, every copy tested with the same protocol.
The protocol's br_episodes and br_restarts are justified where the worst restart's curve flattens.

    python docs/results/br_budget/br_budget.py LABEL=CHECKPOINT [LABEL=CHECKPOINT ...] \
        [--budgets 1000,2500,5000,10000] [--restarts 3] [--episodes 400] [--runs 2] [--out docs/results/br_budget]

writes results.json (every restart's return at every budget, with the command and the commit) and
br_budget.png (return against budget: one thin line per restart, the worst restart bold, per policy).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("policies", nargs="+", help="LABEL=CHECKPOINT (a checkpoint directory holding policy.pt)")
    ap.add_argument("--budgets", default="1000,2500,5000,10000")
    ap.add_argument("--restarts", type=int, default=3)
    ap.add_argument("--episodes", type=int, default=400)
    ap.add_argument("--runs", type=int, default=2)
    ap.add_argument("--out", default=str(Path(__file__).parent))
    a = ap.parse_args(argv)
    budgets = sorted(int(b) for b in a.budgets.split(","))
    from rma3c_ray.orchestration.evaluation import evaluate_protocol, train_best_response
    from rma3c_ray.runs.ray_utils import init_ray

    init_ray(num_cpus=2)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    commit = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True,
                            cwd=Path(__file__).parent).stdout.strip() or "unknown"
    res = {"command": " ".join(["python", *sys.argv]), "commit": commit, "budgets": budgets,
           "protocol": f"{a.runs}x{a.episodes}", "policies": {}}
    for item in a.policies:
        label, _, ckpt = item.partition("=")
        rows = []
        for r in range(a.restarts):
            with tempfile.TemporaryDirectory() as tmp:
                base = Path(tmp) / "br"
                train_best_response(ckpt, str(base), episodes=budgets[-1], seed=r, save_at=tuple(budgets[:-1]))
                curve = []
                for b in budgets:
                    src = base if b == budgets[-1] else Path(f"{base}_at{b}")
                    m = evaluate_protocol(ckpt, f"adversary:{src}", episodes=a.episodes, runs=a.runs, seed=100_000)
                    curve.append(m["mean"])
                    print(f"{label} restart {r}: {b} episodes -> {m['mean']:.1f}", flush=True)
            rows.append(curve)
        res["policies"][label] = {"checkpoint": ckpt, "restarts": rows,
                                  "worst": [min(c[i] for c in rows) for i in range(len(budgets))]}
        (out / "results.json").write_text(json.dumps(res, indent=1))
    _plot(res, out / "br_budget.png")
    print(f"wrote {out / 'results.json'} and {out / 'br_budget.png'}")
    return 0


def _plot(res: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    for k, (label, p) in enumerate(res["policies"].items()):
        color = f"C{k}"
        for curve in p["restarts"]:
            ax.plot(res["budgets"], curve, color=color, alpha=0.35, lw=1)
        ax.plot(res["budgets"], p["worst"], color=color, lw=2.5, marker="o", label=f"{label} (worst of "
                                                                                 f"{len(p['restarts'])})")
    ax.set_xscale("log")
    ax.set_xlabel("best-response training episodes")
    ax.set_ylabel(f"test return under it ({res['protocol']})")
    ax.set_title("best-response strength against its budget (cn)")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)


if __name__ == "__main__":
    raise SystemExit(main())
