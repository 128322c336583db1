"""Issue #17's learning parity, from the report of sweeps/bf16_parity.yaml: fp32 against bf16 per algorithm
and budget d, the final training return of each seed (the mean over its last 1000 episodes) and the curves.

    python docs/results/bf16_parity/parity.py REPORT_DIR [--bf16 REPORT_DIR] [--out DIR]

Reads REPORT_DIR/trials.json and summary.json (``rma3c-ray report``); the bf16 runs come from --bf16's report
when given (a chunk of the same sweep file run later), else from REPORT_DIR. Writes DIR/parity.md and
DIR/parity_curves.png (fp32 and bf16 on one axis per algorithm and d, seed means with the seeds as thin lines,
the random policy as a dashed line; DIR defaults to REPORT_DIR) and prints the table. Parity criterion (stated in the
README):
|mean(bf16) - mean(fp32)| <= the std over fp32's seeds, i.e. the precision moves the mean by no more than
the seed does. With 3 seeds that test is strict (a difference of one fp32 std is about 1.2 standard errors),
so the table also gives the difference's standard error (Welch: sqrt(s_fp32^2/n + s_bf16^2/n)).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

COLORS = {"fp32": "tab:blue", "bf16": "tab:orange"}


def load(report: Path, only: str | None = None, rows: dict | None = None) -> tuple[dict, float | None]:
    """{(algo, d): {precision: [(seed, final return, (episodes, returns), clean test return), ...]}} (the runs
    of precision ``only``,
    or all, added to ``rows``) and the random policy's mean."""
    data = json.loads((report / "trials.json").read_text())
    precision = {p["key"]: p["settings"].get("precision", "fp32") for p in data["planned"]}
    rows = {} if rows is None else rows
    for r in data["runs"]:
        final = r["metrics"].get("train/return_last1000")
        if final is None or r["curve"] is None or (only is not None and precision[r["key"]] != only):
            continue
        cell = rows.setdefault((r["algo"], float(r["d"])), {})
        clean = r["metrics"].get("test/none/mean", float("nan"))
        cell.setdefault(precision[r["key"]], []).append((r["seed"], float(final), r["curve"], float(clean)))
    summary = json.loads((report / "summary.json").read_text())
    random = next(iter(summary.get("random_policy", {}).values()), {}).get("mean")
    return rows, random


def table(rows: dict, col: int = 1, what: str = "training return (last 1000 episodes)") -> list[str]:
    """Per algorithm and d: the seeds' values of entry ``col`` (1: final training return, 3: clean test)."""
    out = [f"| algorithm | d | fp32 seeds: {what} | bf16 seeds | fp32 mean +- std | bf16 mean +- std "
           "| bf16 - fp32 | its SE (Welch) | parity (abs diff <= fp32 std) |", "|---|---|---|---|---|---|---|---|---|"]
    for (algo, d), cell in sorted(rows.items()):
        if "fp32" not in cell or "bf16" not in cell:
            continue
        a = [r[col] for r in sorted(cell["fp32"], key=lambda r: r[0])]
        b = [r[col] for r in sorted(cell["bf16"], key=lambda r: r[0])]
        sa = statistics.stdev(a) if len(a) > 1 else float("nan")
        sb = statistics.stdev(b) if len(b) > 1 else float("nan")
        diff = statistics.mean(b) - statistics.mean(a)
        se = (sa ** 2 / len(a) + sb ** 2 / len(b)) ** 0.5
        d_txt = f"{d:g}" if algo == "rma3c" else "-"
        out.append(
            f"| {algo} | {d_txt} | {', '.join(f'{x:.1f}' for x in a)} | {', '.join(f'{x:.1f}' for x in b)} | "
            f"{statistics.mean(a):.1f} +- {sa:.1f} | {statistics.mean(b):.1f} +- {sb:.1f} | {diff:+.1f} | {se:.1f} | "
            f"{'yes' if abs(diff) <= sa else 'no'} |"
        )
    return out


def plot(rows: dict, random: float | None, path: Path) -> None:
    cells = sorted(k for k, c in rows.items() if "fp32" in c and "bf16" in c)
    fig, axes = plt.subplots(1, len(cells), figsize=(5.2 * len(cells), 4.0), squeeze=False)
    for ax, key in zip(axes[0], cells):
        for prec in ("fp32", "bf16"):
            curves = [r[2] for r in rows[key][prec]]
            hi = min(c[0][-1] for c in curves)
            grid = np.linspace(max(c[0][0] for c in curves), hi, 200)
            ys = np.vstack([np.interp(grid, c[0], _smooth(c[1])) for c in curves])
            for y in ys:
                ax.plot(grid, y, color=COLORS[prec], lw=0.6, alpha=0.35)
            ax.plot(grid, ys.mean(axis=0), color=COLORS[prec], lw=2, label=f"{prec} (mean of {len(curves)} seeds)")
        if random is not None:
            ax.axhline(random, color="gray", ls="--", lw=1, label="random policy")
        algo, d = key
        ax.set_title(f"{algo} on cn" + (f", d = {d:g}" if algo == "rma3c" else ""))
        ax.set_xlabel("training episodes")
        ax.set_ylabel("training return (moving mean of 25 iterations)")
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _smooth(y, k: int = 25) -> np.ndarray:
    y = np.asarray(y, dtype=float)
    c = np.cumsum(np.insert(y, 0, 0.0))
    out = np.empty_like(y)
    for i in range(len(y)):
        lo = max(0, i - k + 1)
        out[i] = (c[i + 1] - c[lo]) / (i + 1 - lo)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("report", type=Path)
    ap.add_argument("--bf16", type=Path, default=None, help="take the bf16 runs from this report instead")
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args(argv)
    for r in (args.report, args.bf16):
        if r is not None and not (r / "trials.json").is_file():
            ap.error(f"no trials.json in {r} (run rma3c-ray report on the sweep first)")
    if args.bf16 is None:
        rows, random = load(args.report)
    else:
        rows, random = load(args.report, only="fp32")
        load(args.bf16, only="bf16", rows=rows)
    out = args.out or args.report
    out.mkdir(parents=True, exist_ok=True)
    lines = table(rows) + [""] + table(rows, 3, "clean test return (500 episodes x 2)")
    (out / "parity.md").write_text("\n".join(lines) + "\n")
    plot(rows, random, out / "parity_curves.png")
    print("\n".join(lines))
    print(f"random policy: {random:.1f}" if random is not None else "random policy: not in summary.json")
    return 0


if __name__ == "__main__":
    sys.exit(main())
