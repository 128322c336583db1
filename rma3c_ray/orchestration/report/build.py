"""``build_report``: read a sweep's trial runs from MLflow, write tables / statistics / plots, log them."""

from __future__ import annotations

import datetime as _dt
import json
import math
import os
import sys
from pathlib import Path

from rma3c_ray.algorithms.common.presets import PRESETS
from rma3c_ray.envs.rollout import idle_returns, random_returns
from rma3c_ray.errors import UserError
from rma3c_ray.orchestration.report import cells, comparison, formatting, plots, robustness, tables
from rma3c_ray.orchestration.report.data import UNKNOWN, one_line, open_client, read_curves, read_trials
from rma3c_ray.orchestration.report.records import RECORDS_FILE, merge_records, trial_records, version_warning
from rma3c_ray.orchestration.report.stats import BOOTSTRAP_SEED, CONFIDENCE, EXACT_SPLITS, N_RESAMPLES
from rma3c_ray.runs.rundir import ensure_writable
from rma3c_ray.runs.tracking import redact, reveal

ARTIFACT_PATH = "report"
MAX_MISSING_LISTED = 50


def _jsonable(x):
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if hasattr(x, "item"):  # numpy scalar
        return _jsonable(x.item())
    return x


def _write(path: Path, text: str, files: list, log) -> None:
    tmp = path.with_name(path.name + ".tmp")  # written aside, renamed into place: never a half-written file
    tmp.write_text(text)
    os.replace(tmp, path)
    files.append(path)
    log(f"wrote {path}")


def build_report(sweep: dict, out_dir: str | Path, tracking_uri: str | None = None, log=print) -> dict:
    """Write the report of ``sweep`` (a ``resolve_sweep`` record) into ``out_dir`` and log every file to the
    sweep's parent MLflow run under ``report/``. Returns {"files": [paths], "tables": {name: {...}}, ...}."""
    uri = tracking_uri or sweep.get("tracking_uri")
    if not uri:
        raise UserError(f"sweep {sweep.get('name')!r} names no tracking_uri; pass --tracking-uri")
    uri = reveal(uri)  # sweep.json holds a store's URL without its password
    out = Path(out_dir)
    ensure_writable(out, "report directory")

    client = open_client(uri)
    data = read_trials(client, sweep, log=log)
    n_curves = read_curves(client, data["trials"])
    log(f"read training curves of {n_curves} runs")
    result = _write_report(sweep, redact(uri), data, out, log)

    parent_id = sweep["parent_run_id"]
    try:
        for p in result["files"]:
            client.log_artifact(parent_id, p, ARTIFACT_PATH)
    except Exception as e:  # noqa: BLE001
        raise UserError(f"report written to {out} but not logged to MLflow run {parent_id}: {one_line(e)}") from None
    log(f"logged {len(result['files'])} files to MLflow run {parent_id} under {ARTIFACT_PATH}/")
    return result


def build_merged_report(paths: list[str], out_dir: str | Path, log=print, warn=None) -> dict:
    """The report of the union of several chunks of one sweep (their reports' trials.json), e.g. seeds run on
    different machines. Nothing is read from or logged to MLflow: the records are the source. Chunks made by
    different code (commits) or by dirty checkouts are merged, with one warning line (``warn``, default stderr)
    naming each chunk's version: a table that mixes code versions should say so."""
    sweep, data = merge_records(paths)
    out = Path(out_dir)
    ensure_writable(out, "report directory")
    log(f"merging {len(data['trials'])} trial records of sweep {sweep['name']!r} from {len(paths)} file(s)")
    warning = version_warning(data["sources"])
    if warning:
        (warn or (lambda msg: print(msg, file=sys.stderr, flush=True)))(warning)
        data["version_warning"] = warning
    return _write_report(sweep, "", data, out, log)


def _write_report(sweep: dict, uri: str, data: dict, out: Path, log) -> dict:
    """Every file of a report (tables, robustness table, statistics, plots, report.md, trials.json,
    summary.json) from the trials in ``data``."""
    trials = data["trials"]
    c = data["counts"]
    log(f"using {c['finished_used']} FINISHED trial runs; {c['missing_or_unfinished']} of the trials missing or "
        f"unfinished; {c['tests_missing']} test evaluation(s) of used trials missing")
    # the slow part that can fail (episodes played), before any file is written
    random = reference_returns(sweep)
    still = reference_returns(sweep, idle_returns, episodes=STILL_EPISODES)
    random_task, still_task = _by_task(random), _by_task(still)
    grid = cells.Grid.build(trials)
    files: list[Path] = []
    table_list, table_info = _write_tables(grid, out, files, log)
    robust_md = robustness.robustness_md(grid, still_task)
    if robust_md:
        for ext, text in (("md", robust_md), ("csv", robustness.robustness_csv(grid, still_task))):
            _write(out / f"{robustness.ROBUSTNESS_NAME}.{ext}", text, files, log)
    stat_rows, stat_files = _write_stats(grid, out, files, log)
    if grid.cells:
        _write(out / "results.csv", tables.results_csv(grid), files, log)
    plot_files = _write_plots(grid, out, log, {k: v["mean"] for k, v in random_task.items()},
                              {k: v["mean"] for k, v in still_task.items()})
    files += plot_files
    vs_random = tables.vs_random_rows(grid, random_task)
    if vs_random:
        for ext, text in (("md", tables.vs_random_md(vs_random)), ("csv", tables.vs_random_csv(vs_random))):
            _write(out / f"{tables.VS_RANDOM_NAME}.{ext}", text, files, log)

    summary = _summary(sweep, uri, data, grid, trials, stat_rows, table_info, plot_files)
    summary["random_policy"] = random
    summary["stand_still"] = still
    summary["vs_random"] = vs_random
    summary["margins_over_mixture"] = [
        dict(r, group=rk[0], task=rk[1], d=rk[2], perturb_scope=rk[3], d_units=rk[4], method=m)
        for (rk, m), r in robustness.margins(grid, still_task).items()]
    report_md = _report_md(sweep, uri, data, grid, table_list, stat_rows, stat_files, plot_files, out, robust_md)
    report_md += (_reference_md(random, "a uniformly random policy")
                  + ("\n" + tables.vs_random_md(vs_random) if vs_random else "")
                  + _reference_md(still, "a team that stands still", still_text(plot_files)))
    _write(out / "report.md", report_md, files, log)
    records = trial_records(sweep, uri, data)
    _write(out / RECORDS_FILE, json.dumps(_jsonable(records)) + "\n", files, log)
    summary["files"] = [str(p) for p in files] + [str(out / "summary.json")]
    _write(out / "summary.json", json.dumps(_jsonable(summary), indent=2) + "\n", files, log)
    return {"files": [str(p) for p in files], "tables": table_info, "stats": summary["stats"],
            "counts": c, "missing": data["missing"], "out_dir": str(out)}


def _write_tables(grid, out: Path, files: list, log) -> tuple[list, dict]:
    """The paper-style tables, each as Markdown, CSV and LaTeX; returns them and {name: title, files, rows}."""
    table_info = {}
    table_list = tables.build_tables(grid)
    for t in table_list:
        paths = []
        for ext, text in (("md", tables.table_md(t, grid)), ("csv", tables.table_csv(t)),
                          ("tex", tables.table_tex(t, grid))):
            p = out / f"{t.name}.{ext}"
            _write(p, text, files, log)
            paths.append(str(p))
        table_info[t.name] = {"title": t.title, "files": paths, "columns": tables.csv_header(t),
                              "rows": tables.table_rows_dicts(t)}
    return table_list, table_info


def _write_stats(grid, out: Path, files: list, log) -> tuple[list, list]:
    """RMA3C against each baseline (when the grid has both), as Markdown, CSV and LaTeX."""
    stat_rows = comparison.build_stats(grid)
    stat_files = []
    if stat_rows:
        for ext, text in (("md", comparison.stats_md(stat_rows, grid)), ("csv", comparison.stats_csv(stat_rows)),
                          ("tex", comparison.stats_tex(stat_rows, grid))):
            p = out / f"stats.{ext}"
            _write(p, text, files, log)
            stat_files.append(p)
    return stat_rows, stat_files


def _write_plots(grid, out: Path, log, random: dict | None = None, still: dict | None = None) -> list:
    """Every plot, each with the random policy's return per task (``random``) as a reference line; the frontier
    also with the stand-still team's (``still``), the point a policy that stops under attack sits at."""
    plot_files = []
    for made in (plots.training_curves(grid, out, random=random), plots.robustness_bars(grid, out, random=random),
                 plots.budget_plots(grid, out, random=random),
                 plots.robustness_frontier(grid, out, random=random, still=still)):
        for p in made:
            log(f"wrote {p}")
        plot_files += made
    return plot_files


def _summary(sweep: dict, uri: str, data: dict, grid, trials, stat_rows: list, table_info: dict,
             plot_files: list) -> dict:
    """summary.json: what the report holds, and the conventions behind its numbers."""
    return {
        "sweep": sweep.get("name"), "experiment": sweep.get("experiment"), "experiment_id": data["experiment_id"],
        "parent_run_id": sweep.get("parent_run_id"), "tracking_uri": uri,
        "generated": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "counts": data["counts"], "missing": data["missing"], "missing_tests": data["missing_tests"],
        "adversary_collapsed": {t.key: t.adversary_collapsed for t in trials if t.adversary_collapsed},
        "code_versions": code_versions(trials),
        **({"version_warning": data["version_warning"]} if data.get("version_warning") else {}),
        "conventions": {
            "cell": "mean over seeds; std_seeds = sample std (ddof=1) of the per-seed values",
            "std_episodes": "std over all test episodes of all seeds, pooled from per-seed means and "
                            "population stds (ddof=0) weighted by episodes x runs",
            "ci95": f"Student t interval of the mean over seeds, mean +- t({0.5 + CONFIDENCE / 2}, n-1) s / "
                    "sqrt(n); null with fewer than 2 seeds",
            "worst": "per seed, the minimum test mean over its attacks (every test tag but 'none'; restarts "
                     "best_response_rK are inside best_response)",
            "diff": "mean_RMA3C - mean_baseline, Welch 95% interval, Welch-Satterthwaite df (Welch 1947)",
            "permutation_p": f"two-sided exact permutation test on the difference of means (all splits up to "
                             f"{EXACT_SPLITS}, else exact Mann-Whitney U)",
            "improvement_pct": "(R_RMA3C - R_baseline) / |R_baseline| * 100",
            "p_improvement": f"P(X_RMA3C > X_baseline) over all seed pairs, ties 1/2; percentile bootstrap CI "
                             f"resampling both sides ({N_RESAMPLES} resamples, seed {BOOTSTRAP_SEED}; descriptive)",
            "margin_over_mixture": robustness.MARGIN_LEGEND,
            "training_curve_band": "Student-t 95% interval of the mean over seeds on a common episode grid",
            "small_n": comparison.SMALL_N_NOTE,
        },
        "methods": grid.methods,
        "cells": [dict(c.as_dict(), group=rk[0], task=rk[1], d=rk[2]) for (rk, _, _), c in grid.cells.items()],
        "stats": [dict(s, rma3c_ci95=list(s["rma3c_ci95"]) if s["rma3c_ci95"] else None,
                       baseline_ci95=list(s["baseline_ci95"]) if s["baseline_ci95"] else None,
                       p_improvement_ci95=list(s["p_improvement_ci95"]) if s["p_improvement_ci95"] else None)
                  for s in stat_rows],
        "tables": {k: {"title": v["title"], "files": v["files"], "columns": v["columns"]}
                   for k, v in table_info.items()},
        "plots": [str(p) for p in plot_files],
        **({"merged_from": data["sources"]} if data.get("sources") else {}),
    }


REFERENCE_EPISODES = 500  # the random policy: a floor to clear, its standard error (6.5 on cn) is in vs_random
STILL_EPISODES = 1000  # the stand-still team: S sits in every margin over the mixture (standard error 4.8 on cn)
REFERENCE_SEED = 0
_REFERENCE_CACHE: dict = {}  # (policy, task, reward_mode, episode_len, episodes, seed) -> (mean, std): per process


def _env_settings(trial: dict) -> tuple[str, int]:
    """(reward_mode, episode_len) a trial's env ran with: its settings over its preset's over the defaults."""
    settings = trial.get("settings") or {}
    merged = {**PRESETS.get(settings.get("preset") or "none", {}), **settings}
    return str(merged.get("reward_mode", "paper")), int(merged.get("episode_len", 25))


def reference_returns(sweep: dict, returns=random_returns, episodes: int = REFERENCE_EPISODES) -> dict:
    """A reference policy's return per task and env settings of the trials (reward mode, episode length; no
    perturbation): by default a uniformly random policy, the floor a trained policy should clear; ``returns=
    idle_returns`` the team that stands still. Fixed seed, cached per (task, settings) in the process (a sweep's
    report and its merged report play them once)."""
    out = {}
    for t in sweep.get("trials", []):
        mode, length = _env_settings(t)
        key = f"{t['task']} ({mode} rewards" + (f", {length} steps)" if length != 25 else ")")
        if key in out:
            continue
        ck = (returns.__name__, t["task"], mode, length, episodes, REFERENCE_SEED)
        if ck not in _REFERENCE_CACHE:
            r = returns(t["task"], episodes=episodes, seed=REFERENCE_SEED, reward_mode=mode, max_cycles=length)
            _REFERENCE_CACHE[ck] = (float(r.mean()), float(r.std()))
        mean, std = _REFERENCE_CACHE[ck]
        out[key] = {"task": t["task"], "reward_mode": mode, "episode_len": length, "mean": mean, "std": std,
                    "episodes": episodes, "seed": REFERENCE_SEED}
    return out


def _by_task(ref: dict) -> dict:
    """{task: reference} for the tasks with one env setting (a task run with two has no single reference line)."""
    tasks: dict = {}
    for v in ref.values():
        tasks.setdefault(v["task"], []).append(v)
    return {k: v[0] for k, v in tasks.items() if len(v) == 1}


def code_versions(trials) -> dict:
    """{code version: number of trials} ("<commit>", "<commit> (dirty)", "unknown": from before runs were tagged)."""
    out: dict = {}
    for t in trials:
        for v in t.code_versions:
            out[v] = out.get(v, 0) + 1
    return dict(sorted(out.items()))


def still_text(plot_files: list) -> str:
    """What the stand-still reference means; the frontier plot is named only when this report drew one."""
    frontier = any(Path(p).name.startswith("frontier_") for p in plot_files)
    return ("Every agent takes no-op every step. It reads nothing, so no perturbation changes its return: a "
            "policy that stops when its input is perturbed gets this under any attack ("
            + ("the x on the frontier plot, " if frontier else "") +
            "one end of the coin-flip segment, S in the margin over the mixture).")


def _reference_md(ref: dict, who: str, text: str = "") -> str:
    if not ref:
        return ""
    L = ["", f"## Reference: {who}", "", *([text, ""] if text else []),
         "| task | return (mean ± std over episodes) | episodes |", "|---|---|---|"]
    for k, v in ref.items():
        L.append(f"| {k} | {v['mean']:.2f} ± {v['std']:.2f} | {v['episodes']} |")
    return "\n".join(L) + "\n"


def _seeds(seeds) -> str:
    return "all" if seeds is None else ",".join(map(str, seeds))


def _report_md(sweep, uri, data, grid, table_list, stat_rows, stat_files, plot_files, out: Path,
               robust_md: str = "") -> str:
    c = data["counts"]
    L = [f"# Sweep report: {sweep.get('name')}", ""]
    if data.get("sources"):  # a merged report: its trials come from earlier reports' records
        L += [f"- merged from {len(data['sources'])} chunk report(s) of the sweep (their `{RECORDS_FILE}`):"]
        L += [f"  - `{s['path']}`: {s['trials']} trials, seeds {_seeds(s['seeds'])}, parent run "
              f"`{s['parent_run_id']}`, code {', '.join(f'`{v}`' for v in s.get('code_versions') or [UNKNOWN])}"
              for s in data["sources"]]
    else:
        L += [f"- MLflow experiment: `{sweep.get('experiment')}` (id {data['experiment_id']}), parent run "
              f"`{sweep.get('parent_run_id')}`", f"- tracking URI: `{uri}`"]
    versions = code_versions(data["trials"])
    L.append("- code version (git commit of each trial's training; `unknown`: trained before runs were tagged "
             "with it): " + (", ".join(f"`{v}` ({k} trial{'s' if k != 1 else ''})" for v, k in versions.items())
                             or "no trials"))
    if data.get("version_warning"):
        L.append(f"- **warning**: {data['version_warning'].removeprefix('rma3c-ray: warning: ')}")
    L += [f"- generated: {_dt.datetime.now(_dt.timezone.utc).isoformat(timespec='seconds')}", "",
         "## Trials", "",
         f"- trials in sweep.json: {c['expected']}; trial runs found in MLflow: {c['runs_found']}",
         f"- used (FINISHED): **{c['finished_used']}**; missing or unfinished (not used): "
         f"**{c['missing_or_unfinished']}**"]
    if c.get("chi_only_left_out"):
        L.append(f"- left out: {c['chi_only_left_out']} run(s) trained only for their chi\\* adversaries "
                 "(`sweep --train-chi`; another chunk reports those trials)")
    if c["extra_not_in_sweep_json"]:
        L.append(f"- trial runs not listed in sweep.json (used if FINISHED): {c['extra_not_in_sweep_json']}")
    if c["duplicate_finished"]:
        L.append(f"- trials with several FINISHED runs (the latest is used): {c['duplicate_finished']}")
    collapsed = [t for t in data["trials"] if t.adversary_collapsed]
    if collapsed:
        rma3c = sum(1 for t in data["trials"] if t.algo == "rma3c")
        L.append(f"- RMA3C trials whose adversary collapsed to a constant +-d shift during training: "
                 f"**{len(collapsed)} of {rma3c}** ({', '.join(formatting.md_escape(t.key) for t in collapsed[:10])}"
                 f"{', ...' if len(collapsed) > 10 else ''}). Their training return is measured under a shift the "
                 f"actor can undo, not under a working adversary: read their test rows (clean, N, chi*, "
                 f"best response) instead")
    if data["missing"]:
        L += ["", "| trial | status |", "|---|---|"]
        for m in data["missing"][:MAX_MISSING_LISTED]:
            L.append(f"| {formatting.md_escape(m['key'])} | {m['status']} |")
        if len(data["missing"]) > MAX_MISSING_LISTED:
            L.append(f"| ... {len(data['missing']) - MAX_MISSING_LISTED} more (see summary.json) | |")
    if data["missing_tests"]:
        L += ["", f"- test evaluations missing for used trials (those cells have a smaller n): "
                  f"**{c['tests_missing']}**", "", "| trial | test mode |", "|---|---|"]
        for m in data["missing_tests"][:MAX_MISSING_LISTED]:
            L.append(f"| {formatting.md_escape(m['key'])} | {m['mode']} |")
        if len(data["missing_tests"]) > MAX_MISSING_LISTED:
            L.append(f"| ... {len(data['missing_tests']) - MAX_MISSING_LISTED} more (see summary.json) | |")
    L += ["", "## Statistics conventions", "",
          "- a seed value is one trial run's number: `train/return_last1000` (mean return of its last "
          "min(1000, all) training episodes) or `test/<mode>/mean` (mean over all its test episodes); returns are "
          "summed over agents and the 25 steps of an episode (paper units)",
          "- table cell: mean over seeds ± std across seeds (sample std, ddof=1) [95% interval], n = seeds; "
          "test cells also give `ep. ±`, the std over all test episodes of all seeds, pooled from each seed's "
          "mean and episode std (the paper's ± is over episodes)",
          "- 95% intervals of a mean over seeds: Student t, mean ± t(0.975, n-1) s / sqrt(n) (none with one seed: "
          "'n=1: no interval'). Not a percentile bootstrap: over 5 seeds that covers 72-84% instead of 95% "
          "(issue 31; Agarwal et al. 2021 keep the bootstrap for aggregates over many runs)",
          "- differences between methods: Welch's interval (Welch-Satterthwaite df) and an exact permutation "
          "p-value; P(improvement) with its bootstrap interval is descriptive",
          "- worst case: per seed, the minimum over its attacks (every test but the clean one); margin over the "
          "mixture: see the robustness table",
          "- threat model: every row is one (d, perturb_scope, d_units); runs from before those settings are "
          "`all`/`abs` (the paper's)",
          f"- {comparison.SMALL_N_NOTE}",
          "- empty cells (`-`): that evaluation was not run or no trial of that method finished", ""]
    if not grid.cells:
        L += ["No finished trial run has results yet.", ""]
    if table_list:
        L += ["## Tables", ""]
        for t in table_list:
            L.append(tables.table_md(t, grid))
            L += [f"Files: [{t.name}.csv]({t.name}.csv), [{t.name}.tex]({t.name}.tex), "
                  f"all cells with CIs in [results.csv](results.csv)", ""]
    if robust_md:
        L += [robust_md, f"Files: [{robustness.ROBUSTNESS_NAME}.csv]({robustness.ROBUSTNESS_NAME}.csv)", ""]
    if stat_rows:
        L += [comparison.stats_md(stat_rows, grid).replace("### ", "## ", 1),
              "Files: " + ", ".join(f"[{p.name}]({p.name})" for p in stat_files), ""]
    if plot_files:
        L += ["## Plots", ""]
        for p in plot_files:
            L += [f"![{p.stem}]({p.relative_to(out).as_posix()})", ""]
    return "\n".join(L)
