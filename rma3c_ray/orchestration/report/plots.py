"""PNG plots of a sweep report (matplotlib, Agg canvas; no pyplot state is touched)."""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np

from rma3c_ray.orchestration.report import stats
from rma3c_ray.orchestration.report.data import TEST_MODES
from rma3c_ray.orchestration.report.tables import EVAL_LABELS, TASK_LABELS, Grid, _fmt_d, task_sort_key

GRID_POINTS = 200


def _figure(w=6.4, h=4.2):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(w, h), dpi=110)
    FigureCanvasAgg(fig)
    return fig


def _save(fig, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, format="png")
    return path


def slug(*parts) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", "_".join(str(p) for p in parts if p != "")).strip("_")


def _color(grid: Grid, method: str) -> str:
    """One colour per method in every plot of the report."""
    return f"C{grid.methods.index(method) % 10}" if method in grid.methods else "gray"


def _label(m: str) -> str:
    return m.replace("chi*", "χ*")


def _row_title(grid: Grid, rk) -> str:
    group, task, d = rk
    t = TASK_LABELS.get(task, task)
    if math.isfinite(d):
        t += f", d = {_fmt_d(d)}"
    if len(grid.groups) > 1:
        t += f" [{group}]"
    return t


def _row_slug(grid: Grid, rk) -> str:
    group, task, d = rk
    return slug(group if len(grid.groups) > 1 else "", task, f"d{_fmt_d(d)}" if len(grid.d_values) > 1 else "")


def _random_line(ax, random: dict | None, task: str, axis: str = "y") -> None:
    """The uniformly random policy's return on ``task`` as a dashed reference line (the floor to clear)."""
    if random and task in random:
        # on top (zorder 5): learning curves sit on it for the whole replay warm-up and would hide it
        (ax.axhline if axis == "y" else ax.axvline)(random[task], color="gray", ls="--", lw=1.5, zorder=5,
                                                    label="random policy" if axis == "y" else None)


def common_grid_curves(curves: list[tuple], points: int = GRID_POINTS):
    """Interpolate each seed's (episodes, return) curve onto one episode grid spanning the range every seed
    covers; returns (grid, values [seeds x points]) or None when the seeds share no range."""
    lo = max(float(x[0]) for x, _ in curves)
    hi = min(float(x[-1]) for x, _ in curves)
    if not hi > lo:
        return None
    g = np.linspace(lo, hi, points)
    return g, np.vstack([np.interp(g, x, y) for x, y in curves])


def training_curves(grid: Grid, out: Path, log=print, random: dict | None = None) -> list[Path]:
    files = []
    for rk in grid.rows:
        per_method = {}
        for t in grid.trials:
            if (t.group, t.task, t.d) == rk and t.curve is not None:
                per_method.setdefault(t.method, []).append(t.curve)
        if not per_method:
            continue
        fig = _figure()
        ax = fig.add_subplot(111)
        drawn = 0
        for m in grid.methods:
            curves = per_method.get(m)
            if not curves:
                continue
            cg = common_grid_curves(curves)
            if cg is None:
                continue
            g, v = cg
            mean, lo, hi = stats.t_band(v)
            color = _color(grid, m)
            ax.plot(g, mean, label=f"{_label(m)} (n={v.shape[0]})", lw=1.6, color=color)
            if v.shape[0] >= 2:
                ax.fill_between(g, lo, hi, color=color, alpha=0.2, lw=0)
            drawn += 1
        if not drawn:
            continue
        _random_line(ax, random, rk[1])
        ax.set_xlabel("training episodes")
        ax.set_ylabel("mean episode return")
        ax.set_title(f"Training: {_row_title(grid, rk)} (mean over seeds, 95% t-interval)", fontsize=9)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
        files.append(_save(fig, out / f"curve_{_row_slug(grid, rk)}.png"))
    return files


def robustness_bars(grid: Grid, out: Path, random: dict | None = None) -> list[Path]:
    files = []
    for rk in grid.rows:
        modes = [e for e in TEST_MODES if any(grid.get(rk, m, e) for m in grid.methods)]
        methods = [m for m in grid.methods if any(grid.get(rk, m, e) for e in modes)]
        if not modes:
            continue
        fig = _figure(max(6.4, 1.6 * len(modes) + 2), 4.2)
        ax = fig.add_subplot(111)
        width = 0.8 / max(len(methods), 1)
        x = np.arange(len(modes))
        for i, m in enumerate(methods):
            means = [grid.get(rk, m, e).mean if grid.get(rk, m, e) else np.nan for e in modes]
            errs = [(grid.get(rk, m, e).std_seeds if grid.get(rk, m, e) and grid.get(rk, m, e).n >= 2 else 0.0)
                    for e in modes]
            ax.bar(x - 0.4 + width * (i + 0.5), means, width, yerr=errs, capsize=3, label=_label(m),
                   color=_color(grid, m))
        ax.set_xticks(x)
        ax.set_xticklabels([_label(EVAL_LABELS[e]) for e in modes])
        ax.set_xlabel("test perturbation")
        ax.set_ylabel("mean test episode return")
        ax.set_title(f"Robustness: {_row_title(grid, rk)} (error bar: std across seeds)", fontsize=9)
        ax.axhline(0, color="black", lw=0.6)
        _random_line(ax, random, rk[1])
        ax.grid(axis="y", alpha=0.3)
        ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=min(len(methods), 4),
                  frameon=False)
        files.append(_save(fig, out / f"robustness_{_row_slug(grid, rk)}.png"))
    return files


def budget_plots(grid: Grid, out: Path, random: dict | None = None) -> list[Path]:
    """Test return against the budget d, per task, where some method was run with more than one d."""
    files = []
    for task in sorted({rk[1] for rk in grid.rows}, key=task_sort_key):
        rows = [rk for rk in grid.rows if rk[1] == task and math.isfinite(rk[2])]
        modes = [e for e in ("chistar", "noise") if any(grid.get(rk, m, e) for rk in rows for m in grid.methods)]
        series = {}
        for m in grid.methods:
            for e in modes:
                pts = [(rk[2], rk[0], grid.get(rk, m, e)) for rk in rows if grid.get(rk, m, e)]
                if len({d for d, _, _ in pts}) < 2:
                    continue
                multi = len({d for d, _, _ in pts}) < len(pts)  # a d in several groups: one series per group
                for d, g, c in pts:
                    series.setdefault((e, m, g if multi else None), []).append((d, c))
        if not series:
            continue
        used = [e for e in modes if any(k[0] == e for k in series)]
        fig = _figure(5.2 * len(used), 4.2)
        for j, e in enumerate(used):
            ax = fig.add_subplot(1, len(used), j + 1)
            for (ee, m, grp), pts in series.items():
                if ee != e:
                    continue
                label = m if grp is None else f"{m} [{grp}]"
                style = ("-", "--", ":", "-.")[grid.groups.index(grp) % 4 if grp is not None else 0]
                pts.sort(key=lambda p: p[0])
                ax.errorbar([p[0] for p in pts], [p[1].mean for p in pts],
                            yerr=[p[1].std_seeds if p[1].n >= 2 else 0.0 for p in pts], marker="o", capsize=3,
                            label=_label(label), color=_color(grid, m), ls=style)
            _random_line(ax, random, task)
            ax.set_xlabel("perturbation budget d")
            ax.set_ylabel("mean test episode return")
            ax.set_title(f"{TASK_LABELS.get(task, task)}: test under {_label(EVAL_LABELS[e])}", fontsize=9)
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7)
        files.append(_save(fig, out / f"budget_{slug(task)}.png"))
    return files


def robustness_frontier(grid: Grid, out: Path, random: dict | None = None, still: dict | None = None) -> list[Path]:
    """Clean test return (x) against best-response test return (y), per task: one small point per seed, and per
    (group, method) the mean with its 95% bootstrap CI on both axes. Up and to the right is better; the random
    policy's return is drawn on both axes, and ``still`` (a team that stands still: its return is the same under
    any attack) as the point (still, still). The robustness frontier at a glance (issue #14)."""
    files = []
    for task in sorted({rk[1] for rk in grid.rows}, key=task_sort_key):
        rows = [rk for rk in grid.rows if rk[1] == task]
        series = []
        for rk in rows:
            for m in grid.methods:
                t_by_seed = {t.seed: t for t in grid.trials if (t.group, t.task, t.d) == rk and t.method == m}
                pts = [(t.test("none")["mean"], t.test("best_response")["mean"]) for t in t_by_seed.values()
                       if t.test("none") and t.test("best_response")]
                if pts:
                    series.append((rk, m, np.array(pts)))
        if not series:
            continue
        fig = _figure(6.4, 5.0)
        ax = fig.add_subplot(111)
        markers = "osD^vP*X"
        many_rows = len({s[0] for s in series}) > 1  # groups (variants) or budgets: one colour per series
        for i, (rk, m, pts) in enumerate(series):
            where = [rk[0]] if len(grid.groups) > 1 else []
            where += [f"d = {_fmt_d(rk[2])}"] if len(grid.d_values) > 1 else []
            label = _label(m) + (f" [{', '.join(where)}]" if where else "") + f" (n={len(pts)})"
            color, marker = (f"C{i % 10}" if many_rows else _color(grid, m)), markers[i % len(markers)]
            ax.scatter(pts[:, 0], pts[:, 1], s=12, color=color, alpha=0.45, marker=marker, lw=0)
            mx, my = pts.mean(axis=0)
            cx, cy = stats.bootstrap_mean_ci(pts[:, 0]), stats.bootstrap_mean_ci(pts[:, 1])
            xerr = None if cx is None else [[mx - cx[0]], [cx[1] - mx]]
            yerr = None if cy is None else [[my - cy[0]], [cy[1] - my]]
            ax.errorbar([mx], [my], xerr=xerr, yerr=yerr, color=color, marker=marker, ms=7, capsize=3, label=label)
        _random_line(ax, random, task, "y")
        _random_line(ax, random, task, "x")
        if still and task in still:
            ax.scatter([still[task]], [still[task]], marker="x", s=70, color="black", lw=2, zorder=6,
                       label="stand still (no-op; any attack)")
        ax.set_xlabel("clean test return")
        ax.set_ylabel("test return under the policy's own best response")
        ax.set_title(f"Robustness frontier: {TASK_LABELS.get(task, task)} (mean, 95% bootstrap CI; dots: seeds)",
                     fontsize=9)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
        files.append(_save(fig, out / f"frontier_{slug(task)}.png"))
    return files
