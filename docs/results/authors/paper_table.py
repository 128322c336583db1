"""The paper's CN numbers (its Tables 1-2, "mean episode reward of 2000 episodes during testing", 100k training
episodes) next to ours with the authors' protocol (sweeps/authors.yaml: their preset, 30k episodes, tested 2000
episodes x 10 runs), per seed and as mean +- std over seeds with the report's 95% Student t interval. The RMA3C rows
come from sweeps/robust.yaml's `authors` group (the same preset and protocol; a report merges chunks of one
sweep only, so they are read from that sweep's merged trials.json). Table 1's rows without "w/" (MA, M3) are read
as trained and tested without perturbation (the paper does not say; their values are those of clean CN policies).

Ours against the paper's: Welch's test (Welch 1947) of ours (the seed means, n = our seeds, their sample std)
against the paper's mean +- std with the paper's n = PAPER_N = 10: "For both training and testing, we report
statistics that are averaged across 10 runs in each scenario and algorithm" (its section 6; it states no other
count). The paper does not say what its +- is a std of; it is read here as the std over those 10 runs, as a
Welch test on its n needs. Its size (60-75) is that of our std over test episodes (75-125), not of our std over
seeds (7-25): if it is over episodes, the std of the paper's 10 run means is smaller, and this test is
conservative (its p too large): a large p is weak evidence of agreement, a small p strong evidence of a
difference. The printed columns: the difference ours - paper with its Welch 95% interval, and t (df) with the
two-sided p. From the repository root:
    python docs/results/authors/paper_table.py [AUTHORS_TRIALS.json ...]
(default: every docs/results/authors/*/trials.json, merged here by trial key; each chunk holds other trials)."""
import json
import statistics
import sys
from pathlib import Path

from rma3c_ray.orchestration.report.stats import t_interval, welch_from_summary

HERE = Path(__file__).resolve().parent
ROBUST = HERE.parent / "robust" / "merged" / "trials.json"
PAPER_N = 10  # the paper's runs per scenario and algorithm (its section 6)
# (label, sweep, group, algo, train_mode, test metric, paper mean, paper +-): the paper's tex, Tables 1 and 2
ROWS = [("MADDPG (no perturbation)", "authors", "maddpg", "maddpg", "none", "none", -388.59, 60.72),
        ("M3DDPG (no perturbation)", "authors", "m3ddpg", "m3ddpg", "none", "none", -390.94, 59.83),
        ("MADDPG w/ N", "authors", "maddpg", "maddpg", "noise", "noise", -487.67, 72.28),
        ("M3DDPG w/ N", "authors", "m3ddpg", "m3ddpg", "noise", "noise", -478.96, 70.27),
        ("RMA3C w/ N (noise, then own adversary)", "robust", "authors", "rma3c", "none", "noise_own", -390.20, 64.82),
        ("MADDPG w/ chi* (random chi*)", "authors", "maddpg", "maddpg", "chi*-random", "chistar_random", -537.56,
         72.28),
        ("M3DDPG w/ chi* (random chi*)", "authors", "m3ddpg", "m3ddpg", "chi*-random", "chistar_random", -515.85,
         74.58),
        ("RMA3C w/ chi* (own adversary)", "robust", "authors", "rma3c", "none", "own", -400.82, 62.59)]


def runs_of(paths) -> dict:
    """{trial key: run record} over the chunks' trials.json files (a key held twice must be the same run)."""
    out = {}
    for p in paths:
        for r in json.loads(Path(p).read_text())["runs"]:
            if r["key"] in out and out[r["key"]]["run_id"] != r["run_id"]:
                raise SystemExit(f"{p}: trial {r['key']} is another run than in an earlier file")
            out[r["key"]] = r
    return out


authors = runs_of(sys.argv[1:] or sorted(HERE.glob("*/trials.json")))
robust = runs_of([ROBUST])
print(f"| CN, d = 1 | paper (100k): mean +- std, n = {PAPER_N} | ours, 30k: per seed (seeds) | mean +- std "
      "[95% t CI] (n) | ours - paper [95% Welch CI] | Welch t (df), p |")
print("|---|---|---|---|---|---|")
for label, sweep, group, algo, mode, metric, paper, pm in ROWS:
    rs = sorted((r for r in (authors if sweep == "authors" else robust).values()
                 if r["group"] == group and r["algo"] == algo and r["train_mode"] == mode), key=lambda r: r["seed"])
    vals = [r["metrics"].get(f"test/{metric}/mean") for r in rs]
    if not rs or None in vals:
        print(f"| {label} | {paper:.2f} +- {pm:.2f} | not run yet | | | |")
        continue
    mu = statistics.fmean(vals)
    seeds = f"{' / '.join(f'{v:.1f}' for v in vals)} ({','.join(str(r['seed']) for r in rs)})"
    if len(vals) < 2:
        print(f"| {label} | {paper:.2f} +- {pm:.2f} | {seeds} | {mu:.1f} (n=1: no interval) | {mu - paper:+.1f} | "
              "n/a (one seed) |")
        continue
    sd = statistics.stdev(vals)
    ci = t_interval(vals)
    w = welch_from_summary(mu, sd, len(vals), paper, pm, PAPER_N)
    p = f"{w['p']:.3f}" if w["p"] >= 0.001 else f"{w['p']:.1e}"
    print(f"| {label} | {paper:.2f} +- {pm:.2f} | {seeds} | {mu:.1f} +- {sd:.1f} [{ci[0]:.1f}, {ci[1]:.1f}] "
          f"({len(vals)}) | {w['diff']:+.1f} [{w['ci'][0]:+.1f}, {w['ci'][1]:+.1f}] | {w['t']:+.2f} "
          f"({w['df']:.1f}), p {p} |")
