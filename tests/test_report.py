"""``rma3c-ray report``: statistics against hand-worked values, and a report of a real (sqlite) MLflow store."""

from __future__ import annotations

import argparse
import csv
import json
import math

import numpy as np
import pytest

from conftest import has_reference_line
from rma3c_ray.errors import UserError
from rma3c_ray.orchestration.report import stats

pytestmark = pytest.mark.unit


@pytest.fixture(scope="module", autouse=True)
def _short_stand_still():
    """The stand-still reference over 300 episodes here (2000 in a real report: 23 s per task on 2 cores, and
    these reports have three tasks); the tests compare it with idle_returns over the episodes it states."""
    from rma3c_ray.orchestration.report import build

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(build, "STILL_EPISODES", 300)
        yield

# ---------------------------------------------------------------------------------------------- statistics


def test_prob_improvement_hand_values():
    # pairs (x_i, y_j): 1v2 1v2 -> 0, 0; 2v2 2v2 -> 1/2, 1/2; 3v2 3v2 -> 1, 1: 3 / 6
    assert stats.prob_improvement([1, 2, 3], [2, 2]) == pytest.approx(0.5)
    assert stats.prob_improvement([3, 4], [1, 2]) == 1.0
    assert stats.prob_improvement([1, 2], [3, 4]) == 0.0
    # 1v2 0, 1v3 0, 2v2 1/2, 2v3 0 -> 0.5 / 4
    assert stats.prob_improvement([1, 2], [2, 3]) == pytest.approx(0.125)
    assert stats.prob_improvement([7], [7]) == 0.5
    assert math.isnan(stats.prob_improvement([], [1]))


def test_relative_improvement_hand_values():
    assert stats.relative_improvement(-400.0, -500.0) == pytest.approx(20.0)  # less negative = better
    assert stats.relative_improvement(-600.0, -500.0) == pytest.approx(-20.0)
    assert stats.relative_improvement(3.0, 2.0) == pytest.approx(50.0)
    assert math.isnan(stats.relative_improvement(1.0, 0.0))
    assert math.isnan(stats.relative_improvement(float("nan"), 1.0))


def test_pooled_std_hand_values():
    # seeds {-1, 1} and {1, 3}: means 0, 2; population stds 1, 1; all four: mean 1, variance (4+0+0+4)/4 = 2
    assert stats.pooled_std([0, 2], [1, 1]) == pytest.approx(math.sqrt(2))
    assert stats.pooled_std([0, 2], [1, 1], [2, 2]) == pytest.approx(math.sqrt(2))
    # unequal sizes {0, 2} and {4}: all three have mean 2, variance (4 + 0 + 4) / 3
    assert stats.pooled_std([1, 4], [1, 0], [2, 1]) == pytest.approx(math.sqrt(8 / 3))
    # sample stds (ddof=1): {0, 2} (s^2 = 2) and {4, 4}: all four mean 2.5, SS = 11, variance 11 / 3
    assert stats.pooled_std([1, 4], [math.sqrt(2), 0], [2, 2], ddof=1) == pytest.approx(math.sqrt(11 / 3))
    rng = np.random.default_rng(0)
    parts = [rng.normal(loc, sc, 50) for loc, sc in ((-10, 2), (-12, 3), (-9, 1))]
    assert stats.pooled_std([p.mean() for p in parts], [p.std() for p in parts], [50] * 3) == pytest.approx(
        np.concatenate(parts).std())
    assert math.isnan(stats.pooled_std([], []))


def test_seed_summary_and_bootstrap_ci():
    s = stats.seed_summary([1, 2, 3])
    assert (s["mean"], s["std"], s["n"]) == (2.0, 1.0, 3)
    one = stats.seed_summary([5.0])
    assert one["n"] == 1 and math.isnan(one["std"])
    assert stats.bootstrap_mean_ci([5.0]) is None  # < 2 seeds: n/a
    assert stats.bootstrap_mean_ci([2.0, 2.0, 2.0]) == (2.0, 2.0)
    # {0, 1}: resampled means are 0, 1/2, 1 with probability 1/4, 1/2, 1/4 -> 2.5% / 97.5% quantiles 0 and 1
    lo, hi = stats.bootstrap_mean_ci([0.0, 1.0])
    assert (lo, hi) == pytest.approx((0.0, 1.0))
    ci = stats.bootstrap_mean_ci([1.0, 2.0, 3.0, 4.0])
    assert 1.0 <= ci[0] < 2.5 < ci[1] <= 4.0
    assert ci == stats.bootstrap_mean_ci([1.0, 2.0, 3.0, 4.0])  # fixed seed
    # every resample of x is above every resample of y
    assert stats.bootstrap_prob_improvement_ci([3, 4], [1, 2]) == pytest.approx((1.0, 1.0))
    assert stats.bootstrap_prob_improvement_ci([3], [1, 2]) is None
    pci = stats.bootstrap_prob_improvement_ci([1, 3, 5], [2, 4])
    assert 0.0 <= pci[0] <= stats.prob_improvement([1, 3, 5], [2, 4]) <= pci[1] <= 1.0


def test_t_band_hand_values():
    mean, lo, hi = stats.t_band(np.array([[0.0, 1.0], [2.0, 1.0]]))
    # column 0: mean 1, sd sqrt(2), half width t_{0.975, 1} * sqrt(2) / sqrt(2) = 12.7062
    assert mean.tolist() == [1.0, 1.0]
    assert hi[0] - mean[0] == pytest.approx(12.7062047, rel=1e-6)
    assert lo[1] == hi[1] == 1.0


def test_method_labels():
    from rma3c_ray.orchestration.report.data import method_label

    assert method_label("rma3c", "none") == "RMA3C"
    assert method_label("maddpg", "none") == "MADDPG"
    assert method_label("maddpg", "noise") == "MADDPG w/ N"
    assert method_label("m3ddpg", "chi*") == "M3DDPG w/ chi*"
    assert method_label("mappo", "chistar") == "MAPPO w/ chi*"
    assert method_label("mappo", "chi*", "tex") == r"MAPPO w/ $\chi^*$"
    assert method_label("maddpg", "noise", "tex") == r"MADDPG w/ $\mathcal{N}$"


# ---------------------------------------------------------------------------------------------- a real store

# (algo, train_mode, task, seeds, test modes logged); seeds' numbers are drawn below
PLAN = [
    ("rma3c", "none", "cn", (0, 1, 2), ("none", "noise", "chistar", "best_response")),
    ("maddpg", "noise", "cn", (0, 1, 2), ("none", "noise", "chistar")),
    ("m3ddpg", "chi*", "cn", (0, 1, 2), ("noise", "chistar")),
    ("rma3c", "none", "et", (0,), ()),
    ("maddpg", "noise", "et", (0,), ()),
    ("rma3c", "none", "cn6", (0, 1), ("chistar",)),
    ("maddpg", "noise", "cn6", (0, 1), ("chistar",)),
]
EPISODES, RUNS = 20, 3
D = 0.25


def _key(algo, mode, task, seed):
    return f"{algo}-{mode.replace('*', 'star')}-{task}-s{seed}"


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    """A sweep record and an MLflow sqlite store filled as the sweep driver does, plus the raw episodes."""
    from mlflow.entities import Metric, RunTag
    from mlflow.tracking import MlflowClient

    root = tmp_path_factory.mktemp("report")
    uri = f"sqlite:///{root / 'mlflow.db'}"
    client = MlflowClient(tracking_uri=uri)
    exp_id = client.create_experiment("sweep-demo", artifact_location=(root / "artifacts").as_uri())
    parent = client.create_run(exp_id, run_name="sweep-demo", tags={"rma3c.role": "sweep"}).info.run_id
    rng = np.random.default_rng(7)
    trials, raw = [], {}
    base = {"rma3c": -400.0, "maddpg": -480.0, "m3ddpg": -470.0}
    for algo, mode, task, seeds, tests in PLAN:
        for seed in seeds:
            key = _key(algo, mode, task, seed)
            # the sweep's planned tests: as logged, except M3DDPG's clean test, which never ran
            planned = [{"chistar": "chi*", "best_response": "best-response"}.get(m, m) for m in tests]
            trials.append({"key": key, "group": "main", "algo": algo, "task": task, "seed": seed,
                           "train_mode": mode, "d": D, "episodes": 1000,
                           "eval_modes": (["none"] if algo == "m3ddpg" else []) + planned})
            tags = {"mlflow.parentRunId": parent, "rma3c.role": "trial", "algo": algo, "task": task,
                    "seed": str(seed), "train_mode": mode, "d": str(D), "group": "main", "trial": key}
            if (algo, task, seed) == ("rma3c", "cn", 1):
                tags["adversary_collapsed"] = "iteration 7"  # as train() tags it
            run = client.create_run(exp_id, run_name=key, tags=tags).info.run_id
            ms, now = [], 0
            lifetime = np.cumsum(rng.integers(8, 12, size=10)) * (seed + 1)  # seeds cover different ranges
            for it in range(10):
                ms.append(Metric("episode_return_mean", float(base[algo] + 10 * it + rng.normal()), now, it))
                ms.append(Metric("episodes_lifetime", float(lifetime[it]), now, it))
            ms.append(Metric("train/return_last1000", float(base[algo] + 50 + rng.normal(0, 5)), now, 0))
            ms.append(Metric("train/episodes_last1000", 1000.0, now, 0))
            for m in tests:
                shift = {"none": 0, "noise": -30, "chistar": -60, "best_response": -80}[m]
                per_run = [rng.normal(base[algo] + shift + seed, 40 + 5 * seed, EPISODES) for _ in range(RUNS)]
                allr = np.concatenate(per_run)
                raw[(algo, mode, task, seed, m)] = allr
                run_means = np.array([r.mean() for r in per_run])
                for f, v in (("mean", allr.mean()), ("std_episodes", allr.std()), ("std_runs", run_means.std()),
                             ("episodes", EPISODES), ("runs", RUNS)):
                    ms.append(Metric(f"test/{m}/{f}", float(v), now, 0))
                ms += [Metric(f"test/{m}/run_mean", float(v), now, i) for i, v in enumerate(run_means)]
            client.log_batch(run, metrics=ms)
            client.set_terminated(run, "FINISHED")
    # a FAILED trial with absurd numbers and a trial still RUNNING: neither may count
    for seed, status in ((3, "FAILED"), (4, "RUNNING")):
        key = _key("maddpg", "noise", "cn", seed)
        trials.append({"key": key, "group": "main", "algo": "maddpg", "task": "cn", "seed": seed,
                       "train_mode": "noise", "d": D, "episodes": 1000})
        run = client.create_run(exp_id, run_name=key, tags={
            "mlflow.parentRunId": parent, "rma3c.role": "trial", "algo": "maddpg", "task": "cn", "seed": str(seed),
            "train_mode": "noise", "d": str(D), "group": "main", "trial": key}).info.run_id
        client.log_batch(run, metrics=[Metric("train/return_last1000", 1e6, 0, 0),
                                       Metric("test/noise/mean", 1e6, 0, 0)], tags=[RunTag("note", "bad")])
        if status == "FAILED":
            client.set_terminated(run, "FAILED")
    trials.append({"key": "mappo-none-cn-s0", "group": "main", "algo": "mappo", "task": "cn", "seed": 0,
                   "train_mode": "none", "d": D, "episodes": 1000})  # never started
    sweep_dir = root / "sweeps_out" / "sweep-demo"
    sweep_dir.mkdir(parents=True)
    record = {"name": "sweep-demo", "experiment": "sweep-demo", "experiment_id": exp_id, "tracking_uri": uri,
              "parent_run_id": parent, "spec": {"name": "sweep-demo"}, "trials": trials}
    (sweep_dir / "sweep.json").write_text(json.dumps(record))
    return {"root": root, "uri": uri, "exp_id": exp_id, "parent": parent, "dir": sweep_dir, "raw": raw,
            "client": client}


def _cli_has_report() -> bool:
    from rma3c_ray.cli import build_parser

    p = build_parser()
    subs = [a for a in p._actions if isinstance(a, argparse._SubParsersAction)]
    return bool(subs) and "report" in subs[0].choices


def _run_report(argv: list[str]) -> int:
    if _cli_has_report():
        from rma3c_ray.cli import main

        return main(argv)
    from rma3c_ray.orchestration.report import add_report_parser

    p = argparse.ArgumentParser(prog="rma3c-ray")
    add_report_parser(p.add_subparsers(dest="command", required=True))
    args = p.parse_args(argv)
    return args.func(args)


@pytest.fixture(scope="module")
def report(store):
    import io
    from contextlib import redirect_stdout

    buf = io.StringIO()
    with redirect_stdout(buf):
        rc = _run_report(["report", str(store["dir"])])
    assert rc == 0
    return {"out": store["dir"] / "report", "stdout": buf.getvalue()}


def _read_csv(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _independent(store):
    """Per (task, method, evaluation): the seed values straight from mlflow.search_runs (FINISHED only)."""
    import mlflow

    old = mlflow.get_tracking_uri()
    mlflow.set_tracking_uri(store["uri"])
    try:
        df = mlflow.search_runs(experiment_ids=[store["exp_id"]],
                                filter_string="attributes.status = 'FINISHED' and tags.`rma3c.role` = 'trial'")
    finally:
        mlflow.set_tracking_uri(old)
    label = {("rma3c", "none"): "RMA3C", ("maddpg", "noise"): "MADDPG w/ N", ("m3ddpg", "chi*"): "M3DDPG w/ chi*"}
    df["method"] = [label[(a, m)] for a, m in zip(df["tags.algo"], df["tags.train_mode"])]
    return df


def test_report_files_and_progress(report):
    out = report["out"]
    names = {p.name for p in out.iterdir()}
    for stem in ("table1_train", "table2_test_noise", "table3_test_chistar", "table4_test_clean", "table5_cn6",
                 "table6_best_response", "stats"):
        assert {f"{stem}.md", f"{stem}.csv", f"{stem}.tex"} <= names, stem
    assert {"report.md", "summary.json", "results.csv"} <= names
    assert "reading 17 trial runs" in report["stdout"] and "wrote " in report["stdout"]
    md = (out / "report.md").read_text()
    assert "missing or unfinished (not used): **3**" in md
    # a finished training whose clean test never ran is named, not just counted as a smaller n
    assert "test evaluations missing for used trials (those cells have a smaller n): **3**" in md
    assert "| m3ddpg-chistar-cn-s0 | none |" in md
    assert "FAILED" in md and "RUNNING" in md and "NOT STARTED" in md
    # the one RMA3C trial tagged adversary_collapsed is named, out of the 6 finished RMA3C trials
    assert "adversary collapsed to a constant +-d shift during training: **1 of 6** (rma3c-none-cn-s1)" in md
    for png in sorted(out.glob("*.png")):
        assert f"]({png.name})" in md
    summary = json.loads((out / "summary.json").read_text())
    assert summary["counts"]["finished_used"] == 15 and summary["counts"]["expected"] == 18
    assert summary["missing_tests"] == [{"key": f"m3ddpg-chistar-cn-s{s}", "mode": "none"} for s in range(3)]
    assert summary["adversary_collapsed"] == {"rma3c-none-cn-s1": "iteration 7"}


def test_table_numbers_match_mlflow(store, report):
    df = _independent(store)
    assert len(df) == 15 and (df["tags.seed"].astype(int) < 3).all()  # the FAILED / RUNNING seeds are out
    out = report["out"]
    checks = [("table1_train.csv", "train/return_last1000", None),
              ("table2_test_noise.csv", "test/noise/mean", "noise"),
              ("table3_test_chistar.csv", "test/chistar/mean", "chistar"),
              ("table4_test_clean.csv", "test/none/mean", "none")]
    for fname, metric, mode in checks:
        rows = {r["task"]: r for r in _read_csv(out / fname)}
        assert "cn6" not in rows  # cn6 has its own table
        sub = df[df["tags.task"] != "cn6"]
        for (task, method), g in sub.groupby(["tags.task", "method"]):
            vals = g[f"metrics.{metric}"].dropna()
            if vals.empty:
                if task in rows and f"{method} mean" in rows[task]:
                    assert rows[task][f"{method} mean"] == ""
                continue
            r = rows[task]
            assert float(r[f"{method} mean"]) == pytest.approx(vals.mean(), rel=1e-12), (fname, task, method)
            assert int(r[f"{method} n"]) == len(vals)
            if len(vals) >= 2:
                assert float(r[f"{method} std_seeds"]) == pytest.approx(vals.std(ddof=1), rel=1e-9)
            else:
                assert r[f"{method} std_seeds"] == ""
            if mode is not None:
                pooled = np.concatenate([store["raw"][(a, m, task, int(s), mode)] for a, m, s in
                                         zip(g["tags.algo"], g["tags.train_mode"], g["tags.seed"])])
                assert float(r[f"{method} std_episodes"]) == pytest.approx(pooled.std(), rel=1e-9)
                assert float(r[f"{method} mean"]) == pytest.approx(pooled.mean(), rel=1e-9)
    clean = {r["task"]: r for r in _read_csv(out / "table4_test_clean.csv")}
    assert "M3DDPG w/ chi* mean" not in clean["cn"]  # never tested clean: no column at all
    six = _read_csv(out / "table5_cn6.csv")
    assert {r["evaluation"] for r in six} == {"train", "chistar", "worst"}  # chi* is its only attack
    g = df[(df["tags.task"] == "cn6") & (df["method"] == "RMA3C")]
    row = next(r for r in six if r["evaluation"] == "chistar")
    assert float(row["RMA3C mean"]) == pytest.approx(g["metrics.test/chistar/mean"].mean(), rel=1e-12)
    br = _read_csv(out / "table6_best_response.csv")
    assert [(r["task"], r["evaluation"]) for r in br][:2] == [("cn", "chistar"), ("cn", "best_response")]


def test_stats_table(store, report):
    df = _independent(store)
    rows = _read_csv(report["out"] / "stats.csv")
    cn = {(r["evaluation"], r["baseline"]): r for r in rows if r["task"] == "cn"}
    r = cn[("noise", "MADDPG w/ N")]
    x = df[(df["tags.task"] == "cn") & (df["method"] == "RMA3C")]["metrics.test/noise/mean"].to_numpy()
    y = df[(df["tags.task"] == "cn") & (df["method"] == "MADDPG w/ N")]["metrics.test/noise/mean"].to_numpy()
    assert float(r["improvement_pct"]) == pytest.approx((x.mean() - y.mean()) / abs(y.mean()) * 100, rel=1e-9)
    wins = np.mean([(a > b) + 0.5 * (a == b) for a in x for b in y])
    assert float(r["p_improvement"]) == pytest.approx(wins)
    assert float(r["rma3c_ci95_low"]) <= x.mean() <= float(r["rma3c_ci95_high"])
    assert float(r["p_improvement_ci95_low"]) <= wins <= float(r["p_improvement_ci95_high"])
    et = next(r for r in rows if r["task"] == "et")  # one seed each: no interval
    assert et["rma3c_ci95_low"] == "n/a" and et["p_improvement_ci95_high"] == "n/a"
    assert et["diff_ci95_low"] == "n/a" and float(et["permutation_p"]) == 1.0  # 1 vs 1: two splits, both as far
    # the difference: Welch's interval and p (scipy's Welch t test, independently), the permutation p by enumeration
    from itertools import combinations

    from scipy.stats import t, ttest_ind

    w = ttest_ind(x, y, equal_var=False)
    se = math.sqrt(x.var(ddof=1) / x.size + y.var(ddof=1) / y.size)
    half = t.ppf(0.975, float(w.df)) * se
    assert float(r["diff"]) == pytest.approx(x.mean() - y.mean(), rel=1e-12)
    assert (float(r["diff_ci95_low"]), float(r["diff_ci95_high"])) == pytest.approx(
        (x.mean() - y.mean() - half, x.mean() - y.mean() + half), rel=1e-9)
    assert float(r["welch_df"]) == pytest.approx(float(w.df)) and float(r["welch_p"]) == pytest.approx(float(w.pvalue))
    z = np.concatenate([x, y])
    splits = [np.mean(z[list(c)]) - np.mean(np.delete(z, list(c))) for c in combinations(range(z.size), x.size)]
    p = np.mean(np.abs(splits) >= abs(x.mean() - y.mean()) - 1e-9)
    assert float(r["permutation_p"]) == pytest.approx(p) and r["permutation_method"] == "exact permutation"


def test_plots_are_valid_pngs(report):
    from matplotlib.image import imread

    out = report["out"]
    pngs = sorted(out.glob("*.png"))
    names = {p.name for p in pngs}
    assert {"curve_cn.png", "robustness_cn.png"} <= names
    assert not any(n.startswith("budget_") for n in names)  # a single d
    for p in pngs:
        data = p.read_bytes()
        assert len(data) > 1000 and data[:8] == b"\x89PNG\r\n\x1a\n", p
        img = imread(p)
        assert img.ndim == 3 and img.shape[0] > 100 and img.shape[1] > 100


def test_artifacts_logged_to_parent(store, report):
    client = store["client"]
    logged = {a.path for a in client.list_artifacts(store["parent"], "report")}
    written = {f"report/{p.name}" for p in report["out"].iterdir() if p.is_file()}
    assert written and written <= logged


def test_budget_study_gets_d_column_and_plot(tmp_path):
    from rma3c_ray.orchestration.report import cells, tables
    from rma3c_ray.orchestration.report.data import TrialResult
    from rma3c_ray.orchestration.report.plots import budget_plots

    trials = []
    for d in (0.1, 0.25, 0.5):
        for algo, mode in (("rma3c", "none"), ("maddpg", "noise")):
            for seed in (0, 1):
                trials.append(TrialResult(key=f"{algo}{d}{seed}", run_id="r", group="budget", algo=algo, task="cn",
                                    seed=seed, train_mode=mode, d=d, metrics={
                                        "train/return_last1000": -400 - 100 * d - seed,
                                        "test/chistar/mean": -450 - 200 * d - seed,
                                        "test/chistar/std_episodes": 10.0}))
    grid = cells.Grid.build(trials)
    t = next(t for t in tables.build_tables(grid) if t.name == "table3_test_chistar")
    assert t.show_d and [r[0][2] for r in t.rows] == [0.1, 0.25, 0.5]
    assert "| task | d | RMA3C | MADDPG w/ N |" in tables.table_md(t, grid)
    files = budget_plots(grid, tmp_path)
    assert [f.name for f in files] == ["budget_cn.png"] and files[0].stat().st_size > 1000


def test_bad_sweep_argument_is_one_line_user_error(store, tmp_path, capsys):
    from rma3c_ray.orchestration.report import resolve_sweep

    bad_json = tmp_path / "broken"
    bad_json.mkdir()
    (bad_json / "sweep.json").write_text("{not json")
    yml = tmp_path / "s.yaml"
    yml.write_text("name: no-such-sweep\ngrid: {}\n")
    noname = tmp_path / "n.yaml"
    noname.write_text("- just a list\n")
    cases = [str(tmp_path / "nope"), str(tmp_path), str(bad_json), str(yml), str(noname)]
    for arg in cases:
        with pytest.raises(UserError) as e:
            resolve_sweep(arg, sweeps_out=str(tmp_path / "sweeps_out"))
        assert str(e.value) and "\n" not in str(e.value), arg
    # the YAML route finds the recorded sweep
    good = tmp_path / "demo.yaml"
    good.write_text("name: sweep-demo\n")
    rec = resolve_sweep(str(good), sweeps_out=str(store["dir"].parent))
    assert rec["parent_run_id"] == store["parent"] and rec["dir"] == str(store["dir"].resolve())
    # a store that does not exist is refused without creating one
    with pytest.raises(UserError, match="does not exist"):
        from rma3c_ray.orchestration.report import build_report

        build_report(rec, tmp_path / "out", tracking_uri=f"sqlite:///{tmp_path / 'absent.db'}", log=lambda m: None)
    assert not (tmp_path / "absent.db").exists()
    if _cli_has_report():
        from rma3c_ray.cli import main

        assert main(["report", str(tmp_path / "nope")]) == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith("rma3c-ray: error: ") and "\n" not in err
    else:
        with pytest.raises(UserError):
            _run_report(["report", str(tmp_path / "nope")])


def test_chunk_records_merge_into_the_whole_sweeps_report(report, tmp_path, capsys):
    """trials.json carries what a report needs without the MLflow store: the report of the union of chunk
    records (here the sweep's records split by seed, as ``sweep --seeds 0`` and ``--seeds 1,2,3,4`` reports
    would write them) equals the whole sweep's report, cell for cell."""
    from rma3c_ray.cli import main

    whole = json.loads((report["out"] / "trials.json").read_text())
    assert whole["format"] == "rma3c-ray trial records 1" and len(whole["runs"]) == 15
    chunks = []
    for name, keep in (("s0", lambda s: s == 0), ("rest", lambda s: s != 0)):
        part = dict(whole, runs=[r for r in whole["runs"] if keep(r["seed"])],
                    planned=[t for t in whole["planned"] if keep(t["seed"])],
                    missing=[m for m in whole["missing"] if keep(int(m["key"].rsplit("-s", 1)[1]))],
                    missing_tests=[m for m in whole["missing_tests"] if keep(int(m["key"].rsplit("-s", 1)[1]))])
        part["counts"] = dict(whole["counts"], finished_used=len(part["runs"]))
        (tmp_path / name).mkdir()
        (tmp_path / name / "trials.json").write_text(json.dumps(part))
        chunks.append(str(tmp_path / name))  # a report directory names its trials.json
    out = tmp_path / "merged"
    assert main(["report", "--merge", *chunks, "--out", str(out)]) == 0
    assert _read_csv(out / "results.csv") == _read_csv(report["out"] / "results.csv")
    for t in ("table3_test_chistar", "table6_best_response"):
        assert _read_csv(out / f"{t}.csv") == _read_csv(report["out"] / f"{t}.csv")
    md = (out / "report.md").read_text()
    assert "merged from 2 chunk report(s)" in md and "missing or unfinished (not used): **3**" in md
    from rma3c_ray.envs.rollout import idle_returns  # the stand-still reference, computed here independently

    still = json.loads((out / "summary.json").read_text())["stand_still"]["cn (paper rewards)"]
    assert still["mean"] == pytest.approx(idle_returns("cn", episodes=still["episodes"], seed=0).mean())
    assert "## Reference: a team that stands still" in md
    merged = json.loads((out / "trials.json").read_text())
    assert sorted(r["key"] for r in merged["runs"]) == sorted(r["key"] for r in whole["runs"])
    capsys.readouterr()
    # refused in one line: a chunk given twice, chunks of two sweeps, a file that is no trials.json, no --out
    other = tmp_path / "other.json"
    other.write_text(json.dumps(dict(whole, sweep="another")))
    junk = tmp_path / "junk.json"
    junk.write_text('{"runs": []}')
    for argv, needle in (([chunks[0], chunks[0]], "merge each chunk once"),
                         ([chunks[0], str(other)], "chunks of one sweep"),
                         ([str(junk)], "is not a trials.json"), ([str(tmp_path / "absent.json")], "cannot read")):
        assert main(["report", "--merge", *argv, "--out", str(tmp_path / "x")]) == 2
        err = capsys.readouterr().err.strip()
        assert needle in err and "\n" not in err, err
    assert main(["report", "--merge", chunks[0]]) == 2 and "needs --out" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_every_plot_draws_the_random_reference(tmp_path):
    """Each plot kind, drawn from one grid with and without the random policy's return: the line is there with
    it (and absent without, so the check sees the line, not the axes)."""
    from matplotlib.image import imread

    from rma3c_ray.orchestration.report import cells, plots
    from rma3c_ray.orchestration.report.data import TrialResult

    trials = []
    for d in (0.25, 1.0):
        for algo, mode in (("rma3c", "none"), ("maddpg", "noise")):
            for seed in (0, 1, 2):
                x = np.linspace(0, 4000, 50)
                m = {"train/return_last1000": -600 - seed - 20 * d, "test/none/episodes": 200, "test/none/runs": 3}
                for k, base in (("none", -560), ("noise", -600), ("chistar", -650), ("best_response", -900)):
                    m[f"test/{k}/mean"] = base - 7 * seed - 30 * d
                    m[f"test/{k}/std_episodes"] = 120.0
                trials.append(
                    TrialResult(
                        key=f"{algo}{d}{seed}",
                        run_id="r",
                        group="g",
                        algo=algo,
                        task="cn",
                        seed=seed,
                        train_mode=mode,
                        d=d,
                        metrics=m,
                        curve=(x, -700 + 0.03 * x - seed),
                    )
                )
    grid = cells.Grid.build(trials)
    kinds = (plots.training_curves, plots.robustness_bars, plots.budget_plots, plots.robustness_frontier)
    for fn in kinds:
        with_ref = fn(grid, tmp_path / "with", random={"cn": -690.0}) if (tmp_path / "with").mkdir() is None else []
        without = fn(grid, tmp_path / "without", random=None) if (tmp_path / "without").mkdir() is None else []
        assert with_ref and len(with_ref) == len(without), fn.__name__
        for a, b in zip(with_ref, without):
            assert has_reference_line(imread(a)), a.name
            assert not has_reference_line(imread(b)), b.name
        for p in (tmp_path / "with", tmp_path / "without"):
            for f in p.iterdir():
                f.unlink()
            p.rmdir()


def test_vs_random_margins_by_hand():
    """margin = mean - random mean; SE = sqrt((s/sqrt(n))^2 + (sigma/sqrt(N))^2); clearly above: margin > 2 SE."""
    from rma3c_ray.orchestration.report import cells, tables
    from rma3c_ray.orchestration.report.data import TrialResult

    vals = {"maddpg": [-580.0, -600.0, -590.0], "rma3c": [-680.0, -700.0, -660.0]}
    trials = [TrialResult(key=f"{a}{s}", run_id="r", group="g", algo=a, task="cn", seed=s, train_mode="none", d=0.25,
                    metrics={"test/none/mean": v}) for a, vs in vals.items() for s, v in enumerate(vs)]
    rows = tables.vs_random_rows(cells.Grid.build(trials), {"cn": {"mean": -690.0, "std": 150.0, "episodes": 900}})
    by = {r["method"]: r for r in rows}
    assert set(by) == {"MADDPG", "RMA3C"} and {r["evaluation"] for r in rows} == {"none"}
    # MADDPG: mean -590, std 10 (ddof 1) -> SE 10/sqrt(3); random SE 150/30 = 5
    m = by["MADDPG"]
    assert m["margin"] == pytest.approx(100.0) and m["se_seeds"] == pytest.approx(10 / 3 ** 0.5)
    assert m["se_margin"] == pytest.approx((100 / 3 + 25) ** 0.5) and m["clearly_above"]
    # RMA3C: mean -680, std 20 -> SE 20/sqrt(3) = 11.55; margin 10 < 2 x sqrt(133.3 + 25) = 25.2
    r = by["RMA3C"]
    assert r["margin"] == pytest.approx(10.0) and r["se_margin"] == pytest.approx((400 / 3 + 25) ** 0.5)
    assert not r["clearly_above"]
    md = tables.vs_random_md(rows)
    assert "| g | CN | 0.25 | MADDPG | clean | 3 | -590.00 | -690.00 | +100.00 ± 7.64 | **yes** |" in md
    assert tables.vs_random_csv(rows).splitlines()[0].split(",") == tables.VS_RANDOM_HEADER


def check_student_t_intervals(path) -> int:
    """Every cell of a report's results.csv: its interval is mean ± t(0.975, n-1) s / sqrt(n) of the per-seed
    values the same row lists (s: sample std, ddof=1), its mean and std those values'; one seed: "n/a".
    Returns the number of cells with an interval."""
    from scipy.stats import t

    checked = 0
    for row in _read_csv(path):
        vals = np.array([float(v) for v in row["values"].split(";")])
        n = int(row["n"])
        assert vals.size == n == len(row["seeds"].split(";")), row
        assert float(row["mean"]) == pytest.approx(vals.mean(), rel=1e-12)
        if n < 2:
            assert row["ci95_low"] == row["ci95_high"] == "n/a", row
            continue
        half = t.ppf(0.975, n - 1) * vals.std(ddof=1) / math.sqrt(n)
        assert float(row["std_seeds"]) == pytest.approx(vals.std(ddof=1), rel=1e-9)
        assert float(row["ci95_low"]) == pytest.approx(vals.mean() - half, rel=1e-9), row
        assert float(row["ci95_high"]) == pytest.approx(vals.mean() + half, rel=1e-9), row
        checked += 1
    return checked


def test_every_interval_is_student_t_of_the_per_seed_values(store, report):
    """Issue 31: each mean's interval equals mean ± t(0.975, n-1) s / sqrt(n) of the per-seed values in
    results.csv, and those values are the runs' (straight from MLflow), seed by seed."""
    assert check_student_t_intervals(report["out"] / "results.csv") > 10
    df = _independent(store)
    for row in _read_csv(report["out"] / "results.csv"):
        if row["evaluation"] == "worst":
            continue
        metric = "train/return_last1000" if row["evaluation"] == "train" else f"test/{row['evaluation']}/mean"
        g = df[(df["tags.task"] == row["task"]) & (df["method"] == row["method"])].copy()
        g["seed"] = g["tags.seed"].astype(int)
        g = g.sort_values("seed").dropna(subset=[f"metrics.{metric}"])
        assert [float(v) for v in row["values"].split(";")] == pytest.approx(g[f"metrics.{metric}"].tolist())


@pytest.mark.parametrize("sweep", ["robust", "authors"])
def test_committed_merged_reports_have_student_t_intervals(sweep):
    """The committed merged reports (docs/results/*/merged) were rebuilt with the t intervals: checked on the file."""
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "docs" / "results" / sweep / "merged" / "results.csv"
    assert check_student_t_intervals(path) >= 10
