"""The paper-style tables (Markdown, CSV, LaTeX), the long-form results file, and each method against a
uniformly random policy."""

from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass, field
from rma3c_ray.orchestration.report.cells import (Cell, EVAL_LABELS_MD, Grid, RowKey, TASK_LABELS, THREAT_COLUMNS,
                                                  eval_label)
from rma3c_ray.orchestration.report.formatting import (ci_cells, ci_nums, fmt, fmt_d, md_escape, md_method, num,
                                                       tex_escape)


@dataclass
class Table:
    name: str
    title: str
    title_tex: str
    with_evaluation: bool  # rows carry an evaluation column
    test: bool  # cells may carry std_episodes
    methods: list
    rows: list  # [(row key, evaluation, {method: Cell})]
    show_group: bool = False
    show_d: bool = False
    method_tex: dict = field(default_factory=dict)
    show_threat: bool = False


TABLE_SPECS = (  # name, title, LaTeX title, evaluations (None: all), cn6 rows (True: only, False: none, None: all)
    ("table1_train", "Training: mean episode return of the last 1000 training episodes", None, ("train",), False),
    ("table2_test_noise", "Testing under random state perturbations N",
     r"Testing under random state perturbations $\mathcal{N}$", ("noise",), False),
    ("table3_test_chistar", "Testing under the well-trained RMA3C adversary chi*",
     r"Testing under the well-trained RMA3C adversary $\chi^*$", ("chistar",), False),
    ("table4_test_clean", "Testing without perturbation (clean)", None, ("none",), False),
    ("table5_cn6", "Cooperative navigation with 6 agents", None, None, True),
    ("table6_best_response", "Each policy's own worst case (best-response adversary) next to chi*",
     r"Each policy's own worst case (best-response adversary) next to $\chi^*$", ("chistar", "best_response"),
     None),
)


def build_tables(grid: Grid) -> list[Table]:
    show_group = len(grid.groups) > 1
    show_d = len(grid.d_values) > 1
    out = []
    for name, title, title_tex, evals, cn6 in TABLE_SPECS:
        if name == "table6_best_response" and not any(k[2] == "best_response" for k in grid.cells):
            continue
        evals = grid.evaluations if evals is None else evals
        rows = []
        for rk in grid.rows:
            is6 = rk[1] == "cn6"
            if cn6 is True and not is6 or cn6 is False and is6:
                continue
            for e in evals:
                cells = {m: grid.get(rk, m, e) for m in grid.methods if grid.get(rk, m, e) is not None}
                if cells:
                    rows.append((rk, e, cells))
        if not rows:
            continue
        methods = [m for m in grid.methods if any(m in r[2] for r in rows)]
        out.append(
            Table(
                name=name,
                title=title,
                title_tex=title_tex or tex_escape(title),
                with_evaluation=len(evals) > 1,
                test=any(e != "train" for e in evals),
                methods=methods,
                rows=rows,
                show_group=show_group,
                show_d=show_d,
                method_tex=grid.method_tex,
                show_threat=grid.show_threat,
            )
        )
    return out


def threat_label(rk: RowKey) -> str:
    """"scope/units", e.g. "all/abs" (the paper's threat model) or "informative/std"."""
    return f"{rk[3]}/{rk[4]}"


def threat_caption(grid: Grid, style: str = "ascii") -> str | None:
    """The one threat model of every row, for a caption (None when rows differ: then it is a column)."""
    if grid.show_threat or not grid.threat_models:
        return None
    scope, units = grid.threat_models[0]
    text = f"threat model: perturb_scope {scope}, d_units {units}"
    return tex_escape(text) if style == "tex" else text


def _best(cells: dict) -> set:
    """Methods with the highest mean of the row (all of them on a tie; none with a single method)."""
    if len(cells) < 2:
        return set()
    top = max(c.mean for c in cells.values())
    return {m for m, c in cells.items() if c.mean == top}


def csv_header(t: Table) -> list[str]:
    head = ["group", "task", "d"] + (["evaluation"] if t.with_evaluation else [])
    for m in t.methods:
        head += [f"{m} mean", f"{m} std_seeds", f"{m} n", f"{m} ci95_low", f"{m} ci95_high"] + (
            [f"{m} std_episodes"] if t.test else [])
    return head + THREAT_COLUMNS


def table_csv(t: Table) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(csv_header(t))
    for rk, e, cells in t.rows:
        row = [rk[0], rk[1], fmt_d(rk[2]) if math.isfinite(rk[2]) else ""] + ([e] if t.with_evaluation else [])
        for m in t.methods:
            c = cells.get(m)
            if c is None:
                row += [""] * (6 if t.test else 5)
                continue
            row += [num(c.mean), num(c.std_seeds), str(c.n), *ci_nums(c.ci)]
            if t.test:
                row.append(num(c.std_episodes) if c.evaluation != "train" else "")
        w.writerow(row + [rk[3], rk[4]])
    return buf.getvalue()


def table_rows_dicts(t: Table) -> list[dict]:
    head = csv_header(t)
    rows = list(csv.reader(io.StringIO(table_csv(t))))[1:]
    return [dict(zip(head, r)) for r in rows]


def _lead_labels(t: Table, style: str) -> list[str]:
    lab = []
    if t.show_group:
        lab.append("group")
    lab.append("task" if style != "tex" else "Environment")
    if t.show_d:
        lab.append("d" if style != "tex" else "$d$")
    if t.show_threat:
        lab.append("threat (scope/units)")
    if t.with_evaluation:
        lab.append("test" if style != "tex" else "Evaluation")
    return lab


def _lead_values(t: Table, rk, e, style: str) -> list[str]:
    v = []
    if t.show_group:
        v.append(tex_escape(rk[0]) if style == "tex" else md_escape(rk[0]))
    v.append(TASK_LABELS.get(rk[1], rk[1]))
    if t.show_d:
        v.append(fmt_d(rk[2]))
    if t.show_threat:
        v.append(tex_escape(threat_label(rk)) if style == "tex" else md_escape(threat_label(rk)))
    if t.with_evaluation:
        v.append(eval_label(e, style))
    return v


def cell_md(c: Cell | None, bold: bool, episodes: bool = True) -> str:
    """"mean ± std [t interval] (n=N; ep. ± s)"; one seed: "mean (n=1: no interval)"."""
    if c is None:
        return "-"
    mean = fmt(c.mean)
    if bold:
        mean = f"**{mean}**"
    ep = f"; ep. ± {fmt(c.std_episodes)}" if episodes and c.std_episodes is not None else ""
    if c.n < 2 or c.ci is None:
        return f"{mean} (n={c.n}: no interval{ep})"
    return f"{mean} ± {fmt(c.std_seeds)} [{fmt(c.ci[0])}, {fmt(c.ci[1])}] (n={c.n}{ep})"


def cell_tex(c: Cell | None, bold: bool) -> str:
    if c is None:
        return "-"
    mean = fmt(c.mean)
    mean = rf"\mathbf{{{mean}}}" if bold else mean
    extra = rf"$n$={c.n}"
    if c.std_episodes is not None:
        extra += rf"; ep.\ $\pm$ {fmt(c.std_episodes)}"
    if c.n < 2 or c.ci is None:
        return rf"${mean}$ {{\scriptsize ({extra}: no interval)}}"
    return rf"${mean} \pm {fmt(c.std_seeds)}$ {{\scriptsize [{fmt(c.ci[0])}, {fmt(c.ci[1])}] ({extra})}}"


def caption(t: Table, grid: Grid, style: str = "ascii") -> str:
    parts = [t.title_tex if style == "tex" else t.title]
    esc = tex_escape if style == "tex" else (lambda x: x)
    if not t.show_group and len(grid.groups) == 1:
        parts.append(f"group {esc(grid.groups[0])}")
    if not t.show_d and len(grid.d_values) == 1:
        parts.append(f"d = {fmt_d(grid.d_values[0])}" if style != "tex" else f"$d = {fmt_d(grid.d_values[0])}$")
    threat = threat_caption(grid, style)
    if threat:
        parts.append(threat)
    return "; ".join(parts)


LEGEND = ("Cell: mean over seeds ± std across seeds (sample std of the per-seed values) [95% Student t interval "
          "of the mean, mean ± t(0.975, n-1) std / sqrt(n)] (n = number of seeds; n=1: no interval)")
LEGEND_TEST = "; ep. ± = std over all test episodes of all seeds (pooled)"


def table_md(t: Table, grid: Grid) -> str:
    head = _lead_labels(t, "md") + [md_method(m) for m in t.methods]
    cap = md_escape(caption(t, grid)).replace("chi\\*", "χ\\*")
    lines = [f"### {cap}", "",
             "| " + " | ".join(head) + " |", "|" + "|".join(["---"] * len(head)) + "|"]
    for rk, e, cells in t.rows:
        best = _best(cells)
        vals = _lead_values(t, rk, e, "md") + [cell_md(cells.get(m), m in best) for m in t.methods]
        lines.append("| " + " | ".join(vals) + " |")
    lines += ["", LEGEND + (LEGEND_TEST if t.test else "") + "; best mean per row in bold.", ""]
    return "\n".join(lines)


def table_tex(t: Table, grid: Grid) -> str:
    lead = _lead_labels(t, "tex")
    head = lead + [t.method_tex.get(m, tex_escape(m)) for m in t.methods]
    cap = caption(t, grid, "tex")
    cap += ". " + tex_escape(LEGEND + (LEGEND_TEST if t.test else "")).replace("±", r"$\pm$") + "."
    lines = [r"% generated by rma3c-ray report; needs \usepackage{booktabs,amsmath}",
             r"\begin{table}[ht]", rf"\caption{{{cap}}}", rf"\label{{tab:{t.name}}}", r"\centering",
             r"\resizebox{\textwidth}{!}{%",
             r"\begin{tabular}{" + "l" * len(lead) + "c" * len(t.methods) + "}", r"\toprule",
             " & ".join(head) + r" \\", r"\midrule"]
    for rk, e, cells in t.rows:
        best = _best(cells)
        vals = _lead_values(t, rk, e, "tex") + [cell_tex(cells.get(m), m in best) for m in t.methods]
        lines.append(" & ".join(vals) + r" \\")
    lines += [r"\bottomrule", r"\end{tabular}}", r"\end{table}", ""]
    return "\n".join(lines)


RESULTS_HEADER = ["group", "task", "d", "evaluation", "method", "n", "mean", "std_seeds", "std_episodes",
                  "ci95_low", "ci95_high", "episodes_total", "seeds", "values", "worst_over"] + THREAT_COLUMNS


def results_csv(grid: Grid) -> str:
    """Every cell, with its per-seed values (seed order) so its interval can be recomputed from this file."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(RESULTS_HEADER)
    for rk in grid.rows:
        for m in grid.methods:
            for e in grid.evaluations:
                c = grid.get(rk, m, e)
                if c is None:
                    continue
                w.writerow([rk[0], rk[1], fmt_d(rk[2]) if math.isfinite(rk[2]) else "", e, m, c.n, num(c.mean),
                            num(c.std_seeds), num(c.std_episodes), *ci_cells(c.ci),
                            "" if c.episodes_total is None else c.episodes_total,
                            ";".join(str(s) for s in c.seeds), ";".join(repr(float(v)) for v in c.values),
                            ";".join(c.tags) if c.tags else "", rk[3], rk[4]])
    return buf.getvalue()


# ------------------------------------------------------------------------------------ against a random policy

VS_RANDOM_NAME = "vs_random"
VS_RANDOM_EVALS = ("train", "none")  # did it learn at all: its training return and its clean test return
VS_RANDOM_HEADER = ["group", "task", "d", "evaluation", "method", "n", "mean", "se_seeds", "random_mean",
                    "random_se", "margin", "se_margin", "clearly_above"] + THREAT_COLUMNS


def vs_random_rows(grid: Grid, random: dict) -> list[dict]:
    """Every method's training and clean test return next to a uniformly random policy's on the same task.

    ``random``: {task: {"mean", "std", "episodes"}}. margin = mean over seeds - random mean; its standard error
    combines the seeds' (sample std / sqrt(n)) and the random reference's (episode std / sqrt(episodes)), so
    "clearly above" (margin > 2 standard errors) asks more than the seeds' spread alone. Needs 2+ seeds."""
    rows = []
    for rk in grid.rows:
        ref = random.get(rk[1])
        if not ref:
            continue
        r_se = ref["std"] / math.sqrt(ref["episodes"])
        for m in grid.methods:
            for e in VS_RANDOM_EVALS:
                c = grid.cells.get((rk, m, e))
                if c is None:
                    continue
                se = c.std_seeds / math.sqrt(c.n) if c.n >= 2 else math.nan
                margin = c.mean - ref["mean"]
                se_m = math.sqrt(se ** 2 + r_se ** 2) if math.isfinite(se) else math.nan
                rows.append({"group": rk[0], "task": rk[1], "d": rk[2], "perturb_scope": rk[3], "d_units": rk[4],
                             "evaluation": e, "method": m, "n": c.n,
                             "mean": c.mean, "se_seeds": se, "random_mean": ref["mean"], "random_se": r_se,
                             "margin": margin, "se_margin": se_m,
                             "clearly_above": bool(math.isfinite(se_m) and margin > 2 * se_m)})
    return rows


def vs_random_md(rows: list[dict]) -> str:
    if not rows:
        return ""
    threats = {(r["perturb_scope"], r["d_units"]) for r in rows}
    several = len(threats) > 1
    head = ["group", "task", "d"] + (["threat (scope/units)"] if several else []) + [
        "method", "evaluation", "n", "return", "random policy", "margin (± SE)", "clearly above random"]
    title = "## Compared with a uniformly random policy"
    if not several:
        scope, units = threats.pop()
        title += f" (threat model: perturb_scope {scope}, d_units {units})"
    lines = [title, "", "| " + " | ".join(head) + " |", "|" + "|".join(["---"] * len(head)) + "|"]
    for r in rows:
        verdict = "n/a (one seed)" if not math.isfinite(r["se_margin"]) else ("**yes**" if r["clearly_above"] else "no")
        lines.append("| " + " | ".join([
            md_escape(r["group"]), TASK_LABELS.get(r["task"], r["task"]), fmt_d(r["d"])]
            + ([md_escape(f"{r['perturb_scope']}/{r['d_units']}")] if several else []) + [md_method(r["method"]),
            EVAL_LABELS_MD[r["evaluation"]], str(r["n"]), fmt(r["mean"]), fmt(r["random_mean"]),
            f"{r['margin']:+.2f} ± {fmt(r['se_margin'])}", verdict]) + " |")
    lines += ["", "margin = mean over seeds - the random policy's mean; SE = sqrt(SE across seeds^2 + SE of the "
              "random reference^2); clearly above: margin > 2 SE.", ""]
    return "\n".join(lines)


def vs_random_csv(rows: list[dict]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(VS_RANDOM_HEADER)
    for r in rows:
        w.writerow([r["group"], r["task"], fmt_d(r["d"]), r["evaluation"], r["method"], r["n"], num(r["mean"]),
                    num(r["se_seeds"]), num(r["random_mean"]), num(r["random_se"]), num(r["margin"]),
                    num(r["se_margin"]), str(r["clearly_above"]).lower(), r["perturb_scope"], r["d_units"]])
    return buf.getvalue()
