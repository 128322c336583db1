"""The report's statistics against values worked out by hand (issue 31): Student t intervals, Welch's interval,
the exact permutation p-value, the margin over the MADDPG / stand-still mixture, the worst case over a data-driven
attack suite, threat-model rows, and the code version of a run (git) with the merge's warning. No Ray, no
training; the two report builds here have no planned trials, so no reference rollouts either."""

from __future__ import annotations

import json
import math
import subprocess
from pathlib import Path
from types import SimpleNamespace

import pytest

from rma3c_ray.orchestration.report import stats
from rma3c_ray.orchestration.report.data import TrialResult

# ---------------------------------------------------------------------------------------------- t and Welch


@pytest.mark.unit
def test_t_interval_by_hand():
    # [1..5]: mean 3, s = sqrt(2.5) = 1.58114, t(0.975, 4) = 2.77645, half width 2.77645 * 1.58114 / sqrt(5)
    lo, hi = stats.t_interval([1, 2, 3, 4, 5])
    assert stats.t_quantile(4) == pytest.approx(2.7764451, rel=1e-7)
    assert (hi - lo) / 2 == pytest.approx(1.9632432, rel=1e-7)
    assert (lo + hi) / 2 == pytest.approx(3.0)
    # two seeds {0, 2}: s = sqrt(2), t(0.975, 1) = 12.7062, half width 12.7062 * sqrt(2) / sqrt(2)
    assert stats.t_interval([0.0, 2.0]) == pytest.approx((1 - 12.7062047, 1 + 12.7062047), rel=1e-7)
    assert stats.t_interval([5.0]) is None  # one seed: no interval
    assert stats.t_interval([2.0, 2.0, 2.0]) == (2.0, 2.0)
    assert stats.t_interval([1.0, float("nan"), 3.0]) == stats.t_interval([1.0, 3.0])  # NaN seeds are dropped


@pytest.mark.unit
def test_welch_interval_by_hand():
    # x = [1..5]: mean 3, s^2 = 2.5, n 5; y = [2, 4, 6]: mean 4, s^2 = 4, n 3
    # v_x = 2.5 / 5 = 0.5, v_y = 4 / 3; se = sqrt(11 / 6); df = (11/6)^2 / (0.5^2 / 4 + (4/3)^2 / 2) = 3.53285
    w = stats.welch_interval([1, 2, 3, 4, 5], [2, 4, 6])
    se = math.sqrt(0.5 + 4 / 3)
    df = (0.5 + 4 / 3) ** 2 / (0.25 / 4 + (16 / 9) / 2)
    assert w["diff"] == pytest.approx(-1.0) and w["se"] == pytest.approx(se) and w["df"] == pytest.approx(df)
    assert df == pytest.approx(3.5328467, rel=1e-7)
    assert w["t"] == pytest.approx(-1.0 / se)
    half = 2.9274053 * se  # t(0.975, 3.53285)
    assert w["ci"] == pytest.approx((-1.0 - half, -1.0 + half), rel=1e-6)
    from scipy.stats import ttest_ind  # an independent implementation of the same test

    ref = ttest_ind([1, 2, 3, 4, 5], [2, 4, 6], equal_var=False)
    assert w["p"] == pytest.approx(float(ref.pvalue), rel=1e-9) and w["df"] == pytest.approx(float(ref.df))
    # from summaries (a paper's mean ± std over its n runs): the same numbers
    s = stats.welch_from_summary(3.0, math.sqrt(2.5), 5, 4.0, 2.0, 3)
    assert s["ci"] == pytest.approx(w["ci"]) and s["p"] == pytest.approx(w["p"])
    assert stats.welch_interval([1.0], [1.0, 2.0]) is None
    with pytest.raises(ValueError, match="at least 2"):
        stats.welch_from_summary(0.0, 1.0, 1, 0.0, 1.0, 5)
    # no spread on either side: the difference is exact
    same = stats.welch_interval([1.0, 1.0], [3.0, 3.0])
    assert same["ci"] == (-2.0, -2.0) and same["p"] == 0.0


@pytest.mark.unit
def test_welch_satterthwaite_df():
    assert stats.welch_df([(1.0, 4), (1.0, 4)]) == pytest.approx(8.0)  # equal parts: df adds up
    assert stats.welch_df([(1.0, 4), (0.0, 1)]) == pytest.approx(4.0)  # a part without variance adds nothing
    assert math.isnan(stats.welch_df([(0.0, 4)]))


@pytest.mark.unit
def test_permutation_p_value_by_hand():
    # pooled {1, 2, 3, 4, 5}, x takes 2 of them: C(5, 2) = 10 splits; diff(x = {a, b}) = (5 (a + b) - 30) / 6,
    # |diff| >= |diff observed| = 2.5 only for a + b = 3 ({1, 2}, the observed) or 9 ({4, 5}): p = 2 / 10
    r = stats.permutation_test([1, 2], [3, 4, 5])
    assert r == {"p": pytest.approx(0.2), "method": "exact permutation", "splits": 10}
    # 5 seeds against 5 that do not overlap: 2 of the 252 splits are as extreme
    assert stats.permutation_test([1, 2, 3, 4, 5], [6, 7, 8, 9, 10])["p"] == pytest.approx(2 / 252)
    # {1, 3} vs {2, 4}: pooled {1, 2, 3, 4}, 6 splits; x's sums 3, 4, 5, 5, 6, 7 give diff = sum - 5 =
    # -2, -1, 0, 0, 1, 2; observed -1: |diff| >= 1 in 4 of the 6
    assert stats.permutation_test([1, 3], [2, 4])["p"] == pytest.approx(4 / 6)
    assert stats.permutation_test([1.0, 1.0], [1.0, 1.0])["p"] == 1.0
    # beyond the enumeration limit: the exact Mann-Whitney U test; U = 0 of 3 vs 3: p = 2 / C(6, 3) = 0.1
    mw = stats.permutation_test([1, 2, 3], [4, 5, 6], max_splits=1)
    assert mw["method"] == "exact Mann-Whitney U" and mw["p"] == pytest.approx(0.1)
    assert stats.permutation_test([], [1.0]) is None


# ---------------------------------------------------------------------------------------------- the mixture

P_CLEAN, P_WORST, S, S_SE = [-480.0, -500.0], [-1300.0, -1340.0], -690.0, 3.0  # C_P = -490, W_P = -1320


@pytest.mark.unit
def test_mixture_line_ends():
    assert stats.mixture_line(-490.0, -490.0, -1320.0, S) == pytest.approx(-1320.0)  # t = 0: MADDPG
    assert stats.mixture_line(S, -490.0, -1320.0, S) == pytest.approx(S)  # t = 1: standing still
    # halfway in clean return is halfway in worst case: (-1320 + -690) / 2
    assert stats.mixture_line(-590.0, -490.0, -1320.0, S) == pytest.approx(-1005.0)


@pytest.mark.unit
def test_margin_over_the_mixture_by_hand():
    from scipy.stats import t

    clean, worst = [-600.0, -620.0, -610.0], [-800.0, -780.0, -790.0]
    r = stats.mixture_margin(clean, worst, P_CLEAN, P_WORST, S, still_se=S_SE, still_df=1999)
    # L(-610) = -1320 + (-490 + 610) / (-490 + 690) * (-690 + 1320) = -1320 + 0.6 * 630 = -942: margin 152
    assert r["case"] == "segment" and r["line"] == pytest.approx(-942.0) and r["margin"] == pytest.approx(152.0)
    # per seed, slope dL/dc = -630 / 200 = -3.15: L(-600) = -973.5, L(-620) = -910.5, L(-610) = -942
    # margins 173.5, 130.5, 152: variance 462.25, over n = 3
    a = 462.25 / 3
    # the line at -610 from each MADDPG seed alone: -1300 + 130/210 * 610 and -1340 + 110/190 * 650
    l1, l2 = -1300 + 130 / 210 * 610, -1340 + 110 / 190 * 650
    b = (l1 - l2) ** 2 / 2 / 2
    # S: dL/dS = (C_P - c)(C_P - W_P) / (C_P - S)^2 = 120 * 830 / 200^2 = 2.49
    c = 2.49 ** 2 * S_SE ** 2
    df = (a + b + c) ** 2 / (a ** 2 / 2 + b ** 2 / 1 + c ** 2 / 1999)
    assert r["se"] == pytest.approx(math.sqrt(a + b + c)) and r["df"] == pytest.approx(df)
    half = t.ppf(0.975, df) * math.sqrt(a + b + c)
    assert r["ci"] == pytest.approx((152.0 - half, 152.0 + half))
    assert r["ci"][0] > 0  # robust beyond the coin flip here


@pytest.mark.unit
def test_margin_outside_the_segment_says_what_it_compares_with():
    # cleaner than MADDPG: the margin is W_m - W_P, Welch: se^2 = 200/2 + 800/2, df = 500^2 / (100^2 + 400^2)
    up = stats.mixture_margin([-470.0, -460.0], [-1200.0, -1220.0], P_CLEAN, P_WORST, S, S_SE, 1999)
    assert up["case"] == "above_p" and up["margin"] == pytest.approx(110.0)
    assert up["se"] == pytest.approx(math.sqrt(500.0)) and up["df"] == pytest.approx(500 ** 2 / (100 ** 2 + 400 ** 2))
    # worse clean than standing still: the margin is W_m - S, se^2 = 200/2 + 3^2
    down = stats.mixture_margin([-700.0, -710.0], [-900.0, -920.0], P_CLEAN, P_WORST, S, S_SE, 1999)
    assert down["case"] == "below_still" and down["margin"] == pytest.approx(-220.0)
    assert down["se"] == pytest.approx(math.sqrt(109.0))
    assert down["df"] == pytest.approx(109 ** 2 / (100 ** 2 / 1 + 81 / 1999))
    # MADDPG no better clean than standing still: no segment to compare with
    none = stats.mixture_margin([-600.0], [-800.0], [-700.0, -720.0], [-900.0, -950.0], S)
    assert none["case"] == "no_segment" and none["margin"] is None
    # one seed: the margin, no interval
    one = stats.mixture_margin([-610.0], [-790.0], P_CLEAN, P_WORST, S)
    assert one["margin"] == pytest.approx(152.0) and one["ci"] is None
    with pytest.raises(ValueError, match="paired"):
        stats.mixture_margin([-600.0, -610.0], [-800.0], P_CLEAN, P_WORST, S)


# ---------------------------------------------------------------------------------------------- tables


def _trial(group, algo, seed, metrics, **kw):
    return TrialResult(key=f"{group}.{algo}.{seed}.{kw.get('perturb_scope', 'all')}", run_id=f"r{seed}", group=group,
                 algo=algo, task="cn", seed=seed, train_mode="none", d=1.0, metrics=metrics, **kw)


def _suite(clean, worst):
    return {"test/none/mean": clean, "test/noise/mean": worst + 50, "test/best_response/mean": worst}


@pytest.mark.unit
def test_worst_case_is_the_minimum_over_a_data_driven_suite():
    from rma3c_ray.orchestration.report import cells, robustness

    m = {"test/none/mean": -500.0, "test/mad/mean": -600.0, "test/critic/mean": -650.0,
         "test/random_vertex/mean": -560.0, "test/best_response/mean": -700.0,
         "test/best_response_r0/mean": -990.0,  # a restart: inside best_response's minimum, never a column
         "test/best_response_r1/mean": -700.0, "test/zz_new/mean": -720.0}  # an attack the report never heard of
    t = _trial("g", "maddpg", 0, m)
    assert t.test_tags() == ["none", "random_vertex", "mad", "critic", "best_response", "zz_new"]
    assert t.worst() == (-720.0, ["random_vertex", "mad", "critic", "best_response", "zz_new"])
    grid = cells.Grid.build([t, _trial("g", "maddpg", 1, dict(m, **{"test/zz_new/mean": -500.0}))])
    assert grid.evaluations == ["train", "none", "random_vertex", "mad", "critic", "best_response", "zz_new", "worst"]
    cell = grid.get(grid.rows[0], "MADDPG", "worst")
    assert cell.values == [-720.0, -700.0] and cell.mean == -710.0
    md = robustness.robustness_md(grid)
    assert "| clean | random vertex | MAD (PGD on KL) | critic PGD | best response | zz new | worst case |" in md
    assert "r0" not in md and "minimum over random vertex, MAD (PGD on KL), critic PGD, best response, zz new" in md


@pytest.mark.unit
def test_threat_models_never_share_a_row():
    from rma3c_ray.orchestration.report import cells, robustness, tables

    trials = [_trial("g", "maddpg", s, _suite(-500.0 - s, -900.0 - s), perturb_scope=scope, d_units=units)
              for s in range(2) for scope, units in (("all", "abs"), ("informative", "std"))]
    grid = cells.Grid.build(trials)
    assert [rk[3:] for rk in grid.rows] == [("all", "abs"), ("informative", "std")] and grid.show_threat
    assert all(c.n == 2 for c in grid.cells.values())
    t = next(t for t in tables.build_tables(grid) if t.name == "table4_test_clean")
    md = tables.table_md(t, grid)
    assert "| task | threat (scope/units) | MADDPG |" in md and "| CN | informative/std |" in md
    assert "| g | CN | 1 | all/abs | MADDPG |" in robustness.robustness_md(grid)
    rows = tables.results_csv(grid).splitlines()
    assert rows[0].endswith(",perturb_scope,d_units") and sum(r.endswith(",informative,std") for r in rows) == 4
    # one threat model: said once, in the caption
    one = cells.Grid.build([x for x in trials if x.perturb_scope == "all"])
    t1 = next(t for t in tables.build_tables(one) if t.name == "table4_test_clean")
    assert "threat model: perturb\\_scope all, d\\_units abs" in tables.table_md(t1, one)


def _mixture_grid():
    """MADDPG in group 'paper', a variant's RMA3C in its own group (the robust sweep's layout)."""
    from rma3c_ray.orchestration.report import cells

    trials = [_trial("paper", "maddpg", s, _suite(c, w)) for s, (c, w) in enumerate(zip(P_CLEAN, P_WORST))]
    trials += [_trial("variant", "rma3c", s, _suite(c, w)) for s, (c, w) in
               enumerate(zip([-600.0, -620.0, -610.0], [-800.0, -780.0, -790.0]))]
    return cells.Grid.build(trials)


@pytest.mark.unit
def test_robustness_table_margin_column_by_hand():
    from rma3c_ray.orchestration.report import comparison, robustness

    grid = _mixture_grid()
    still = {"cn": {"mean": S, "std": S_SE * math.sqrt(2000), "episodes": 2000}}
    ms = robustness.margins(grid, still)
    variant = ms[(("variant", "cn", 1.0, "all", "abs"), "RMA3C")]
    assert variant["reference"] == "paper" and variant["margin"] == pytest.approx(152.0)
    ref = stats.mixture_margin([-600.0, -620.0, -610.0], [-800.0, -780.0, -790.0], P_CLEAN, P_WORST, S, S_SE, 1999)
    assert variant["ci"] == pytest.approx(ref["ci"])
    assert ms[(("paper", "cn", 1.0, "all", "abs"), "MADDPG")]["why"] == "P of the mixture"
    md = robustness.robustness_md(grid, still)
    assert "margin over the mixture [95% CI]" in md
    lo, hi = ref["ci"]
    assert f"| +152.00 [{lo:.2f}, {hi:.2f}] (df {ref['df']:.1f}; **above 0**) |" in md
    head, *rows = robustness.robustness_csv(grid, still).splitlines()
    assert "margin,margin_ci95_low,margin_ci95_high,margin_df,margin_case" in head
    # the variant's RMA3C is compared with MADDPG of the other group, named in brackets
    s = [r for r in comparison.build_stats(grid) if r["evaluation"] == "worst"]
    assert [(r["group"], r["baseline"], r["baseline_group"]) for r in s] == [("variant", "MADDPG", "paper")]
    w = stats.welch_interval([-800.0, -780.0, -790.0], P_WORST)
    assert s[0]["diff_ci95"] == pytest.approx(w["ci"]) and s[0]["permutation_p"] == pytest.approx(
        stats.permutation_test([-800.0, -780.0, -790.0], P_WORST)["p"])
    assert "| variant | CN | worst case | MADDPG [paper] |" in comparison.stats_md(s, grid)


@pytest.mark.unit
def test_frontier_draws_the_mixture_segment_and_the_references(tmp_path, monkeypatch):
    from matplotlib.axes import Axes

    from rma3c_ray.orchestration.report.plots import robustness_frontier

    drawn, scattered = [], []
    plot, scatter = Axes.plot, Axes.scatter
    monkeypatch.setattr(Axes, "plot", lambda self, *a, **k: drawn.append((a, k)) or plot(self, *a, **k))
    monkeypatch.setattr(Axes, "scatter", lambda self, *a, **k: scattered.append((a, k)) or scatter(self, *a, **k))
    files = robustness_frontier(_mixture_grid(), tmp_path, random={"cn": -680.0}, still={"cn": S})
    assert [f.name for f in files] == ["frontier_cn.png"]
    seg = [(a, k) for a, k in drawn if str(k.get("label", "")).startswith("coin flip")]
    assert len(seg) == 1
    (xs, ys), _ = seg[0]
    assert xs == pytest.approx([S, -490.0]) and ys == pytest.approx([S, -1320.0])  # (S, S) to (C_P, W_P)
    labels = {k.get("label") for _, k in scattered}
    assert {"random policy (any attack)", "stand still (no-op; any attack)"} <= labels
    drawn.clear()
    (tmp_path / "b").mkdir()
    robustness_frontier(_mixture_grid(), tmp_path / "b", random={"cn": -680.0})  # no S: no segment
    assert not [k for _, k in drawn if str(k.get("label", "")).startswith("coin flip")]


@pytest.mark.unit
def test_frontier_has_one_panel_per_budget_each_with_its_own_maddpg_segment(tmp_path, monkeypatch):
    """Four budgets in one panel hid which coin-flip segment a point is to be read against: each budget is a panel
    of the one figure, with the segment of that budget's MADDPG and only that budget's methods."""
    from matplotlib.axes import Axes

    from rma3c_ray.orchestration.report import cells
    from rma3c_ray.orchestration.report.plots import robustness_frontier

    def trial(group, algo, seed, d, clean, worst):
        return TrialResult(key=f"{group}.{algo}.{seed}.{d}", run_id=f"r{group}{algo}{seed}{d}", group=group, algo=algo,
                           task="cn", seed=seed, train_mode="none", d=d, metrics=_suite(clean, worst))

    trials = []
    for d, (cp, wp, cv, wv) in {0.1: (-540.0, -560.0, -580.0, -590.0), 0.25: (-540.0, -600.0, -610.0, -640.0)}.items():
        trials += [trial("clean", "maddpg", s, d, cp + s, wp - s) for s in range(3)]
        trials += [trial("variant", "rma3c", s, d, cv + s, wv - s) for s in range(3)]
    drawn = []
    plot = Axes.plot
    monkeypatch.setattr(Axes, "plot", lambda self, *a, **k: drawn.append((self, a, k)) or plot(self, *a, **k))
    files = robustness_frontier(cells.Grid.build(trials), tmp_path, random={"cn": -680.0}, still={"cn": S})
    assert [f.name for f in files] == ["frontier_cn.png"]
    segs = [(ax, a) for ax, a, k in drawn if str(k.get("label", "")).startswith("coin flip")]
    assert len(segs) == 2 and segs[0][0] is not segs[1][0]  # one segment per panel
    ends = sorted((xs[1], ys[1]) for _, (xs, ys) in segs)
    assert ends == [pytest.approx((-539.0, -601.0)), pytest.approx((-539.0, -561.0))]  # each budget's MADDPG mean
    assert sorted(ax.get_title() for ax, _ in segs) == ["CN, d = 0.1", "CN, d = 0.25"]


# ---------------------------------------------------------------------------------------------- reading runs


@pytest.mark.unit
def test_runs_are_read_with_their_threat_model_code_version_and_restarts():
    from rma3c_ray.orchestration.report.data import _trial_from_run, metric_key

    assert metric_key("random-vertex") == "random_vertex" and metric_key("noise+chi*") == "noise_chistar"
    run = SimpleNamespace(info=SimpleNamespace(run_id="abc"), data=SimpleNamespace(
        tags={"algo": "maddpg", "task": "cn", "seed": "1", "d": "0.1", "git_commit": "f" * 40, "git_dirty": "true"},
        params={"perturb_scope": "informative", "d_units": "std"},
        metrics={"test/none/mean": -1.0, "test/best_response/mean": -3.0, "test/best_response_r0/mean": -3.0,
                 "test/random_vertex/mean": -2.0, "test/by_hand/mean": -9.0}))
    t = _trial_from_run(run, "k", {"eval_modes": ["none", "best-response", "random-vertex"]})
    assert (t.perturb_scope, t.d_units, t.git_commit, t.git_dirty) == ("informative", "std", "f" * 40, "true")
    assert "test/best_response_r0/mean" in t.metrics and "test/by_hand/mean" not in t.metrics
    assert t.worst() == (-3.0, ["random_vertex", "best_response"])
    assert t.code_versions == ["f" * 40 + " (dirty)"]
    old = SimpleNamespace(info=SimpleNamespace(run_id="x"), data=SimpleNamespace(
        tags={"algo": "maddpg", "task": "cn", "seed": "0"}, params={}, metrics={}))
    o = _trial_from_run(old, "k0", {})  # a run from before both: the paper's threat model, version unknown
    assert (o.perturb_scope, o.d_units, o.git_commit) == ("all", "abs", "unknown")


def _records(path, commit, dirty, seed):
    from rma3c_ray.orchestration.report.records import RECORDS_FORMAT

    run = {"key": f"g.maddpg-cn-s{seed}", "run_id": f"r{seed}", "group": "g", "algo": "maddpg", "task": "cn",
           "seed": seed, "train_mode": "none", "d": 1.0, "metrics": {"test/none/mean": -500.0 - seed}}
    if commit is not None:  # None: a trials.json from before the version field
        run.update(git_commit=commit, git_dirty=dirty)
    path.mkdir()
    (path / "trials.json").write_text(json.dumps({
        "format": RECORDS_FORMAT, "sweep": "s", "planned": [], "counts": {}, "missing": [], "missing_tests": [],
        "runs": [run]}))
    return str(path / "trials.json")


@pytest.mark.unit
def test_merge_warns_once_about_different_or_dirty_code(tmp_path, capsys):
    from rma3c_ray.cli import main

    a = _records(tmp_path / "a", "a" * 40, "false", 0)
    b = _records(tmp_path / "b", "b" * 40, "true", 1)
    old = _records(tmp_path / "old", None, None, 2)
    same = _records(tmp_path / "same", "a" * 40, "false", 3)
    assert main(["report", "--merge", a, b, old, "--out", str(tmp_path / "m")]) == 0
    err = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert len(err) == 1 and err[0].startswith("rma3c-ray: warning: ")
    assert "different commits and dirty checkouts" in err[0]
    assert f"{a}: {'a' * 40}" in err[0] and f"{b}: {'b' * 40} (dirty)" in err[0] and f"{old}: unknown" in err[0]
    merged = json.loads((tmp_path / "m" / "trials.json").read_text())
    assert sorted(r["git_commit"] for r in merged["runs"]) == ["a" * 40, "b" * 40, "unknown"]
    md = (tmp_path / "m" / "report.md").read_text()
    assert "**warning**" in md and f"`{'b' * 40} (dirty)` (1 trial)" in md
    summary = json.loads((tmp_path / "m" / "summary.json").read_text())
    assert summary["code_versions"] == {"a" * 40: 1, "b" * 40 + " (dirty)": 1, "unknown": 1}
    # one clean commit: no warning
    assert main(["report", "--merge", a, same, "--out", str(tmp_path / "m2")]) == 0
    assert "warning" not in capsys.readouterr().err


# ---------------------------------------------------------------------------------------------- git


def _git(where, *args):
    subprocess.run(["git", "-C", str(where), "-c", "user.name=t", "-c", "user.email=t@example.com", *args],
                   check=True, capture_output=True)


@pytest.mark.integration
def test_code_version_with_and_without_git(tmp_path, monkeypatch):
    from rma3c_ray.runs.tracking import code_version

    monkeypatch.setenv("GIT_CEILING_DIRECTORIES", str(tmp_path))  # never the checkout tmp_path may sit in
    plain = tmp_path / "plain"
    plain.mkdir()
    assert code_version(plain) == {"git_commit": "unknown", "git_dirty": "unknown"}
    repo = tmp_path / "repo"
    (repo / "pkg").mkdir(parents=True)
    (repo / "pkg" / "mod.py").write_text("x = 1\n")
    _git(repo, "init", "-q")
    _git(repo, "add", ".")
    _git(repo, "commit", "-q", "-m", "one")
    sha = subprocess.run(["git", "-C", str(repo), "rev-parse", "HEAD"], capture_output=True, text=True,
                         check=True).stdout.strip()
    assert code_version(repo / "pkg") == {"git_commit": sha, "git_dirty": "false"}  # the package's checkout
    (repo / "pkg" / "mod.py").write_text("x = 2\n")
    assert code_version(repo / "pkg") == {"git_commit": sha, "git_dirty": "true"}
    assert code_version(repo / "pkg", prefix="resume_") == {"resume_git_commit": sha, "resume_git_dirty": "true"}
    (repo / ".gitignore").write_text(".venv/\n")  # a package installed into a venv inside a checkout
    (repo / ".venv" / "site" / "pkg").mkdir(parents=True)
    assert code_version(repo / ".venv" / "site" / "pkg")["git_commit"] == "unknown"
    monkeypatch.setenv("PATH", str(tmp_path / "no-bin"))  # no git at all
    assert code_version(repo / "pkg") == {"git_commit": "unknown", "git_dirty": "unknown"}


@pytest.mark.integration
def test_what_the_default_store_leaves_in_a_checkout_keeps_it_clean(tmp_path, monkeypatch):
    """The default sqlite store and the lock file its first open leaves beside it (``store_init_lock``) are
    ignored by the project's .gitignore: else every later run in the checkout would be tagged git_dirty."""
    from rma3c_ray.runs.tracking import code_version, store_init_lock

    monkeypatch.setenv("GIT_CEILING_DIRECTORIES", str(tmp_path))
    repo = tmp_path / "repo"
    (repo / "pkg").mkdir(parents=True)
    (repo / "pkg" / "mod.py").write_text("x = 1\n")
    (repo / ".gitignore").write_text((Path(__file__).resolve().parents[1] / ".gitignore").read_text())
    _git(repo, "init", "-q")
    _git(repo, "add", ".")
    _git(repo, "commit", "-q", "-m", "one")
    with store_init_lock(f"sqlite:///{repo / 'mlflow.db'}"):
        (repo / "mlflow.db").write_bytes(b"")
    assert sorted(x.name for x in repo.iterdir()) == [".git", ".gitignore", "mlflow.db", "mlflow.db.init-lock",
                                                      "pkg"]
    assert code_version(repo / "pkg")["git_dirty"] == "false"


@pytest.mark.unit
def test_training_runs_are_tagged_with_the_code_version(tmp_path, monkeypatch):
    """A new run starts with git_commit / git_dirty among its tags; a resume adds resume_git_*: the MLflow calls
    of runs.loop, with MLflow replaced by a recorder (no store, no training)."""
    from rma3c_ray.runs import loop
    from rma3c_ray.runs.tracking import code_version

    calls = []
    fake = SimpleNamespace(
        start_run=lambda **kw: calls.append(("start", kw)) or SimpleNamespace(info=SimpleNamespace(run_id="r1")),
        set_tags=lambda tags: calls.append(("tags", tags)), log_params=lambda p: None,
        delete_tag=lambda k: None)
    monkeypatch.setattr(loop, "mlflow", fake)
    monkeypatch.setattr(loop, "config_params", lambda cfg: {})
    meta = {}
    run_dir = SimpleNamespace(write_meta=meta.update)
    args = SimpleNamespace(algo="maddpg", env="cn", seed=0, perturb="none", tags={"group": "g"}, parent_run_id=None,
                           run_name=lambda: "maddpg-cn-s0-none", episodes=10, tracking_uri="sqlite:///x.db",
                           experiment="e", mlflow_state=False)
    loop._start_mlflow_run(args, run_dir, "0", {}, None, None)
    version = code_version()
    tags = calls[0][1]["tags"]
    assert tags["git_commit"] == version["git_commit"] and tags["git_dirty"] == version["git_dirty"]
    assert len(tags["git_commit"]) == 40 or tags["git_commit"] == "unknown"
    calls.clear()
    client = SimpleNamespace(get_run=lambda rid: SimpleNamespace(data=SimpleNamespace(tags={})))
    loop._continue_mlflow_run(client, args, run_dir, {"mlflow_run_id": "r1", "episodes": 10}, None)
    added = next(kw for what, kw in calls if what == "tags")
    assert added["resume_git_commit"] == version["git_commit"]
