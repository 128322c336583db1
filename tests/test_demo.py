"""The README's main job, for real: ``rma3c-ray demo`` (a local Ray cluster, sqlite MLflow), then its runs read
back with MLflow's client, its report checked against numbers computed here from the logged metrics, and the
MLflow UI started by ``rma3c-ray ui`` rendering the runs in headless Chromium (screenshot saved)."""

from __future__ import annotations

import csv
import json
import shutil
from pathlib import Path

import pytest

from conftest import has_reference_line

ROOT = Path(__file__).resolve().parents[1]
ARTIFACTS = ROOT / "test-artifacts"
METHOD = {("rma3c", "none"): "RMA3C", ("maddpg", "noise"): "MADDPG w/ N", ("maddpg", "chi*"): "MADDPG w/ chi*"}


def _runs(demo):
    import mlflow

    mlflow.set_tracking_uri(demo["uri"])
    return mlflow.search_runs(experiment_names=["sweep-demo"])


@pytest.mark.integration
@pytest.mark.slow
def test_demo_sweep_runs_and_links(demo):
    r = demo["proc"]
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    assert "[train]" in r.stdout and "[eval]" in r.stdout and "== report" in r.stdout  # progress throughout
    assert f"rma3c-ray ui --tracking-uri {demo['uri']}" in r.stdout
    from rma3c_ray.orchestration.ui import mlflow_runs_url
    print(f"demo wall time {demo['seconds']:.0f} s")
    df = _runs(demo)
    parent = df[df["tags.rma3c.role"] == "sweep"]
    kids = df[df["tags.rma3c.role"] == "trial"]
    assert len(parent) == 1 and parent["status"].iloc[0] == "FINISHED"
    assert len(kids) == 9 and set(kids["status"]) == {"FINISHED"}
    assert set(kids["tags.mlflow.parentRunId"]) == {parent["run_id"].iloc[0]}
    # the printed page is the flat runs view of this sweep's trials
    url = mlflow_runs_url("http://127.0.0.1:5000", parent["experiment_id"].iloc[0], parent["run_id"].iloc[0])
    assert f"   then its trials: {url}" in r.stdout
    got = sorted(zip(kids["tags.algo"], kids["tags.train_mode"], kids["tags.seed"]))
    want = sorted([("rma3c", "none", str(s)) for s in range(3)] + [("maddpg", m, str(s)) for m in ("noise", "chi*")
                                                                     for s in range(3)])
    assert got == want
    for m in ("none", "noise", "chistar"):
        assert kids[f"metrics.test/{m}/mean"].notna().all()
        assert (kids[f"metrics.test/{m}/runs"] == 3).all()
    assert kids["metrics.train/return_last1000"].notna().all()


def _table(path: Path) -> dict:
    with open(path) as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 1 and rows[0]["task"].lower() == "cn"
    return rows[0]


@pytest.mark.integration
@pytest.mark.slow
def test_demo_report_matches_the_logged_metrics(demo):
    from mlflow.tracking import MlflowClient

    rep = demo["sweep"] / "report"
    df = _runs(demo)
    kids = df[df["tags.rma3c.role"] == "trial"]
    for table, metric in (("table1_train", "metrics.train/return_last1000"),
                          ("table2_test_noise", "metrics.test/noise/mean"),
                          ("table3_test_chistar", "metrics.test/chistar/mean"),
                          ("table4_test_clean", "metrics.test/none/mean")):
        row = _table(rep / f"{table}.csv")
        for (algo, mode), name in METHOD.items():
            vals = kids[(kids["tags.algo"] == algo) & (kids["tags.train_mode"] == mode)][metric].to_numpy()
            assert len(vals) == 3
            assert float(row[f"{name} mean"]) == pytest.approx(vals.mean(), rel=1e-6)
            assert float(row[f"{name} std_seeds"]) == pytest.approx(vals.std(ddof=1), rel=1e-6)
            assert int(row[f"{name} n"]) == 3
    # relative improvement of RMA3C over each baseline, recomputed from the runs
    with open(rep / "stats.csv") as f:
        stats = [s for s in csv.DictReader(f) if s["evaluation"] in ("chistar", "chi*", "test/chistar")]
    assert stats
    chi = kids.set_index(["tags.algo", "tags.train_mode"])["metrics.test/chistar/mean"]
    r_mean = chi.loc[("rma3c", "none")].mean()
    for s in stats:
        algo, mode = next(k for k, v in METHOD.items() if v == s["baseline"])
        b = chi.loc[(algo, mode)].mean()
        assert float(s["improvement_pct"]) == pytest.approx((r_mean - b) / abs(b) * 100, rel=1e-6)
    for png in rep.glob("*.png"):
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    parent_id = json.loads((demo["sweep"] / "sweep.json").read_text())["parent_run_id"]
    logged = {Path(a.path).name for a in MlflowClient(demo["uri"]).list_artifacts(parent_id, "report")}
    assert {"table1_train.csv", "table3_test_chistar.md", "stats.tex", "report.md"} <= logged
    print((rep / "table3_test_chistar.md").read_text())
    # the report puts a random policy's return next to the tables (computed here independently)
    from rma3c_ray.envs.rollout import random_returns

    ref = json.loads((rep / "summary.json").read_text())["random_policy"]["cn (paper rewards)"]
    assert ref["mean"] == pytest.approx(random_returns("cn", episodes=ref["episodes"], seed=0).mean())
    assert "uniformly random policy" in (rep / "report.md").read_text()


@pytest.mark.learning
@pytest.mark.slow
def test_demo_shows_learning(demo):
    """The demo's report shows an algorithm clearly above a uniformly random policy (its margin over more than
    twice the standard error across seeds, combined with the random reference's), recomputed here from the
    logged metrics; every plot draws the random reference line; the demo prints which methods cleared it."""
    from matplotlib.image import imread

    rep = demo["sweep"] / "report"
    ref = json.loads((rep / "summary.json").read_text())["random_policy"]["cn (paper rewards)"]
    kids = _runs(demo)
    kids = kids[kids["tags.rma3c.role"] == "trial"]
    with open(rep / "vs_random.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 6  # 3 methods x (train, clean)
    metric = {"train": "metrics.train/return_last1000", "none": "metrics.test/none/mean"}
    for r in rows:
        algo, mode = next(k for k, v in METHOD.items() if v == r["method"])
        vals = kids[(kids["tags.algo"] == algo) & (kids["tags.train_mode"] == mode)][metric[r["evaluation"]]].to_numpy()
        se = ((vals.std(ddof=1) / len(vals) ** 0.5) ** 2 + ref["std"] ** 2 / ref["episodes"]) ** 0.5
        margin = vals.mean() - ref["mean"]
        assert float(r["margin"]) == pytest.approx(margin, rel=1e-6)
        assert float(r["se_margin"]) == pytest.approx(se, rel=1e-6)
        assert (r["clearly_above"] == "true") == (margin > 2 * se)
    above = sorted(f"{r['method']} ({r['evaluation']})" for r in rows if r["clearly_above"] == "true")
    assert above, rows  # issue #15, point 7: at least one method clearly above random
    assert json.loads(demo["proc"].stdout.strip().splitlines()[-1])["clearly_above_random"] == above
    assert "Compared with a uniformly random policy" in demo["proc"].stdout
    pngs = sorted(rep.glob("*.png"))
    assert pngs
    for png in pngs:
        assert has_reference_line(imread(png)), png.name


@pytest.mark.integration
@pytest.mark.slow
def test_mlflow_ui_shows_the_demo_runs_in_chromium(demo):
    from browser import render

    from rma3c_ray.orchestration.ui import mlflow_runs_url, start_ui, stop_ui

    assert demo["proc"].returncode == 0
    meta = json.loads((demo["sweep"] / "sweep.json").read_text())
    proc, url = start_ui(demo["uri"])
    try:
        shot = demo["dir"] / "demo_mlflow_ui.png"
        dom = render(mlflow_runs_url(url, meta["experiment_id"]), shot)
        assert "sweep-demo" in dom
        kids = [t["key"] for t in meta["trials"]]
        shown = [k for k in kids if k in dom]
        assert shown, "no trial run name in the rendered runs table"
        assert shot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        ARTIFACTS.mkdir(exist_ok=True)
        shutil.copy(shot, ARTIFACTS / shot.name)
    finally:
        stop_ui(proc)
    assert proc.poll() is not None
