"""The README's robust table from the merged report's trials.json: per-seed values in seed order, then mean +- std
over seeds (sample std, as the report's tables; bold: the best mean of each column). From the repository root:
    python docs/results/robust/readme_table.py [docs/results/robust/merged/trials.json]"""
import json
import statistics
import sys
from pathlib import Path

ROWS = [("paper", "maddpg", "MADDPG"), ("paper", "rma3c", "RMA3C, paper"),
        ("authors", "rma3c", "RMA3C, authors' preset"), ("variant", "rma3c", "RMA3C, variant (anchor8pgd20)")]
# The groups whose chunks took chi* from the committed copies (--chi-from docs/results/robust/chi) rather than
# from the paper-RMA3C run of their own chunk: where that copy was retrained (--train-chi; origin.json says
# chi_only), the cell is marked, since the rows above it faced the original training of the same seed.
FROM_COPIES = {"variant"}
CHI = Path(__file__).resolve().parent / "chi"


def retrained_chi(seed: int) -> bool:
    origin = CHI / f"paper.rma3c-cn-s{seed}-none-d1" / "origin.json"
    return origin.is_file() and bool(json.loads(origin.read_text()).get("chi_only"))


COLS = ["train/return_last1000"] + [f"test/{m}/mean" for m in
                                    ("none", "noise", "own", "noise_own", "chistar", "best_response")]
path = Path(sys.argv[1] if len(sys.argv) > 1 else Path(__file__).resolve().parent / "merged" / "trials.json")
runs = json.loads(path.read_text())["runs"]
table = {}
for group, algo, label in ROWS:
    rs = sorted((r for r in runs if r["group"] == group and r["algo"] == algo), key=lambda r: r["seed"])
    if rs:
        table[label] = ([[r["metrics"].get(c) for r in rs] for c in COLS], [r["seed"] for r in rs],
                        [group in FROM_COPIES and retrained_chi(r["seed"]) for r in rs])
means = {(label, i): statistics.fmean(v) for label, (cols, _, _) in table.items() for i, v in enumerate(cols)
         if v and None not in v}
print("| row (seeds) | train (last 1000) | clean | w/ N | own adversary | N + own | chi\\* (paper RMA3C's) "
      "| best response |")
print("|---|---|---|---|---|---|---|---|")
chi_col, marked = COLS.index("test/chistar/mean"), False
for label, (cols, seeds, retrained) in table.items():
    cells = []
    for i, vals in enumerate(cols):
        if (label, i) not in means:
            cells.append("")
            continue
        mu = means[(label, i)]
        tot = f"{mu:.1f} +- {statistics.stdev(vals):.1f}" if len(vals) > 1 else f"{mu:.1f}"
        if mu == max(m for (lab, j), m in means.items() if j == i):
            tot = f"**{tot}**"
        marks = [i == chi_col and m for m in retrained]
        marked |= any(marks)
        cells.append(" / ".join(f"{v:.1f}" + ("\u2020" if m else "") for v, m in zip(vals, marks)) + " / " + tot)
    print(f"| {label} ({','.join(map(str, seeds))}) | " + " | ".join(cells) + " |")
if marked:
    print("\n\u2020 chi\\* from a retraining of that seed's paper-RMA3C run (`sweep --train-chi`; training is not "
          "bit-identical across machines), not the run the rows above faced.")
