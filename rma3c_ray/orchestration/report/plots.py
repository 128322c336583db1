"""PNG plots of a sweep report (matplotlib, Agg canvas; no pyplot state is touched)."""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np

from rma3c_ray.orchestration.report import stats
from rma3c_ray.orchestration.report.cells import Grid, REFERENCE_METHOD, TASK_LABELS, eval_label, task_sort_key
from rma3c_ray.orchestration.report.data import WORST
from rma3c_ray.orchestration.report.robustness import seed_pairs
from rma3c_ray.orchestration.report.tables import threat_label
from rma3c_ray.orchestration.report.formatting import fmt_d

GRID_POINTS = 200


def _figure(w=6.4, h=4.2):
    # deferred: matplotlib is slow to import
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
    group, task, d = rk[:3]
    t = TASK_LABELS.get(task, task)
    if math.isfinite(d):
        t += f", d = {fmt_d(d)}"
    t += f" ({threat_label(rk)})"
    if len(grid.groups) > 1:
        t += f" [{group}]"
    return t


def _row_slug(grid: Grid, rk) -> str:
    group, task, d = rk[:3]
    return slug(group if len(grid.groups) > 1 else "", task, f"d{fmt_d(d)}" if len(grid.d_values) > 1 else "",
                threat_label(rk).replace("/", "_") if grid.show_threat else "")


def _half_width(c) -> float:
    """Half width of a cell's 95% t interval (0 with one seed), for error bars."""
    return 0.0 if c is None or c.ci is None else (c.ci[1] - c.ci[0]) / 2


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
            if t.row_key == rk and t.curve is not None:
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
        modes = [e for e in grid.test_tags + [WORST] if any(grid.get(rk, m, e) for m in grid.methods)]
        methods = [m for m in grid.methods if any(grid.get(rk, m, e) for e in modes)]
        if not modes:
            continue
        fig = _figure(max(6.4, 1.6 * len(modes) + 2), 4.2)
        ax = fig.add_subplot(111)
        width = 0.8 / max(len(methods), 1)
        x = np.arange(len(modes))
        for i, m in enumerate(methods):
            means = [grid.get(rk, m, e).mean if grid.get(rk, m, e) else np.nan for e in modes]
            errs = [_half_width(grid.get(rk, m, e)) for e in modes]
            # dots with intervals, not bars from 0: returns are negative, and bars from 0 hide differences of
            # a few points between methods behind a common length of hundreds
            ax.errorbar(x - 0.4 + width * (i + 0.5), means, yerr=errs, fmt="o", capsize=3, label=_label(m),
                        color=_color(grid, m))
        ax.set_xticks(x)
        ax.set_xticklabels([_label(eval_label(e)) for e in modes], fontsize=7 if len(modes) > 6 else None)
        ax.set_xlabel("test perturbation")
        ax.set_ylabel("mean test episode return")
        ax.set_title(f"Robustness: {_row_title(grid, rk)} (mean, 95% t interval over seeds)", fontsize=9)
        _random_line(ax, random, rk[1])
        ax.grid(axis="y", alpha=0.3)
        ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=min(len(methods), 4),
                  frameon=False)
        files.append(_save(fig, out / f"robustness_{_row_slug(grid, rk)}.png"))
    return files


def budget_plots(grid: Grid, out: Path, random: dict | None = None) -> list[Path]:
    """Test return against the budget d, per task and threat model (d in its units), where some method was run
    with more than one d."""
    files = []
    for task, threat in sorted({(rk[1], rk[3:5]) for rk in grid.rows}, key=lambda k: (task_sort_key(k[0]), k[1])):
        rows = [rk for rk in grid.rows if rk[1] == task and rk[3:5] == threat and math.isfinite(rk[2])]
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
                            yerr=[_half_width(p[1]) for p in pts], marker="o", capsize=3,
                            label=_label(label), color=_color(grid, m), ls=style)
            _random_line(ax, random, task)
            ax.set_xlabel(f"perturbation budget d ({threat[0]}/{threat[1]})")
            ax.set_ylabel("mean test episode return (95% t interval)")
            ax.set_title(f"{TASK_LABELS.get(task, task)}: test under {_label(eval_label(e))}", fontsize=9)
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7)
        files.append(_save(fig, out / f"budget_{slug(task, '_'.join(threat) if grid.show_threat else '')}.png"))
    return files


def robustness_frontier(grid: Grid, out: Path, random: dict | None = None, still: dict | None = None) -> list[Path]:
    """Clean test return (x) against the worst case (y: per seed, the minimum over its attacks), per task: one
    small point per seed, and per (group, method) the mean with its 95% t interval on both axes. Up and to the
    right is better. References: the random policy ((R, R): it reads nothing, so no attack moves it; also the
    dashed lines), the team that stands still (``still``: (S, S)), and the segment of the team that flips a
    coin per episode between standing still and the clean-trained MADDPG, from (S, S) to MADDPG's
    (C_P, W_P): a method below that segment is less robust than a coin flip of the same clean return (issue 31;
    the robustness table's margin over the mixture). One panel per budget and threat model of the task: methods
    are compared only against the segment of their own budget (one crowded panel of every budget hid that)."""
    files = []
    for task in sorted({rk[1] for rk in grid.rows}, key=task_sort_key):
        rows = [rk for rk in grid.rows if rk[1] == task]
        panels = sorted({rk[2:] for rk in rows}, key=lambda k: (str(k[1:]), k[0]))
        drawn = [(key, _frontier_series(grid, [rk for rk in rows if rk[2:] == key])) for key in panels]
        drawn = [(key, series) for key, series in drawn if series]
        if not drawn:
            continue
        cols = min(2, len(drawn))
        nrows = -(-len(drawn) // cols)
        fig = _figure(6.4 * cols, 5.0 * nrows)
        for k, (key, series) in enumerate(drawn):
            ax = fig.add_subplot(nrows, cols, k + 1)
            rk0 = series[0][0]
            where = [f"d = {fmt_d(rk0[2])}"] if len(grid.d_values) > 1 else []
            where += [threat_label(rk0)] if grid.show_threat else []
            _frontier_panel(ax, grid, task, series, [rk for rk in rows if rk[2:] == key], random, still)
            ax.set_title(f"{TASK_LABELS.get(task, task)}" + (f", {', '.join(where)}" if where else ""), fontsize=9)
        fig.suptitle(f"Robustness frontier: {TASK_LABELS.get(task, task)} (mean, 95% t interval; dots: seeds)",
                     fontsize=9)
        files.append(_save(fig, out / f"frontier_{slug(task)}.png"))
    return files


def _frontier_series(grid: Grid, rows: list) -> list:
    """(row, method, per-seed (clean, worst) points) of every method with a worst case in these rows."""
    series = []
    for rk in rows:
        for m in grid.methods:
            clean, worst = seed_pairs(grid, rk, m)
            if clean:
                series.append((rk, m, np.column_stack([clean, worst])))
    return series


def _frontier_panel(ax, grid: Grid, task: str, series: list, rows: list, random: dict | None,
                    still: dict | None) -> None:
    """One frontier panel: the series, the references and the coin-flip segment of these rows' MADDPG."""
    markers = "osD^vP*X"
    many_rows = len({s[0] for s in series}) > 1  # groups (variants): one colour per series
    for i, (rk, m, pts) in enumerate(series):
        where = [rk[0]] if len(grid.groups) > 1 else []
        label = _label(m) + (f" [{', '.join(where)}]" if where else "") + f" (n={len(pts)})"
        color, marker = (f"C{i % 10}" if many_rows else _color(grid, m)), markers[i % len(markers)]
        ax.scatter(pts[:, 0], pts[:, 1], s=12, color=color, alpha=0.45, marker=marker, lw=0)
        mx, my = pts.mean(axis=0)
        cx, cy = stats.t_interval(pts[:, 0]), stats.t_interval(pts[:, 1])
        xerr = None if cx is None else [[mx - cx[0]], [cx[1] - mx]]
        yerr = None if cy is None else [[my - cy[0]], [cy[1] - my]]
        ax.errorbar([mx], [my], xerr=xerr, yerr=yerr, color=color, marker=marker, ms=7, capsize=3, label=label)
    _random_line(ax, random, task, "y")
    _random_line(ax, random, task, "x")
    if random and task in random:
        ax.scatter([random[task]], [random[task]], marker="P", s=60, color="dimgray", zorder=6,
                   label="random policy (any attack)")
    if still and task in still:
        s = still[task]
        ax.scatter([s], [s], marker="x", s=70, color="black", lw=2, zorder=6, label="stand still (no-op; any attack)")
        for rk in rows:  # the segment of this panel's clean-trained MADDPG
            clean_p, worst_p = seed_pairs(grid, rk, REFERENCE_METHOD)
            if not clean_p or not np.mean(clean_p) > s:
                continue
            cp, wp = float(np.mean(clean_p)), float(np.mean(worst_p))
            ax.plot([s, cp], [s, wp], color="black", lw=1.3, ls="-", zorder=4, label="coin flip: stand still or MADDPG")
    ax.set_xlabel("clean test return")
    ax.set_ylabel("worst case: per seed, the minimum over its attacks")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
