"""Best-response strength against its own training budget (issue #31, item 3): for each policy, R independently
seeded best-response adversaries (RMA3C's adversary update against the frozen policy, Prop 4.1's MDP), each
trained to the largest budget with a copy saved at every smaller one. At every budget each copy is played on
selection episodes and on the test protocol's episodes; the strongest restart is the one with the lowest
selection mean (``evaluation.strongest_adversary``'s rule, so the bold line is not the minimum of R noisy test
means) and the line shows its test mean. The protocol's br_episodes and br_restarts are justified where that
line flattens and where the restarts' spread shows what one restart misses.

    python docs/results/br_budget/br_budget.py LABEL=CHECKPOINT [LABEL=CHECKPOINT ...] [--d D] \
        [--perturb-scope all|informative] [--d-units abs|std] [--budgets 1000,2500,5000,10000] [--restarts 3] \
        [--episodes 400] [--runs 2] [--out docs/results/br_budget]

Restarts run as Ray tasks, one CPU each. Writes results.json (every restart's selection and test return at every
budget, the threat model, the command and the commit; a later call adds its labels to the same file; each restart
is saved as it ends, so the same command after an interruption runs only the missing ones) and
br_budget.png (test return against budget: one thin line per restart, the chosen restart bold, per policy).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def restart_curve(ckpt: str, seed: int, budgets: list, threat: dict, d, episodes: int, runs: int,
                  br_settings: dict | None = None) -> dict:
    """One restart: a best response trained to budgets[-1] (copies at the others), each copy's selection mean
    (seeds no test plays) and test mean (the sweep's test seeds); ``br_settings``: the trainer's RMA3C settings
    (a sweep's ``eval.br_settings``). ``train_cpu_s``: the training's CPU seconds (this process, all threads),
    which other load on the machine does not inflate as it does the wall time."""
    from rma3c_ray.orchestration.evaluation import SELECT_SEED_OFFSET, evaluate, evaluate_protocol, \
        train_best_response

    t0, c0 = time.time(), time.process_time()
    with tempfile.TemporaryDirectory() as tmp:
        base = Path(tmp) / "br"
        train_best_response(ckpt, str(base), episodes=budgets[-1], seed=seed, d=d, threat=threat or None,
                            save_at=tuple(budgets[:-1]), settings=br_settings or None)
        train_cpu = time.process_time() - c0
        select, test = [], []
        for b in budgets:
            adv = f"adversary:{base if b == budgets[-1] else Path(f'{base}_at{b}')}"
            select.append(float(evaluate(ckpt, adv, episodes, seed=100_000 + SELECT_SEED_OFFSET, d=d,
                                         threat=threat or None).mean()))
            test.append(evaluate_protocol(ckpt, adv, episodes=episodes, runs=runs, seed=100_000, d=d,
                                          threat=threat or None, parallel=False)["mean"])
    return {"seed": seed, "select": select, "test": test, "seconds": time.time() - t0, "train_cpu_s": train_cpu}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("policies", nargs="*", help="LABEL=CHECKPOINT (a checkpoint directory holding policy.pt)")
    ap.add_argument("--d", type=float, default=None, help="budget (default: the policy's own)")
    ap.add_argument("--perturb-scope", choices=("all", "informative"), default=None)
    ap.add_argument("--d-units", choices=("abs", "std"), default=None)
    ap.add_argument("--budgets", default="1000,2500,5000,10000")
    ap.add_argument("--restarts", type=int, default=3)
    ap.add_argument("--br-set", action="append", default=[], metavar="KEY=VALUE",
                    help="a setting of the best-response trainer (RMA3C's, e.g. gda_steps=5); repeatable")
    ap.add_argument("--episodes", type=int, default=400)
    ap.add_argument("--runs", type=int, default=2)
    ap.add_argument("--num-cpus", type=int, default=2)
    ap.add_argument("--out", default=str(Path(__file__).parent))
    ap.add_argument("--table", action="store_true", help="print --out's results.json as the README's markdown "
                    "table and exit (runs nothing)")
    a = ap.parse_args(argv)
    if a.table:
        print(table(json.loads((Path(a.out) / "results.json").read_text())), end="")
        return 0
    if not a.policies:
        ap.error("give at least one LABEL=CHECKPOINT (or --table)")
    budgets = sorted(int(b) for b in a.budgets.split(","))
    threat = {k: v for k, v in (("perturb_scope", a.perturb_scope), ("d_units", a.d_units)) if v}
    from rma3c_ray.runs.settings import parse_overrides

    br_settings = parse_overrides(a.br_set)
    import ray

    from rma3c_ray.runs.ray_utils import init_ray

    init_ray(num_cpus=a.num_cpus)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    here = Path(__file__).parent
    commit = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, cwd=here).stdout.strip()
    dirty = bool(subprocess.run(["git", "status", "--porcelain", "--", "rma3c_ray"], capture_output=True,
                                text=True, cwd=here).stdout.strip())
    path = out / "results.json"
    res = json.loads(path.read_text()) if path.is_file() else {"policies": {}}
    if res.get("budgets", budgets) != budgets:
        raise SystemExit(f"br_budget: {path} holds budgets {res['budgets']}, not {budgets}: use another --out")
    res.update(budgets=budgets, protocol=f"{a.runs}x{a.episodes}", select_episodes=a.episodes)
    task = ray.remote(num_cpus=1)(restart_curve)
    runs = res.setdefault("restart_runs", {})  # every finished restart, kept as it ends: a killed call resumes
    jobs = {}
    for item in a.policies:
        label, _, ckpt = item.partition("=")
        key = {"checkpoint": ckpt, "d": a.d, "threat": threat, **({"br_settings": br_settings} if br_settings else {})}
        done = runs.get(label, {})
        if done.get("key", key) != key:
            raise SystemExit(f"br_budget: {path} holds {label} for {done['key']}, not {key}: use another label")
        for r in range(a.restarts):
            if str(r) not in done.get("curves", {}):
                jobs[task.remote(ckpt, r, budgets, threat, a.d, a.episodes, a.runs, br_settings)] = (label, key, r)
    left = list(jobs)
    print(f"{len(left)} restart(s) to run", flush=True)
    while left:
        ready, left = ray.wait(left, num_returns=1)
        label, key, r = jobs[ready[0]]
        c = ray.get(ready[0])
        runs.setdefault(label, {"key": key, "curves": {}})["curves"][str(r)] = c
        path.write_text(json.dumps(res, indent=1))
        print(f"{label} restart {r} ({c['seconds'] / 60:.0f} min): test "
              + ", ".join(f"{b}: {m:.1f}" for b, m in zip(budgets, c["test"])), flush=True)
    for item in a.policies:
        label, _, ckpt = item.partition("=")
        rs = [runs[label]["curves"][str(r)] for r in range(a.restarts)]
        chosen = [min(range(len(rs)), key=lambda r: rs[r]["select"][i]) for i in range(len(budgets))]
        res["policies"][label] = {
            "checkpoint": ckpt, "d": a.d, "threat": threat or "the policy's own", "br_settings": br_settings,
            "command": " ".join(["python", *sys.argv]), "commit": commit + (" (dirty)" if dirty else ""),
            "restarts": [x["test"] for x in rs], "select": [x["select"] for x in rs], "chosen_restart": chosen,
            "strongest": [rs[r]["test"][i] for i, r in enumerate(chosen)],
            "minutes_per_restart": [round(x["seconds"] / 60, 1) for x in rs],
            "train_cpu_minutes": [round(x["train_cpu_s"] / 60, 1) if "train_cpu_s" in x else None for x in rs]}
    path.write_text(json.dumps(res, indent=1))
    _plot(res, out / "br_budget.png")
    print(f"wrote {path} and {out / 'br_budget.png'}")
    return 0


def table(res: dict) -> str:
    """Test return under the best response at each budget: one row per restart, then the strongest on selection
    (the restart it chose in brackets)."""
    b = res["budgets"]
    out = ["| policy, restart | " + " | ".join(str(x) for x in b) + " |", "|---|" + "---|" * len(b)]
    for label, p in res["policies"].items():
        for r, curve in enumerate(p["restarts"]):
            out.append(f"| {label} {r} | " + " | ".join(f"{v:.1f}" for v in curve) + " |")
        out.append(f"| {label}, strongest on selection | " + " | ".join(
            f"{v:.1f} (r{c})" for v, c in zip(p["strongest"], p["chosen_restart"])) + " |")
    return "\n".join(out) + "\n"


def _plot(res: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.5))
    for k, (label, p) in enumerate(res["policies"].items()):
        color = f"C{k}"
        for curve in p["restarts"]:
            ax.plot(res["budgets"], curve, color=color, alpha=0.35, lw=1)
        ax.plot(res["budgets"], p["strongest"], color=color, lw=2.5, marker="o",
                label=f"{label} (strongest of {len(p['restarts'])} on selection episodes)")
    ax.set_xscale("log")
    ax.set_xlabel("best-response training episodes")
    ax.set_ylabel(f"test return under it ({res['protocol']} episodes)")
    ax.set_title("best-response strength against its budget (cn)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


if __name__ == "__main__":
    raise SystemExit(main())
