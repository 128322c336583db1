"""RMA3C against each baseline, per row: Student t intervals, Welch's test and the exact permutation test
(Markdown, CSV, LaTeX)."""

from __future__ import annotations

import csv
import io
import math

from rma3c_ray.orchestration.report import stats
from rma3c_ray.orchestration.report.cells import Grid, TASK_LABELS, THREAT_COLUMNS, eval_label, setting_key
from rma3c_ray.orchestration.report.data import RMA3C
from rma3c_ray.orchestration.report.tables import threat_caption
from rma3c_ray.orchestration.report.formatting import (ci_cells, ci_text, fmt, fmt_d, md_escape, md_method, num,
                                                       tex_escape)


STATS_HEADER = ["group", "task", "d", "evaluation", "baseline", "baseline_group", "rma3c_mean", "rma3c_n",
                "rma3c_ci95_low", "rma3c_ci95_high", "baseline_mean", "baseline_n", "baseline_ci95_low",
                "baseline_ci95_high", "diff", "diff_ci95_low", "diff_ci95_high", "welch_df", "welch_p",
                "permutation_p", "permutation_method", "improvement_pct", "p_improvement",
                "p_improvement_ci95_low", "p_improvement_ci95_high"] + THREAT_COLUMNS


def _baseline_rows(grid: Grid, rk) -> list:
    """Where RMA3C's row ``rk`` finds its baselines: its own row when that has other methods, else the rows of
    other groups on the same task, d and threat model (a variant's group holds RMA3C alone)."""
    own = [m for m in grid.methods if m != RMA3C and any(k[0] == rk and k[1] == m for k in grid.cells)]
    if own:
        return [rk]
    return [r for r in grid.rows if r != rk and setting_key(r) == setting_key(rk)]


def build_stats(grid: Grid) -> list[dict]:
    """RMA3C against every other method on every row and evaluation where both have data (a variant's RMA3C
    against the baselines of the same task, d and threat model in other groups)."""
    out = []
    for rk in grid.rows:
        for e in grid.evaluations:
            r = grid.get(rk, RMA3C, e)
            if r is None:
                continue
            for brk in _baseline_rows(grid, rk):
                for m in grid.methods:
                    b = grid.get(brk, m, e)
                    if m == RMA3C or b is None:
                        continue
                    welch = stats.welch_interval(r.values, b.values)
                    perm = stats.permutation_test(r.values, b.values)
                    out.append({
                        "group": rk[0], "task": rk[1], "d": rk[2], "perturb_scope": rk[3], "d_units": rk[4],
                        "evaluation": e, "baseline": m, "baseline_group": brk[0],
                        "rma3c_mean": r.mean, "rma3c_n": r.n, "rma3c_ci95": r.ci,
                        "baseline_mean": b.mean, "baseline_n": b.n, "baseline_ci95": b.ci,
                        "diff": r.mean - b.mean, "diff_ci95": welch["ci"] if welch else None,
                        "welch_df": welch["df"] if welch else math.nan, "welch_p": welch["p"] if welch else math.nan,
                        "permutation_p": perm["p"] if perm else math.nan,
                        "permutation_method": perm["method"] if perm else "",
                        "improvement_pct": stats.relative_improvement(r.mean, b.mean),
                        "p_improvement": stats.prob_improvement(r.values, b.values),
                        "p_improvement_ci95": stats.bootstrap_prob_improvement_ci(r.values, b.values),
                    })
    return out


def stats_csv(rows: list[dict]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(STATS_HEADER)
    for s in rows:
        w.writerow([s["group"], s["task"], fmt_d(s["d"]) if math.isfinite(s["d"]) else "", s["evaluation"],
                    s["baseline"], s["baseline_group"], num(s["rma3c_mean"]), s["rma3c_n"], *ci_cells(s["rma3c_ci95"]),
                    num(s["baseline_mean"]), s["baseline_n"], *ci_cells(s["baseline_ci95"]),
                    num(s["diff"]), *ci_cells(s["diff_ci95"]), num(s["welch_df"]), num(s["welch_p"]),
                    num(s["permutation_p"]), s["permutation_method"],
                    num(s["improvement_pct"]), num(s["p_improvement"]), *ci_cells(s["p_improvement_ci95"]),
                    s["perturb_scope"], s["d_units"]])
    return buf.getvalue()


def _p_text(p) -> str:
    if p is None or not math.isfinite(p):
        return "n/a"
    return f"{p:.4f}" if p >= 1e-4 else f"{p:.1e}"


STATS_LEGEND = ("mean [95% Student t interval] (n seeds); difference = RMA3C's mean - the baseline's, with Welch's "
                "95% interval (unequal variances, Welch-Satterthwaite df; Welch 1947; n/a with fewer than 2 seeds "
                "a side); permutation p = two-sided exact permutation test on the difference of means (every split "
                "of the pooled seeds, e.g. C(10,5) = 252 for 5 + 5, so p >= 0.0079; beyond 200000 splits the exact "
                "Mann-Whitney U test); improvement = (R_RMA3C - R_baseline) / |R_baseline| x 100 on the means; "
                "P(RMA3C > baseline) = share of seed pairs where RMA3C's value is higher, ties 1/2 (Mann-Whitney "
                "U / (n m)), with a percentile bootstrap interval resampling both sides' seeds (descriptive: it is "
                "[1, 1] whenever the seeds do not overlap; the p-values are the tests). A baseline in [brackets] "
                "is from another group of the same task, d and threat model.")


STATS_LEGEND_TEX = (r"mean [95\% Student $t$ interval] ($n$ seeds); difference $= R_\text{RMA3C} - R_\text{baseline}$ "
                    r"with Welch's 95\% interval (Welch--Satterthwaite df); permutation $p$: two-sided exact "
                    r"permutation test on the difference of means (every split of the pooled seeds; beyond 200000 "
                    r"splits the exact Mann--Whitney $U$ test); improvement "
                    r"$= (R_\text{RMA3C} - R_\text{baseline}) / |R_\text{baseline}| \times 100$; "
                    r"$P(\text{RMA3C} > \text{baseline})$ = share of seed pairs where RMA3C's value is higher, ties "
                    r"$1/2$, with a percentile bootstrap interval (descriptive).")
SMALL_N_NOTE = ("with few seeds the t intervals are wide and the permutation p-value has a floor (2 / C(n+m, n)): "
                "read a p-value at that floor as 'the seeds do not overlap', and P(improvement) as descriptive")


def _ci_tex(ci) -> str:
    return r"\text{n/a}" if ci is None else f"[{fmt(ci[0])}, {fmt(ci[1])}]"


def _baseline_name(s: dict, style: str, grid: Grid) -> str:
    name = md_method(s["baseline"]) if style == "md" else grid.method_tex.get(s["baseline"], tex_escape(s["baseline"]))
    if s["baseline_group"] != s["group"]:
        name += f" [{md_escape(s['baseline_group']) if style == 'md' else tex_escape(s['baseline_group'])}]"
    return name


def _stats_lead(grid: Grid, s: dict, style: str) -> list[str]:
    esc = md_escape if style == "md" else tex_escape
    v = [esc(s["group"])] if len(grid.groups) > 1 else []
    v.append(TASK_LABELS.get(s["task"], s["task"]))
    if len(grid.d_values) > 1:
        v.append(fmt_d(s["d"]))
    if grid.show_threat:
        v.append(esc(f"{s['perturb_scope']}/{s['d_units']}"))
    v.append(eval_label(s["evaluation"], style))
    v.append(_baseline_name(s, style, grid))
    return v


def _stats_lead_head(grid: Grid) -> list[str]:
    return (["group"] if len(grid.groups) > 1 else []) + ["task"] + (["d"] if len(grid.d_values) > 1 else []) + (
        ["threat (scope/units)"] if grid.show_threat else []) + ["evaluation", "baseline"]


def _mean_ci_n(mean, ci, n) -> str:
    return f"{fmt(mean)} {ci_text(ci)} ({n})" if ci is not None else f"{fmt(mean)} (n={n}: no interval)"


def stats_title(grid: Grid) -> str:
    threat = threat_caption(grid)
    return "### RMA3C against each baseline" + (f" ({threat})" if threat else "")


def stats_md(rows: list[dict], grid: Grid) -> str:
    head = _stats_lead_head(grid) + ["RMA3C mean [95% t CI] (n)", "baseline mean [95% t CI] (n)",
                                     "difference [95% Welch CI] (df)", "permutation p", "improvement %",
                                     "P(RMA3C > baseline) [bootstrap CI]"]
    lines = [stats_title(grid), "", "| " + " | ".join(head) + " |",
             "|" + "|".join(["---"] * len(head)) + "|"]
    for s in rows:
        diff = f"{s['diff']:+.2f}" + (f" {ci_text(s['diff_ci95'])} ({fmt(s['welch_df'], 1)})"
                                      if s["diff_ci95"] is not None else " (n/a)")
        vals = _stats_lead(grid, s, "md") + [
            _mean_ci_n(s["rma3c_mean"], s["rma3c_ci95"], s["rma3c_n"]),
            _mean_ci_n(s["baseline_mean"], s["baseline_ci95"], s["baseline_n"]),
            diff, _p_text(s["permutation_p"]), fmt(s["improvement_pct"]),
            f"{fmt(s['p_improvement'])} {ci_text(s['p_improvement_ci95'])}"]
        lines.append("| " + " | ".join(vals) + " |")
    lines += ["", STATS_LEGEND, ""]
    return "\n".join(lines)


def stats_tex(rows: list[dict], grid: Grid) -> str:
    lead = [h if h != "d" else "$d$" for h in _stats_lead_head(grid)]
    head = lead + ["RMA3C", "baseline", r"difference (Welch)", r"perm.\ $p$", r"impr.\ (\%)",
                   r"$P(\text{RMA3C} > \text{baseline})$"]
    legend = STATS_LEGEND_TEX
    lines = [r"% generated by rma3c-ray report; needs \usepackage{booktabs,amsmath}",
             r"\begin{table}[ht]", rf"\caption{{RMA3C against each baseline. {legend}}}", r"\label{tab:stats}",
             r"\centering", r"\resizebox{\textwidth}{!}{%",
             r"\begin{tabular}{" + "l" * len(lead) + "cccccc}", r"\toprule", " & ".join(head) + r" \\", r"\midrule"]
    for s in rows:
        vals = _stats_lead(grid, s, "tex") + [
            f"${fmt(s['rma3c_mean'])}$ ${_ci_tex(s['rma3c_ci95'])}$ ({s['rma3c_n']})",
            f"${fmt(s['baseline_mean'])}$ ${_ci_tex(s['baseline_ci95'])}$ ({s['baseline_n']})",
            f"${s['diff']:+.2f}$ ${_ci_tex(s['diff_ci95'])}$",
            f"${_p_text(s['permutation_p'])}$",
            f"${fmt(s['improvement_pct'])}$",
            f"${fmt(s['p_improvement'])}$ ${_ci_tex(s['p_improvement_ci95'])}$"]
        lines.append(" & ".join(vals) + r" \\")
    lines += [r"\bottomrule", r"\end{tabular}}", r"\end{table}", ""]
    return "\n".join(lines)
