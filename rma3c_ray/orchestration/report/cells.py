"""Cells (per task x method statistics over seeds) and the grid of them that every table of the report reads."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from rma3c_ray.orchestration.report import stats
from rma3c_ray.orchestration.report.data import (CLEAN, TRAIN_METRIC, TrialResult, WORST, method_label,
                                                 method_sort_key, order_tags)
from rma3c_ray.orchestration.report.formatting import md_escape, tex_escape


TASK_ORDER = ("cn", "cn4", "cn6", "et", "ka", "pd")
TASK_LABELS = {"cn": "CN", "cn4": "CN (4 agents)", "cn6": "CN (6 agents)", "et": "ET", "ka": "KA", "pd": "PD"}
EVAL_LABELS = {"train": "train (last 1000 ep.)", "none": "clean", "noise": "N", "own": "own adversary",
               "noise_own": "N + own adversary", "chistar": "chi*", "noise_chistar": "N + chi*",
               "chistar_random": "random chi*", "best_response": "best response", "mad": "MAD (PGD on KL)",
               "critic": "critic PGD", "random_vertex": "random vertex", WORST: "worst case"}
EVAL_LABELS_MD = dict(EVAL_LABELS, chistar="χ\\*", noise_chistar="N + χ\\*", chistar_random="random χ\\*")
EVAL_LABELS_TEX = dict(
    EVAL_LABELS,
    noise=r"$\mathcal{N}$",
    chistar=r"$\chi^*$",
    noise_own=r"$\mathcal{N}$ + own adversary",
    noise_chistar=r"$\mathcal{N}$ + $\chi^*$",
    chistar_random=r"random $\chi^*$",
)
REFERENCE_METHOD = "MADDPG"  # P of the mixture: the clean-trained MADDPG of the same task, d and threat model
THREAT_COLUMNS = ["perturb_scope", "d_units"]  # last in every CSV (readers go by name)


def eval_label(e: str, style: str = "ascii") -> str:
    """A test tag's column label; a tag without one (a new attack) is shown by its name."""
    labels = {"md": EVAL_LABELS_MD, "tex": EVAL_LABELS_TEX}.get(style, EVAL_LABELS)
    if e in labels:
        return labels[e]
    name = e.replace("_", " ")
    return md_escape(name) if style == "md" else tex_escape(name) if style == "tex" else name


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


RowKey = tuple  # (group, task, d, perturb_scope, d_units): TrialResult.row_key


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


def make_cell(trials: list[TrialResult], evaluation: str, method: str) -> Cell | None:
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
    def build(cls, trials: list[TrialResult]) -> "Grid":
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
