"""Cells (per task x method statistics over seeds) and the paper-style tables in Markdown, CSV and LaTeX."""

from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass, field

from rma3c_ray.orchestration.report import stats
from rma3c_ray.orchestration.report.data import (CLEAN, RMA3C, TRAIN_METRIC, WORST, Trial, method_label,
                                                 method_sort_key, order_tags)

TASK_ORDER = ("cn", "cn4", "cn6", "et", "ka", "pd")
TASK_LABELS = {"cn": "CN", "cn4": "CN (4 agents)", "cn6": "CN (6 agents)", "et": "ET", "ka": "KA", "pd": "PD"}
EVAL_LABELS = {"train": "train (last 1000 ep.)", "none": "clean", "noise": "N", "own": "own adversary",
               "noise_own": "N + own adversary", "chistar": "chi*", "noise_chistar": "N + chi*",
               "chistar_random": "random chi*", "best_response": "best response", "mad": "MAD (PGD on KL)",
               "critic": "critic PGD", "random_vertex": "random vertex", WORST: "worst case"}
EVAL_LABELS_MD = dict(EVAL_LABELS, chistar="χ\\*", noise_chistar="N + χ\\*", chistar_random="random χ\\*")
EVAL_LABELS_TEX = dict(EVAL_LABELS, noise=r"$\mathcal{N}$", chistar=r"$\chi^*$", noise_own=r"$\mathcal{N}$ + own adversary",
                       noise_chistar=r"$\mathcal{N}$ + $\chi^*$", chistar_random=r"random $\chi^*$")
REFERENCE_METHOD = "MADDPG"  # P of the mixture: the clean-trained MADDPG of the same task, d and threat model
THREAT_COLUMNS = ["perturb_scope", "d_units"]  # last in every CSV (readers go by name)


def eval_label(e: str, style: str = "ascii") -> str:
    """A test tag's column label; a tag without one (a new attack) is shown by its name."""
    labels = {"md": EVAL_LABELS_MD, "tex": EVAL_LABELS_TEX}.get(style, EVAL_LABELS)
    if e in labels:
        return labels[e]
    name = e.replace("_", " ")
    return _md_escape(name) if style == "md" else _tex_escape(name) if style == "tex" else name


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
    ci: tuple | None = None  # Student-t 95% interval of the mean over seeds (None with one seed)
    episodes_total: int | None = None
    tags: list | None = None  # the worst case: the attack tags its minimum ran over (union over seeds)
    tags_differ: bool = False  # ... and whether the seeds had different sets of them

    def as_dict(self) -> dict:
        return {"evaluation": self.evaluation, "method": self.method, "n": self.n, "mean": self.mean,
                "std_seeds": _nan_none(self.std_seeds), "std_episodes": _nan_none(self.std_episodes),
                "ci95": list(self.ci) if self.ci else None, "ci95_method": "student t", "seeds": self.seeds,
                "values": self.values, "episodes_total": self.episodes_total, "run_ids": self.run_ids,
                **({"worst_over": self.tags, "worst_over_differs": self.tags_differ} if self.tags else {})}


def _nan_none(x):
    return None if x is None or (isinstance(x, float) and not math.isfinite(x)) else x


RowKey = tuple  # (group, task, d, perturb_scope, d_units): Trial.row_key


def task_sort_key(task: str):
    return (TASK_ORDER.index(task) if task in TASK_ORDER else len(TASK_ORDER), task)


def row_sort_key(rk: RowKey):
    group, task, d = rk[:3]
    return (group, task_sort_key(task), d if math.isfinite(d) else math.inf, rk[3:])


def setting_key(rk: RowKey) -> tuple:
    """(task, d, perturb_scope, d_units): rows of different groups that face the same threat on the same task."""
    return (rk[1], _d_key(rk[2]), rk[3], rk[4])


def _d_key(d: float):
    return d if math.isfinite(d) else None


def make_cell(trials: list[Trial], evaluation: str, method: str) -> Cell | None:
    """Statistics over the seeds of ``trials`` (one method, one row) for ``evaluation``; None without data."""
    seeds, values, run_ids, means, stds, counts, tag_sets = [], [], [], [], [], [], []
    for t in sorted(trials, key=lambda t: (t.seed, t.key)):
        if evaluation == "train":
            v = t.metrics.get(TRAIN_METRIC)
            if v is None or not math.isfinite(v):
                continue
        elif evaluation == WORST:
            w = t.worst()
            if w is None:
                continue
            v, tags = w
            tag_sets.append(tuple(tags))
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
                mean=s["mean"], std_seeds=s["std"], n=s["n"], ci=stats.t_interval(values))
    if evaluation == WORST:
        cell.tags = order_tags({t for ts in tag_sets for t in ts})
        cell.tags_differ = len(set(tag_sets)) > 1
    elif evaluation != "train":
        known = all(math.isfinite(c) and c > 0 for c in counts)
        cell.std_episodes = stats.pooled_std(means, stds, counts if known else None)
        cell.episodes_total = int(sum(counts)) if known else None
    return cell


@dataclass
class Grid:
    """All cells of the sweep: (group, task, d, perturb_scope, d_units) x method x evaluation."""
    trials: list
    methods: list = field(default_factory=list)  # labels, table order
    method_tex: dict = field(default_factory=dict)
    rows: list = field(default_factory=list)  # row keys, sorted
    cells: dict = field(default_factory=dict)  # (row key, method, evaluation) -> Cell
    test_tags: list = field(default_factory=list)  # every test tag of the trials, table order
    evaluations: list = field(default_factory=list)  # "train", the test tags, "worst" (with an attack test)

    @classmethod
    def build(cls, trials: list[Trial]) -> "Grid":
        g = cls(trials=trials)
        by = {}
        info = {}
        for t in trials:
            by.setdefault((t.row_key, t.method), []).append(t)
            info.setdefault(t.method, (method_sort_key(t.algo, t.train_mode), method_label(t.algo, t.train_mode,
                                                                                          "tex")))
        g.methods = sorted(info, key=lambda m: info[m][0])
        g.method_tex = {m: info[m][1] for m in g.methods}
        g.rows = sorted({rk for rk, _ in by}, key=row_sort_key)
        g.test_tags = order_tags({tag for t in trials for tag in t.test_tags()})
        g.evaluations = ["train"] + g.test_tags + ([WORST] if any(tag != CLEAN for tag in g.test_tags) else [])
        for (rk, m), ts in by.items():
            for e in g.evaluations:
                c = make_cell(ts, e, m)
                if c is not None:
                    g.cells[(rk, m, e)] = c
        return g

    def get(self, rk, method, evaluation) -> Cell | None:
        return self.cells.get((rk, method, evaluation))

    def trials_of(self, rk, method) -> list:
        return [t for t in self.trials if t.row_key == rk and t.method == method]

    @property
    def groups(self) -> list:
        return sorted({rk[0] for rk in self.rows})

    @property
    def d_values(self) -> list:
        return sorted({rk[2] for rk in self.rows if math.isfinite(rk[2])})

    @property
    def threat_models(self) -> list:
        return sorted({rk[3:5] for rk in self.rows})

    @property
    def show_threat(self) -> bool:
        return len(self.threat_models) > 1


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
        out.append(Table(name=name, title=title, title_tex=title_tex or _tex_escape(title), with_evaluation=len(evals) > 1,
                         test=any(e != "train" for e in evals), methods=methods, rows=rows,
                         show_group=show_group, show_d=show_d, method_tex=grid.method_tex,
                         show_threat=grid.show_threat))
    return out


def _fmt(x, digits=2) -> str:
    return "-" if x is None or not math.isfinite(x) else f"{x:.{digits}f}"


def _fmt_d(d: float) -> str:
    return f"{d:g}" if math.isfinite(d) else "-"


def threat_label(rk: RowKey) -> str:
    """"scope/units", e.g. "all/abs" (the paper's threat model) or "informative/std"."""
    return f"{rk[3]}/{rk[4]}"


def threat_caption(grid: Grid, style: str = "ascii") -> str | None:
    """The one threat model of every row, for a caption (None when rows differ: then it is a column)."""
    if grid.show_threat or not grid.threat_models:
        return None
    scope, units = grid.threat_models[0]
    text = f"threat model: perturb_scope {scope}, d_units {units}"
    return _tex_escape(text) if style == "tex" else text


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


def _num(x) -> str:
    return "" if x is None or (isinstance(x, float) and not math.isfinite(x)) else repr(float(x))


def _ci_nums(ci) -> list[str]:
    return ["", ""] if ci is None else [repr(float(ci[0])), repr(float(ci[1]))]


def table_csv(t: Table) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(csv_header(t))
    for rk, e, cells in t.rows:
        row = [rk[0], rk[1], _fmt_d(rk[2]) if math.isfinite(rk[2]) else ""] + ([e] if t.with_evaluation else [])
        for m in t.methods:
            c = cells.get(m)
            if c is None:
                row += [""] * (6 if t.test else 5)
                continue
            row += [_num(c.mean), _num(c.std_seeds), str(c.n), *_ci_nums(c.ci)]
            if t.test:
                row.append(_num(c.std_episodes) if c.evaluation != "train" else "")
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
        v.append(_tex_escape(rk[0]) if style == "tex" else _md_escape(rk[0]))
    v.append(TASK_LABELS.get(rk[1], rk[1]))
    if t.show_d:
        v.append(_fmt_d(rk[2]))
    if t.show_threat:
        v.append(_tex_escape(threat_label(rk)) if style == "tex" else _md_escape(threat_label(rk)))
    if t.with_evaluation:
        v.append(eval_label(e, style))
    return v


def _md_escape(s: str) -> str:
    return s.replace("|", "\\|").replace("*", "\\*").replace("_", "\\_")


_TEX = {"\\": r"\textbackslash{}", "&": r"\&", "%": r"\%", "$": r"\$", "#": r"\#", "_": r"\_", "{": r"\{",
        "}": r"\}", "~": r"\textasciitilde{}", "^": r"\textasciicircum{}"}


def _tex_escape(s: str) -> str:
    return "".join(_TEX.get(ch, ch) for ch in s)


def md_method(m: str) -> str:
    return _md_escape(m.replace("chi*", "χ*"))


def cell_md(c: Cell | None, bold: bool, episodes: bool = True) -> str:
    """"mean ± std [t interval] (n=N; ep. ± s)"; one seed: "mean (n=1: no interval)"."""
    if c is None:
        return "-"
    mean = _fmt(c.mean)
    if bold:
        mean = f"**{mean}**"
    ep = f"; ep. ± {_fmt(c.std_episodes)}" if episodes and c.std_episodes is not None else ""
    if c.n < 2 or c.ci is None:
        return f"{mean} (n={c.n}: no interval{ep})"
    return f"{mean} ± {_fmt(c.std_seeds)} [{_fmt(c.ci[0])}, {_fmt(c.ci[1])}] (n={c.n}{ep})"


def cell_tex(c: Cell | None, bold: bool) -> str:
    if c is None:
        return "-"
    mean = _fmt(c.mean)
    mean = rf"\mathbf{{{mean}}}" if bold else mean
    extra = rf"$n$={c.n}"
    if c.std_episodes is not None:
        extra += rf"; ep.\ $\pm$ {_fmt(c.std_episodes)}"
    if c.n < 2 or c.ci is None:
        return rf"${mean}$ {{\scriptsize ({extra}: no interval)}}"
    return rf"${mean} \pm {_fmt(c.std_seeds)}$ {{\scriptsize [{_fmt(c.ci[0])}, {_fmt(c.ci[1])}] ({extra})}}"


def caption(t: Table, grid: Grid, style: str = "ascii") -> str:
    parts = [t.title_tex if style == "tex" else t.title]
    esc = _tex_escape if style == "tex" else (lambda x: x)
    if not t.show_group and len(grid.groups) == 1:
        parts.append(f"group {esc(grid.groups[0])}")
    if not t.show_d and len(grid.d_values) == 1:
        parts.append(f"d = {_fmt_d(grid.d_values[0])}" if style != "tex" else f"$d = {_fmt_d(grid.d_values[0])}$")
    threat = threat_caption(grid, style)
    if threat:
        parts.append(threat)
    return "; ".join(parts)


LEGEND = ("Cell: mean over seeds ± std across seeds (sample std of the per-seed values) [95% Student t interval "
          "of the mean, mean ± t(0.975, n-1) std / sqrt(n)] (n = number of seeds; n=1: no interval)")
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


def _ci_cells(ci) -> list[str]:
    return ["n/a", "n/a"] if ci is None else [repr(float(ci[0])), repr(float(ci[1]))]


def stats_csv(rows: list[dict]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(STATS_HEADER)
    for s in rows:
        w.writerow([s["group"], s["task"], _fmt_d(s["d"]) if math.isfinite(s["d"]) else "", s["evaluation"],
                    s["baseline"], s["baseline_group"], _num(s["rma3c_mean"]), s["rma3c_n"], *_ci_cells(s["rma3c_ci95"]),
                    _num(s["baseline_mean"]), s["baseline_n"], *_ci_cells(s["baseline_ci95"]),
                    _num(s["diff"]), *_ci_cells(s["diff_ci95"]), _num(s["welch_df"]), _num(s["welch_p"]),
                    _num(s["permutation_p"]), s["permutation_method"],
                    _num(s["improvement_pct"]), _num(s["p_improvement"]), *_ci_cells(s["p_improvement_ci95"]),
                    s["perturb_scope"], s["d_units"]])
    return buf.getvalue()


def _ci_text(ci, digits=2) -> str:
    return "n/a" if ci is None else f"[{_fmt(ci[0], digits)}, {_fmt(ci[1], digits)}]"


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
    return r"\text{n/a}" if ci is None else f"[{_fmt(ci[0])}, {_fmt(ci[1])}]"


def _baseline_name(s: dict, style: str, grid: Grid) -> str:
    name = md_method(s["baseline"]) if style == "md" else grid.method_tex.get(s["baseline"], _tex_escape(s["baseline"]))
    if s["baseline_group"] != s["group"]:
        name += f" [{_md_escape(s['baseline_group']) if style == 'md' else _tex_escape(s['baseline_group'])}]"
    return name


def _stats_lead(grid: Grid, s: dict, style: str) -> list[str]:
    esc = _md_escape if style == "md" else _tex_escape
    v = [esc(s["group"])] if len(grid.groups) > 1 else []
    v.append(TASK_LABELS.get(s["task"], s["task"]))
    if len(grid.d_values) > 1:
        v.append(_fmt_d(s["d"]))
    if grid.show_threat:
        v.append(esc(f"{s['perturb_scope']}/{s['d_units']}"))
    v.append(eval_label(s["evaluation"], style))
    v.append(_baseline_name(s, style, grid))
    return v


def _stats_lead_head(grid: Grid) -> list[str]:
    return (["group"] if len(grid.groups) > 1 else []) + ["task"] + (["d"] if len(grid.d_values) > 1 else []) + (
        ["threat (scope/units)"] if grid.show_threat else []) + ["evaluation", "baseline"]


def _mean_ci_n(mean, ci, n) -> str:
    return f"{_fmt(mean)} {_ci_text(ci)} ({n})" if ci is not None else f"{_fmt(mean)} (n={n}: no interval)"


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
        diff = f"{s['diff']:+.2f}" + (f" {_ci_text(s['diff_ci95'])} ({_fmt(s['welch_df'], 1)})"
                                      if s["diff_ci95"] is not None else " (n/a)")
        vals = _stats_lead(grid, s, "md") + [
            _mean_ci_n(s["rma3c_mean"], s["rma3c_ci95"], s["rma3c_n"]),
            _mean_ci_n(s["baseline_mean"], s["baseline_ci95"], s["baseline_n"]),
            diff, _p_text(s["permutation_p"]), _fmt(s["improvement_pct"]),
            f"{_fmt(s['p_improvement'])} {_ci_text(s['p_improvement_ci95'])}"]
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
            f"${_fmt(s['rma3c_mean'])}$ ${_ci_tex(s['rma3c_ci95'])}$ ({s['rma3c_n']})",
            f"${_fmt(s['baseline_mean'])}$ ${_ci_tex(s['baseline_ci95'])}$ ({s['baseline_n']})",
            f"${s['diff']:+.2f}$ ${_ci_tex(s['diff_ci95'])}$",
            f"${_p_text(s['permutation_p'])}$",
            f"${_fmt(s['improvement_pct'])}$",
            f"${_fmt(s['p_improvement'])}$ ${_ci_tex(s['p_improvement_ci95'])}$"]
        lines.append(" & ".join(vals) + r" \\")
    lines += [r"\bottomrule", r"\end{tabular}}", r"\end{table}", ""]
    return "\n".join(lines)


# ------------------------------------------------------------------------------------------------ robustness

ROBUSTNESS_NAME = "table7_robustness"


def robustness_rows(grid: Grid) -> tuple[list, list]:
    """The robustness table, one row per (group, task, d, threat model, method), one column per test tag (clean,
    N, own adversary, N + own, chi*, N + chi*, random chi*, the attacks of the suite, best response: whatever
    the trials have) and the worst case, as issue #14's evidence (and the authors' Tables 1-2) lays it out.
    Returns (evaluations with data, [(row key, method, {evaluation: Cell})]); empty without a clean test and an
    attack (then the per-evaluation tables say it all)."""
    if CLEAN not in grid.test_tags or not any(t != CLEAN for t in grid.test_tags):
        return [], []
    evals = [e for e in grid.test_tags + [WORST] if any(k[2] == e for k in grid.cells)]
    rows = []
    for rk in grid.rows:
        for m in grid.methods:
            cells = {e: grid.get(rk, m, e) for e in evals if grid.get(rk, m, e) is not None}
            if cells:
                rows.append((rk, m, cells))
    return evals, rows


def _seed_pairs(grid: Grid, rk, method) -> tuple[list, list]:
    """Per seed (clean, worst case), for the seeds that have both."""
    clean, worst = [], []
    for t in sorted(grid.trials_of(rk, method), key=lambda t: (t.seed, t.key)):
        c, w = t.test(CLEAN), t.worst()
        if c is not None and w is not None:
            clean.append(c["mean"])
            worst.append(w[0])
    return clean, worst


def mixture_reference(grid: Grid, rk) -> tuple | None | str:
    """The row whose clean-trained MADDPG is P of the mixture for row ``rk``: its own row if it has one, else the
    one row of another group on the same task, d and threat model that has; a reason (str) when several."""
    if _seed_pairs(grid, rk, REFERENCE_METHOD)[0]:
        return rk
    cands = [r for r in grid.rows if r != rk and setting_key(r) == setting_key(rk)
             and _seed_pairs(grid, r, REFERENCE_METHOD)[0]]
    if len(cands) > 1:
        return f"several {REFERENCE_METHOD} rows ({', '.join(r[0] for r in cands)})"
    return cands[0] if cands else None


def margins(grid: Grid, still: dict | None) -> dict:
    """{(row key, method): margin over the MADDPG / stand-still mixture} (``stats.mixture_margin``'s dict plus
    "reference": the group of P, or "why": the reason there is none). ``still``: {task: {"mean", "std",
    "episodes"}} of the stand-still team; empty without it."""
    out = {}
    if not still:
        return out
    _, rows = robustness_rows(grid)
    for rk, m, _cells in rows:
        ref = still.get(rk[1])
        if not ref:
            continue
        pref = mixture_reference(grid, rk)
        clean_m, worst_m = _seed_pairs(grid, rk, m)
        if isinstance(pref, str) or pref is None:
            out[(rk, m)] = {"margin": None, "why": pref or f"no clean-trained {REFERENCE_METHOD} on this task, d and "
                                                            "threat model"}
            continue
        if pref == rk and m == REFERENCE_METHOD:
            out[(rk, m)] = {"margin": None, "why": "P of the mixture", "reference": rk[0]}
            continue
        if not clean_m:
            out[(rk, m)] = {"margin": None, "why": "no seed with both a clean test and an attack"}
            continue
        clean_p, worst_p = _seed_pairs(grid, pref, REFERENCE_METHOD)
        episodes = ref["episodes"]
        r = stats.mixture_margin(clean_m, worst_m, clean_p, worst_p, ref["mean"],
                                 still_se=ref["std"] / math.sqrt(episodes), still_df=episodes - 1)
        out[(rk, m)] = dict(r, reference=pref[0])
    return out


MARGIN_CASES = {"segment": "", "above_p": "clean above MADDPG's: vs its worst case; ",
                "below_still": "clean below standing still: vs S; ",
                "no_segment": "no segment: MADDPG clean <= standing still"}


def margin_md(r: dict | None) -> str:
    if r is None:
        return "-"
    if r.get("why") == "P of the mixture":
        return "P of the mixture (0 by construction)"
    if r.get("margin") is None:
        return f"n/a ({r.get('why') or MARGIN_CASES.get(r.get('case'), '')})"
    note = MARGIN_CASES[r["case"]]
    if r["ci"] is None:
        return f"{r['margin']:+.2f} ({note}one seed: no interval)"
    verdict = "**above 0**" if r["ci"][0] > 0 else "not above 0"
    return f"{r['margin']:+.2f} {_ci_text(r['ci'])} ({note}df {_fmt(r['df'], 1)}; {verdict})"


MARGIN_LEGEND = ("margin over the mixture = W_m - L(C_m): the method's worst case minus the worst case of a team "
                 "that, once per episode, stands still with probability t and else plays MADDPG (clean (1-t) C_P + "
                 "t S, worst case (1-t) W_P + t S; L(c) = W_P + (C_P - c) / (C_P - S) (S - W_P)), at the method's "
                 "clean return C_m; P = the clean-trained MADDPG of the same task, d and threat model (its group "
                 "if it has one), S = the stand-still team's return (below). 95% interval: Welch-style, from the "
                 "spread of the method's per-seed margins, of the line value taken from each MADDPG seed and of "
                 "S's mean, Welch-Satterthwaite df (stats.mixture_margin). Outside S <= C_m <= C_P no coin flip "
                 "has that clean return, and the cell says what it compares with instead. A method is robust "
                 "beyond the coin flip when the interval lies above 0.")


def _worst_notes(rows: list) -> list[str]:
    """Which attack tags each row's worst case is the minimum of (one line when every row has the same)."""
    per = [(rk, m, c[WORST]) for rk, m, c in rows if WORST in c]
    if not per:
        return []
    sets = {tuple(c.tags) for _, _, c in per}
    differ = [f"{_md_escape(rk[0])} {md_method(m)}" for rk, m, c in per if c.tags_differ]
    lines = []
    if len(sets) == 1:
        lines.append(f"Worst case: per seed, the minimum over {', '.join(eval_label(t, 'md') for t in sets.pop())} "
                     "(every test but the clean one; best response is already the worst of its restarts).")
    else:
        lines.append("Worst case: per seed, the minimum over the attacks that row has (every test but the clean "
                     "one; best response is already the worst of its restarts):")
        lines += [f"- {_md_escape(rk[0])}, {TASK_LABELS.get(rk[1], rk[1])}, d = {_fmt_d(rk[2])}, {threat_label(rk)},"
                  f" {md_method(m)}: {', '.join(eval_label(t, 'md') for t in c.tags)}" for rk, m, c in per]
    if differ:
        lines.append(f"Seeds with different attack sets (each seed's minimum over its own): {', '.join(differ)}.")
    return lines


def robustness_md(grid: Grid, still: dict | None = None) -> str:
    evals, rows = robustness_rows(grid)
    if not rows:
        return ""
    ms = margins(grid, still)
    head = ["group", "task", "d"] + (["threat (scope/units)"] if grid.show_threat else []) + ["method"] + [
        eval_label(e, "md") for e in evals] + (["margin over the mixture [95% CI]"] if ms else [])
    threat = threat_caption(grid)
    lines = ["### Robustness: every test of every method (one row each; RMA3C's own adversary in its own columns)"
             + (f"; {threat}" if threat else ""),
             "", "| " + " | ".join(head) + " |", "|" + "|".join(["---"] * len(head)) + "|"]
    for rk, m, cells in rows:
        vals = [_md_escape(rk[0]), TASK_LABELS.get(rk[1], rk[1]), _fmt_d(rk[2])] + (
            [_md_escape(threat_label(rk))] if grid.show_threat else []) + [md_method(m)]
        vals += [cell_md(cells.get(e), False, episodes=False) for e in evals]
        if ms:
            vals.append(margin_md(ms.get((rk, m))))
        lines.append("| " + " | ".join(vals) + " |")
    lines += ["", LEGEND + " (the episode stds are in the per-test tables and results.csv).", ""]
    lines += _worst_notes(rows)
    if ms:
        lines += ["", MARGIN_LEGEND]
    lines.append("")
    return "\n".join(lines)


MARGIN_COLUMNS = ["margin", "margin_ci95_low", "margin_ci95_high", "margin_df", "margin_case", "mixture_line",
                  "mixture_reference_group"]


def robustness_csv(grid: Grid, still: dict | None = None) -> str:
    evals, rows = robustness_rows(grid)
    ms = margins(grid, still)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["group", "task", "d", "method"] + [f"{e} {f}" for e in evals for f in ("mean", "std_seeds", "n",
                                                                                      "ci95_low", "ci95_high")]
               + ["worst_over"] + (MARGIN_COLUMNS if ms else []) + THREAT_COLUMNS)
    for rk, m, cells in rows:
        row = [rk[0], rk[1], _fmt_d(rk[2]), m]
        for e in evals:
            c = cells.get(e)
            row += ["", "", "", "", ""] if c is None else [_num(c.mean), _num(c.std_seeds), str(c.n), *_ci_cells(c.ci)]
        row.append(";".join(cells[WORST].tags) if WORST in cells else "")
        if ms:
            r = ms.get((rk, m)) or {}
            if r.get("margin") is None:
                row += ["", "", "", "", r.get("case") or r.get("why", ""), "", r.get("reference", "")]
            else:
                row += [_num(r["margin"]), *_ci_nums(r["ci"]), _num(r["df"]), r["case"], _num(r["line"]),
                        r["reference"]]
        w.writerow(row + [rk[3], rk[4]])
    return buf.getvalue()


# ------------------------------------------------------------------------------------------------ long form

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
                w.writerow([rk[0], rk[1], _fmt_d(rk[2]) if math.isfinite(rk[2]) else "", e, m, c.n, _num(c.mean),
                            _num(c.std_seeds), _num(c.std_episodes), *_ci_cells(c.ci),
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
            _md_escape(r["group"]), TASK_LABELS.get(r["task"], r["task"]), _fmt_d(r["d"])]
            + ([_md_escape(f"{r['perturb_scope']}/{r['d_units']}")] if several else []) + [md_method(r["method"]),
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
                    _num(r["se_margin"]), str(r["clearly_above"]).lower(), r["perturb_scope"], r["d_units"]])
    return buf.getvalue()

