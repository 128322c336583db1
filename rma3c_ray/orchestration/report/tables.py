"""Cells (per task x method statistics over seeds) and the paper-style tables in Markdown, CSV and LaTeX."""

from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass, field

from rma3c_ray.orchestration.report import stats
from rma3c_ray.orchestration.report.data import RMA3C, TEST_MODES, TRAIN_METRIC, Trial, method_label, method_sort_key

TASK_ORDER = ("cn", "cn4", "cn6", "et", "ka", "pd")
TASK_LABELS = {"cn": "CN", "cn4": "CN (4 agents)", "cn6": "CN (6 agents)", "et": "ET", "ka": "KA", "pd": "PD"}
EVALUATIONS = ("train",) + TEST_MODES
EVAL_LABELS = {"train": "train (last 1000 ep.)", "none": "clean", "noise": "N", "own": "own adversary",
               "noise_own": "N + own adversary", "chistar": "chi*", "noise_chistar": "N + chi*",
               "chistar_random": "random chi*", "best_response": "best response"}
EVAL_LABELS_MD = dict(EVAL_LABELS, chistar="χ\\*", noise_chistar="N + χ\\*", chistar_random="random χ\\*")
EVAL_LABELS_TEX = dict(EVAL_LABELS, noise=r"$\mathcal{N}$", chistar=r"$\chi^*$", noise_own=r"$\mathcal{N}$ + own adversary",
                       noise_chistar=r"$\mathcal{N}$ + $\chi^*$", chistar_random=r"random $\chi^*$")


@dataclass
class Cell:
    """One method's number on one table row, over its seeds."""
    evaluation: str
    method: str
    seeds: list
    values: list
    run_ids: list
    mean: float
    std_seeds: float
    n: int
    std_episodes: float | None = None  # pooled over all test episodes of all seeds (test cells only)
    ci: tuple | None = None  # bootstrap 95% interval of the mean over seeds
    episodes_total: int | None = None

    def as_dict(self) -> dict:
        return {"evaluation": self.evaluation, "method": self.method, "n": self.n, "mean": self.mean,
                "std_seeds": _nan_none(self.std_seeds), "std_episodes": _nan_none(self.std_episodes),
                "ci95": list(self.ci) if self.ci else None, "seeds": self.seeds, "values": self.values,
                "episodes_total": self.episodes_total, "run_ids": self.run_ids}


def _nan_none(x):
    return None if x is None or (isinstance(x, float) and not math.isfinite(x)) else x


RowKey = tuple  # (group, task, d)


def task_sort_key(task: str):
    return (TASK_ORDER.index(task) if task in TASK_ORDER else len(TASK_ORDER), task)


def row_sort_key(rk: RowKey):
    group, task, d = rk
    return (group, task_sort_key(task), d if math.isfinite(d) else math.inf)


def make_cell(trials: list[Trial], evaluation: str, method: str) -> Cell | None:
    """Statistics over the seeds of ``trials`` (one method, one row) for ``evaluation``; None without data."""
    seeds, values, run_ids, means, stds, counts = [], [], [], [], [], []
    for t in sorted(trials, key=lambda t: (t.seed, t.key)):
        if evaluation == "train":
            v = t.metrics.get(TRAIN_METRIC)
            if v is None or not math.isfinite(v):
                continue
        else:
            res = t.test(evaluation)
            if res is None:
                continue
            v = res["mean"]
            means.append(v)
            stds.append(res["std_episodes"] if res["std_episodes"] is not None else math.nan)
            ep, runs = res["episodes"], res["runs"]
            counts.append(ep * runs if ep is not None and runs is not None else math.nan)
        seeds.append(t.seed)
        values.append(v)
        run_ids.append(t.run_id)
    if not values:
        return None
    s = stats.seed_summary(values)
    cell = Cell(evaluation=evaluation, method=method, seeds=seeds, values=values, run_ids=run_ids,
                mean=s["mean"], std_seeds=s["std"], n=s["n"], ci=stats.bootstrap_mean_ci(values))
    if evaluation != "train":
        known = all(math.isfinite(c) and c > 0 for c in counts)
        cell.std_episodes = stats.pooled_std(means, stds, counts if known else None)
        cell.episodes_total = int(sum(counts)) if known else None
    return cell


@dataclass
class Grid:
    """All cells of the sweep: (group, task, d) x method x evaluation."""
    trials: list
    methods: list = field(default_factory=list)  # labels, table order
    method_tex: dict = field(default_factory=dict)
    rows: list = field(default_factory=list)  # row keys, sorted
    cells: dict = field(default_factory=dict)  # (row key, method, evaluation) -> Cell

    @classmethod
    def build(cls, trials: list[Trial]) -> "Grid":
        g = cls(trials=trials)
        by = {}
        info = {}
        for t in trials:
            by.setdefault(((t.group, t.task, t.d), t.method), []).append(t)
            info.setdefault(t.method, (method_sort_key(t.algo, t.train_mode), method_label(t.algo, t.train_mode,
                                                                                          "tex")))
        g.methods = sorted(info, key=lambda m: info[m][0])
        g.method_tex = {m: info[m][1] for m in g.methods}
        g.rows = sorted({rk for rk, _ in by}, key=row_sort_key)
        for (rk, m), ts in by.items():
            for e in EVALUATIONS:
                c = make_cell(ts, e, m)
                if c is not None:
                    g.cells[(rk, m, e)] = c
        return g

    def get(self, rk, method, evaluation) -> Cell | None:
        return self.cells.get((rk, method, evaluation))

    @property
    def groups(self) -> list:
        return sorted({rk[0] for rk in self.rows})

    @property
    def d_values(self) -> list:
        return sorted({rk[2] for rk in self.rows if math.isfinite(rk[2])})


# ------------------------------------------------------------------------------------------------ tables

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


TABLE_SPECS = (  # name, title, LaTeX title, evaluations, cn6 rows (True: only, False: none, None: all)
    ("table1_train", "Training: mean episode return of the last 1000 training episodes", None, ("train",), False),
    ("table2_test_noise", "Testing under random state perturbations N",
     r"Testing under random state perturbations $\mathcal{N}$", ("noise",), False),
    ("table3_test_chistar", "Testing under the well-trained RMA3C adversary chi*",
     r"Testing under the well-trained RMA3C adversary $\chi^*$", ("chistar",), False),
    ("table4_test_clean", "Testing without perturbation (clean)", None, ("none",), False),
    ("table5_cn6", "Cooperative navigation with 6 agents", None, EVALUATIONS, True),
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
        out.append(Table(name=name, title=title, title_tex=title_tex or _tex_escape(title), with_evaluation=len(evals) > 1,
                         test=any(e != "train" for e in evals), methods=methods, rows=rows,
                         show_group=show_group, show_d=show_d, method_tex=grid.method_tex))
    return out


def _fmt(x, digits=2) -> str:
    return "-" if x is None or not math.isfinite(x) else f"{x:.{digits}f}"


def _fmt_d(d: float) -> str:
    return f"{d:g}" if math.isfinite(d) else "-"


def _best(cells: dict) -> set:
    """Methods with the highest mean of the row (all of them on a tie; none with a single method)."""
    if len(cells) < 2:
        return set()
    top = max(c.mean for c in cells.values())
    return {m for m, c in cells.items() if c.mean == top}


def csv_header(t: Table) -> list[str]:
    head = ["group", "task", "d"] + (["evaluation"] if t.with_evaluation else [])
    for m in t.methods:
        head += [f"{m} mean", f"{m} std_seeds", f"{m} n"] + ([f"{m} std_episodes"] if t.test else [])
    return head


def _num(x) -> str:
    return "" if x is None or (isinstance(x, float) and not math.isfinite(x)) else repr(float(x))


def table_csv(t: Table) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(csv_header(t))
    for rk, e, cells in t.rows:
        row = [rk[0], rk[1], _fmt_d(rk[2]) if math.isfinite(rk[2]) else ""] + ([e] if t.with_evaluation else [])
        for m in t.methods:
            c = cells.get(m)
            if c is None:
                row += [""] * (4 if t.test else 3)
                continue
            row += [_num(c.mean), _num(c.std_seeds), str(c.n)]
            if t.test:
                row.append(_num(c.std_episodes) if c.evaluation != "train" else "")
        w.writerow(row)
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
    if t.with_evaluation:
        lab.append("test" if style != "tex" else "Evaluation")
    return lab


def _lead_values(t: Table, rk, e, style: str) -> list[str]:
    labels = {"md": EVAL_LABELS_MD, "tex": EVAL_LABELS_TEX}.get(style, EVAL_LABELS)
    v = []
    if t.show_group:
        v.append(_tex_escape(rk[0]) if style == "tex" else _md_escape(rk[0]))
    v.append(TASK_LABELS.get(rk[1], rk[1]))
    if t.show_d:
        v.append(_fmt_d(rk[2]))
    if t.with_evaluation:
        v.append(labels[e])
    return v


def _md_escape(s: str) -> str:
    return s.replace("|", "\\|").replace("*", "\\*").replace("_", "\\_")


_TEX = {"\\": r"\textbackslash{}", "&": r"\&", "%": r"\%", "$": r"\$", "#": r"\#", "_": r"\_", "{": r"\{",
        "}": r"\}", "~": r"\textasciitilde{}", "^": r"\textasciicircum{}"}


def _tex_escape(s: str) -> str:
    return "".join(_TEX.get(ch, ch) for ch in s)


def md_method(m: str) -> str:
    return _md_escape(m.replace("chi*", "χ*"))


def cell_md(c: Cell | None, bold: bool) -> str:
    if c is None:
        return "-"
    mean = _fmt(c.mean)
    if bold:
        mean = f"**{mean}**"
    std = _fmt(c.std_seeds) if c.n >= 2 else "n/a"
    s = f"{mean} ± {std} (n={c.n}"
    if c.std_episodes is not None:
        s += f"; ep. ± {_fmt(c.std_episodes)}"
    return s + ")"


def cell_tex(c: Cell | None, bold: bool) -> str:
    if c is None:
        return "-"
    mean = _fmt(c.mean)
    mean = rf"\mathbf{{{mean}}}" if bold else mean
    std = _fmt(c.std_seeds) if c.n >= 2 else r"\text{n/a}"
    extra = rf"$n$={c.n}"
    if c.std_episodes is not None:
        extra += rf"; ep.\ $\pm$ {_fmt(c.std_episodes)}"
    return rf"${mean} \pm {std}$ {{\scriptsize ({extra})}}"


def caption(t: Table, grid: Grid, style: str = "ascii") -> str:
    parts = [t.title_tex if style == "tex" else t.title]
    esc = _tex_escape if style == "tex" else (lambda x: x)
    if not t.show_group and len(grid.groups) == 1:
        parts.append(f"group {esc(grid.groups[0])}")
    if not t.show_d and len(grid.d_values) == 1:
        parts.append(f"d = {_fmt_d(grid.d_values[0])}" if style != "tex" else f"$d = {_fmt_d(grid.d_values[0])}$")
    return "; ".join(parts)


LEGEND = ("Cell: mean over seeds ± std across seeds (sample std of the per-seed values, n/a with one seed), "
          "n = number of seeds")
LEGEND_TEST = "; ep. ± = std over all test episodes of all seeds (pooled)"


def table_md(t: Table, grid: Grid) -> str:
    head = _lead_labels(t, "md") + [md_method(m) for m in t.methods]
    cap = _md_escape(caption(t, grid)).replace("chi\\*", "χ\\*")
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
    head = lead + [t.method_tex.get(m, _tex_escape(m)) for m in t.methods]
    cap = caption(t, grid, "tex")
    cap += ". " + _tex_escape(LEGEND + (LEGEND_TEST if t.test else "")).replace("±", r"$\pm$") + "."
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


# ------------------------------------------------------------------------------------------------ stats

STATS_HEADER = ["group", "task", "d", "evaluation", "baseline", "rma3c_mean", "rma3c_n", "rma3c_ci95_low",
                "rma3c_ci95_high", "baseline_mean", "baseline_n", "baseline_ci95_low", "baseline_ci95_high",
                "improvement_pct", "p_improvement", "p_improvement_ci95_low", "p_improvement_ci95_high"]


def build_stats(grid: Grid) -> list[dict]:
    """RMA3C against every other method on every row and evaluation where both have data."""
    out = []
    for rk in grid.rows:
        for e in EVALUATIONS:
            r = grid.get(rk, RMA3C, e)
            if r is None:
                continue
            for m in grid.methods:
                b = grid.get(rk, m, e)
                if m == RMA3C or b is None:
                    continue
                pci = stats.bootstrap_prob_improvement_ci(r.values, b.values)
                out.append({
                    "group": rk[0], "task": rk[1], "d": rk[2], "evaluation": e, "baseline": m,
                    "rma3c_mean": r.mean, "rma3c_n": r.n, "rma3c_ci95": r.ci,
                    "baseline_mean": b.mean, "baseline_n": b.n, "baseline_ci95": b.ci,
                    "improvement_pct": stats.relative_improvement(r.mean, b.mean),
                    "p_improvement": stats.prob_improvement(r.values, b.values), "p_improvement_ci95": pci,
                })
    return out


def _ci_cells(ci) -> list[str]:
    return ["n/a", "n/a"] if ci is None else [repr(float(ci[0])), repr(float(ci[1]))]


def stats_csv(rows: list[dict]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(STATS_HEADER)
    for s in rows:
        w.writerow([s["group"], s["task"], _fmt_d(s["d"]) if math.isfinite(s["d"]) else "", s["evaluation"],
                    s["baseline"], _num(s["rma3c_mean"]), s["rma3c_n"], *_ci_cells(s["rma3c_ci95"]),
                    _num(s["baseline_mean"]), s["baseline_n"], *_ci_cells(s["baseline_ci95"]),
                    _num(s["improvement_pct"]), _num(s["p_improvement"]), *_ci_cells(s["p_improvement_ci95"])])
    return buf.getvalue()


def _ci_text(ci, digits=2) -> str:
    return "n/a" if ci is None else f"[{_fmt(ci[0], digits)}, {_fmt(ci[1], digits)}]"


STATS_LEGEND = ("improvement = (R_RMA3C - R_baseline) / |R_baseline| x 100 on the means over seeds; "
                "CI = 95% percentile bootstrap over seeds (scipy.stats.bootstrap, 9999 resamples, fixed seed; "
                "n/a with fewer than 2 seeds); P(RMA3C > baseline) = share of seed pairs where RMA3C's value "
                "is higher, ties 1/2 (Mann-Whitney U / (n m)), CI by resampling both sides' seeds.")


STATS_LEGEND_TEX = (r"improvement $= (R_\text{RMA3C} - R_\text{baseline}) / |R_\text{baseline}| \times 100$ on "
                    r"the means over seeds; CI = 95\% percentile bootstrap over seeds (9999 resamples, fixed seed; "
                    r"n/a with fewer than 2 seeds); $P(\text{RMA3C} > \text{baseline})$ = share of seed pairs "
                    r"where RMA3C's value is higher, ties $1/2$ ($U / (nm)$ of Mann-Whitney), CI by resampling "
                    r"both sides' seeds.")
SMALL_N_NOTE = ("with few seeds (fewer than about 5) percentile-bootstrap intervals are too narrow and P(improvement) "
                "can only take a few values: read them as descriptive, not as tests")


def _ci_tex(ci) -> str:
    return r"	ext{n/a}" if ci is None else f"[{_fmt(ci[0])}, {_fmt(ci[1])}]"


def _stats_lead(grid: Grid, s: dict, style: str) -> list[str]:
    labels = {"md": EVAL_LABELS_MD, "tex": EVAL_LABELS_TEX}[style]
    esc = _md_escape if style == "md" else _tex_escape
    v = [esc(s["group"])] if len(grid.groups) > 1 else []
    v.append(TASK_LABELS.get(s["task"], s["task"]))
    if len(grid.d_values) > 1:
        v.append(_fmt_d(s["d"]))
    v.append(labels[s["evaluation"]])
    v.append(md_method(s["baseline"]) if style == "md" else grid.method_tex.get(s["baseline"], esc(s["baseline"])))
    return v


def _stats_lead_head(grid: Grid) -> list[str]:
    return (["group"] if len(grid.groups) > 1 else []) + ["task"] + (["d"] if len(grid.d_values) > 1 else []) + [
        "evaluation", "baseline"]


def stats_md(rows: list[dict], grid: Grid) -> str:
    head = _stats_lead_head(grid) + ["RMA3C mean [95% CI] (n)", "baseline mean [95% CI] (n)", "improvement %",
                                     "P(RMA3C > baseline) [95% CI]"]
    lines = ["### RMA3C against each baseline", "", "| " + " | ".join(head) + " |",
             "|" + "|".join(["---"] * len(head)) + "|"]
    for s in rows:
        vals = _stats_lead(grid, s, "md") + [
            f"{_fmt(s['rma3c_mean'])} {_ci_text(s['rma3c_ci95'])} ({s['rma3c_n']})",
            f"{_fmt(s['baseline_mean'])} {_ci_text(s['baseline_ci95'])} ({s['baseline_n']})",
            _fmt(s["improvement_pct"]),
            f"{_fmt(s['p_improvement'])} {_ci_text(s['p_improvement_ci95'])}"]
        lines.append("| " + " | ".join(vals) + " |")
    lines += ["", STATS_LEGEND, ""]
    return "\n".join(lines)


def stats_tex(rows: list[dict], grid: Grid) -> str:
    lead = [h if h != "d" else "$d$" for h in _stats_lead_head(grid)]
    head = lead + ["RMA3C", "baseline", r"impr.\ (\%)", r"$P(\text{RMA3C} > \text{baseline})$"]
    legend = STATS_LEGEND_TEX
    lines = [r"% generated by rma3c-ray report; needs \usepackage{booktabs,amsmath}",
             r"\begin{table}[ht]", rf"\caption{{RMA3C against each baseline. {legend}}}", r"\label{tab:stats}",
             r"\centering", r"\resizebox{\textwidth}{!}{%",
             r"\begin{tabular}{" + "l" * len(lead) + "cccc}", r"\toprule", " & ".join(head) + r" \\", r"\midrule"]
    for s in rows:
        vals = _stats_lead(grid, s, "tex") + [
            f"${_fmt(s['rma3c_mean'])}$ ${_ci_tex(s['rma3c_ci95'])}$ ({s['rma3c_n']})",
            f"${_fmt(s['baseline_mean'])}$ ${_ci_tex(s['baseline_ci95'])}$ ({s['baseline_n']})",
            f"${_fmt(s['improvement_pct'])}$",
            f"${_fmt(s['p_improvement'])}$ ${_ci_tex(s['p_improvement_ci95'])}$"]
        lines.append(" & ".join(vals) + r" \\")
    lines += [r"\bottomrule", r"\end{tabular}}", r"\end{table}", ""]
    return "\n".join(lines)


# ------------------------------------------------------------------------------------------------ robustness

ROBUSTNESS_NAME = "table7_robustness"


def robustness_rows(grid: Grid) -> tuple[list, list]:
    """The robustness table, one row per (group, task, d, method), one column per test evaluation, as issue #14's
    evidence (and the authors' Tables 1-2) lays it out: clean, N, own adversary, N + own, chi*, N + chi*, random
    chi*, best response. Returns (evaluations with data, [(row key, method, {evaluation: Cell})]); empty without
    an own-adversary or best-response result (then the per-evaluation tables say it all)."""
    if not any(k[2] in ("own", "noise_own", "best_response", "chistar_random") for k in grid.cells):
        return [], []
    evals = [e for e in TEST_MODES if any(k[2] == e for k in grid.cells)]
    rows = []
    for rk in grid.rows:
        for m in grid.methods:
            cells = {e: grid.get(rk, m, e) for e in evals if grid.get(rk, m, e) is not None}
            if cells:
                rows.append((rk, m, cells))
    return evals, rows


def robustness_md(grid: Grid) -> str:
    evals, rows = robustness_rows(grid)
    if not rows:
        return ""
    head = ["group", "task", "d", "method"] + [EVAL_LABELS_MD[e] for e in evals]
    lines = ["### Robustness: every test of every method (one row each; RMA3C's own adversary in its own columns)",
             "", "| " + " | ".join(head) + " |", "|" + "|".join(["---"] * len(head)) + "|"]
    for rk, m, cells in rows:
        vals = [_md_escape(rk[0]), TASK_LABELS.get(rk[1], rk[1]), _fmt_d(rk[2]), md_method(m)]
        lines.append("| " + " | ".join(vals + [cell_md(cells.get(e), False) for e in evals]) + " |")
    lines += ["", LEGEND + LEGEND_TEST + ".", ""]
    return "\n".join(lines)


def robustness_csv(grid: Grid) -> str:
    evals, rows = robustness_rows(grid)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["group", "task", "d", "method"] + [f"{e} {f}" for e in evals for f in ("mean", "std_seeds", "n",
                                                                                      "ci95_low", "ci95_high")])
    for rk, m, cells in rows:
        row = [rk[0], rk[1], _fmt_d(rk[2]), m]
        for e in evals:
            c = cells.get(e)
            row += ["", "", "", "", ""] if c is None else [_num(c.mean), _num(c.std_seeds), str(c.n), *_ci_cells(c.ci)]
        w.writerow(row)
    return buf.getvalue()


# ------------------------------------------------------------------------------------------------ long form

RESULTS_HEADER = ["group", "task", "d", "evaluation", "method", "n", "mean", "std_seeds", "std_episodes",
                  "ci95_low", "ci95_high", "episodes_total", "seeds"]


def results_csv(grid: Grid) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(RESULTS_HEADER)
    for rk in grid.rows:
        for m in grid.methods:
            for e in EVALUATIONS:
                c = grid.get(rk, m, e)
                if c is None:
                    continue
                w.writerow([rk[0], rk[1], _fmt_d(rk[2]) if math.isfinite(rk[2]) else "", e, m, c.n, _num(c.mean),
                            _num(c.std_seeds), _num(c.std_episodes), *_ci_cells(c.ci),
                            "" if c.episodes_total is None else c.episodes_total,
                            ";".join(str(s) for s in c.seeds)])
    return buf.getvalue()


# ------------------------------------------------------------------------------------ against a random policy

VS_RANDOM_NAME = "vs_random"
VS_RANDOM_EVALS = ("train", "none")  # did it learn at all: its training return and its clean test return
VS_RANDOM_HEADER = ["group", "task", "d", "evaluation", "method", "n", "mean", "se_seeds", "random_mean",
                    "random_se", "margin", "se_margin", "clearly_above"]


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
                rows.append({"group": rk[0], "task": rk[1], "d": rk[2], "evaluation": e, "method": m, "n": c.n,
                             "mean": c.mean, "se_seeds": se, "random_mean": ref["mean"], "random_se": r_se,
                             "margin": margin, "se_margin": se_m,
                             "clearly_above": bool(math.isfinite(se_m) and margin > 2 * se_m)})
    return rows


def vs_random_md(rows: list[dict]) -> str:
    if not rows:
        return ""
    head = ["group", "task", "d", "method", "evaluation", "n", "return", "random policy", "margin (± SE)",
            "clearly above random"]
    lines = ["## Compared with a uniformly random policy", "",
             "| " + " | ".join(head) + " |", "|" + "|".join(["---"] * len(head)) + "|"]
    for r in rows:
        verdict = "n/a (one seed)" if not math.isfinite(r["se_margin"]) else ("**yes**" if r["clearly_above"] else "no")
        lines.append("| " + " | ".join([
            _md_escape(r["group"]), TASK_LABELS.get(r["task"], r["task"]), _fmt_d(r["d"]), md_method(r["method"]),
            EVAL_LABELS_MD[r["evaluation"]], str(r["n"]), _fmt(r["mean"]), _fmt(r["random_mean"]),
            f"{r['margin']:+.2f} ± {_fmt(r['se_margin'])}", verdict]) + " |")
    lines += ["", "margin = mean over seeds - the random policy's mean; SE = sqrt(SE across seeds^2 + SE of the "
              "random reference^2); clearly above: margin > 2 SE.", ""]
    return "\n".join(lines)


def vs_random_csv(rows: list[dict]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(VS_RANDOM_HEADER)
    for r in rows:
        w.writerow([r["group"], r["task"], _fmt_d(r["d"]), r["evaluation"], r["method"], r["n"], _num(r["mean"]),
                    _num(r["se_seeds"]), _num(r["random_mean"]), _num(r["random_se"]), _num(r["margin"]),
                    _num(r["se_margin"]), str(r["clearly_above"]).lower()])
    return buf.getvalue()
