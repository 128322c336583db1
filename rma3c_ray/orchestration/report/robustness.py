"""The robustness table: every method's clean and worst-case return over the attack suite, and its margin over
the mixture of MADDPG and a team that stands still."""

from __future__ import annotations

import csv
import io
import math

from rma3c_ray.orchestration.report import stats
from rma3c_ray.orchestration.report.cells import (Grid, REFERENCE_METHOD, TASK_LABELS, THREAT_COLUMNS, eval_label,
                                                  setting_key)
from rma3c_ray.orchestration.report.data import CLEAN, WORST
from rma3c_ray.orchestration.report.tables import LEGEND, cell_md, threat_caption, threat_label
from rma3c_ray.orchestration.report.formatting import ci_cells, ci_nums, ci_text, fmt, fmt_d, md_escape, md_method, num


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


def seed_pairs(grid: Grid, rk, method) -> tuple[list, list]:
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
    if seed_pairs(grid, rk, REFERENCE_METHOD)[0]:
        return rk
    cands = [r for r in grid.rows if r != rk and setting_key(r) == setting_key(rk)
             and seed_pairs(grid, r, REFERENCE_METHOD)[0]]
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
        clean_m, worst_m = seed_pairs(grid, rk, m)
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
        clean_p, worst_p = seed_pairs(grid, pref, REFERENCE_METHOD)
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
    return f"{r['margin']:+.2f} {ci_text(r['ci'])} ({note}df {fmt(r['df'], 1)}; {verdict})"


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
    differ = [f"{md_escape(rk[0])} {md_method(m)}" for rk, m, c in per if c.tags_differ]
    lines = []
    if len(sets) == 1:
        lines.append(f"Worst case: per seed, the minimum over {', '.join(eval_label(t, 'md') for t in sets.pop())} "
                     "(every test but the clean one; best response is already the worst of its restarts).")
    else:
        lines.append("Worst case: per seed, the minimum over the attacks that row has (every test but the clean "
                     "one; best response is already the worst of its restarts):")
        lines += [f"- {md_escape(rk[0])}, {TASK_LABELS.get(rk[1], rk[1])}, d = {fmt_d(rk[2])}, {threat_label(rk)},"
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
        vals = [md_escape(rk[0]), TASK_LABELS.get(rk[1], rk[1]), fmt_d(rk[2])] + (
            [md_escape(threat_label(rk))] if grid.show_threat else []) + [md_method(m)]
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
        row = [rk[0], rk[1], fmt_d(rk[2]), m]
        for e in evals:
            c = cells.get(e)
            row += ["", "", "", "", ""] if c is None else [num(c.mean), num(c.std_seeds), str(c.n), *ci_cells(c.ci)]
        row.append(";".join(cells[WORST].tags) if WORST in cells else "")
        if ms:
            r = ms.get((rk, m)) or {}
            if r.get("margin") is None:
                row += ["", "", "", "", r.get("case") or r.get("why", ""), "", r.get("reference", "")]
            else:
                row += [num(r["margin"]), *ci_nums(r["ci"]), num(r["df"]), r["case"], num(r["line"]),
                        r["reference"]]
        w.writerow(row + [rk[3], rk[4]])
    return buf.getvalue()
