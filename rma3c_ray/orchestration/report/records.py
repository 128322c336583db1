"""Trial records (trials.json): a report's trials as plain JSON, what a later report needs without the MLflow
store. Chunks of one sweep (``sweep --seeds``), run on different machines whose stores are gone, merge into the
whole sweep's table: ``report --merge``."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from rma3c_ray.errors import UserError
from rma3c_ray.orchestration.report.data import THREAT_DEFAULTS, UNKNOWN, TrialResult, load_json, one_line

RECORDS_FORMAT = "rma3c-ray trial records 1"
RECORDS_FILE = "trials.json"
_COUNT_KEYS = ("expected", "runs_found", "finished_used", "tests_missing", "missing_or_unfinished",
               "extra_not_in_sweep_json", "duplicate_finished", "chi_only_left_out")


def _finite(x):
    return x if isinstance(x, (int, float)) and math.isfinite(x) else None


def trial_records(sweep: dict, uri: str, data: dict) -> dict:
    """The JSON object of trials.json: the sweep's planned trials, what was missing, one record per used trial."""
    runs = []
    for t in data["trials"]:
        runs.append({"key": t.key, "run_id": t.run_id, "group": t.group, "algo": t.algo, "task": t.task,
                     "seed": t.seed, "train_mode": t.train_mode, "d": _finite(t.d),
                     "metrics": {k: v for k, v in t.metrics.items() if _finite(v) is not None},
                     "curve": [t.curve[0].tolist(), t.curve[1].tolist()] if t.curve is not None else None,
                     "adversary_collapsed": t.adversary_collapsed, "perturb_scope": t.perturb_scope,
                     "d_units": t.d_units, "git_commit": t.git_commit, "git_dirty": t.git_dirty,
                     **({"resume_git_commit": t.resume_git_commit, "resume_git_dirty": t.resume_git_dirty}
                        if t.resume_git_commit else {})})
    return {"format": RECORDS_FORMAT, "sweep": sweep.get("name"), "experiment": sweep.get("experiment"),
            "parent_run_id": sweep.get("parent_run_id"), "tracking_uri": uri, "seeds": sweep.get("seeds"),
            "planned": sweep.get("trials", []), "counts": data["counts"], "missing": data["missing"],
            "missing_tests": data["missing_tests"], "runs": runs}


def _trial_from_record(r: dict, where: str) -> TrialResult:
    try:
        curve = r.get("curve")
        if curve is not None:
            x, y = (np.asarray(v, dtype=float) for v in curve)
            if x.shape != y.shape or x.ndim != 1:
                raise ValueError("curve: x and y differ in length")
            curve = (x, y)
        d = r.get("d")
        return TrialResult(key=str(r["key"]), run_id=str(r["run_id"]), group=str(r["group"]), algo=str(r["algo"]),
                     task=str(r["task"]), seed=int(r["seed"]), train_mode=str(r["train_mode"]),
                     d=math.nan if d is None else float(d),
                     metrics={str(k): float(v) for k, v in (r.get("metrics") or {}).items()}, curve=curve,
                     adversary_collapsed=r.get("adversary_collapsed"),
                     # records from before the threat model and the code version: the paper's, and "unknown"
                     perturb_scope=str(r.get("perturb_scope") or THREAT_DEFAULTS["perturb_scope"]),
                     d_units=str(r.get("d_units") or THREAT_DEFAULTS["d_units"]),
                     git_commit=str(r.get("git_commit") or UNKNOWN), git_dirty=str(r.get("git_dirty") or UNKNOWN),
                     resume_git_commit=r.get("resume_git_commit"), resume_git_dirty=r.get("resume_git_dirty"))
    except (KeyError, TypeError, ValueError) as e:
        raise UserError(f"{where}: a trial record is malformed ({one_line(e)})") from None


def _read_records(path: str) -> dict:
    p = Path(path).expanduser()
    if p.is_dir():
        p = p / RECORDS_FILE
    obj = load_json(p)
    if not isinstance(obj, dict) or obj.get("format") != RECORDS_FORMAT:
        raise UserError(f"{p} is not a {RECORDS_FILE} written by rma3c-ray report (format {RECORDS_FORMAT!r})")
    for key, kind in (("sweep", str), ("planned", list), ("runs", list), ("counts", dict), ("missing", list),
                      ("missing_tests", list)):
        if not isinstance(obj.get(key), kind):
            raise UserError(f"{p}: {key!r} must be a {kind.__name__}")
    obj["path"] = str(p)
    return obj


def merge_records(paths: list[str]) -> tuple[dict, dict]:
    """(sweep record, report data) of the union of several trials.json of one sweep, for ``build_report``'s
    writer. Refused in one line: files of different sweeps, or a trial that two files both hold."""
    if not paths:
        raise UserError("--merge needs at least one trials.json (or a report directory holding one)")
    recs = [_read_records(p) for p in paths]
    names = sorted({r["sweep"] for r in recs})
    if len(names) > 1:
        raise UserError(f"--merge combines chunks of one sweep; these files come from sweeps {', '.join(names)}")
    trials, planned, seen, seen_planned, versions = [], [], {}, set(), {}
    counts = dict.fromkeys(_COUNT_KEYS, 0)
    missing, missing_tests = [], []
    for r in recs:
        for run in r["runs"]:
            t = _trial_from_record(run, r["path"]) if isinstance(run, dict) else None
            if t is None:
                raise UserError(f"{r['path']}: a trial record must be an object")
            if t.key in seen:
                raise UserError(f"trial {t.key} is in both {seen[t.key]} and {r['path']}: merge each chunk once")
            seen[t.key] = r["path"]
            trials.append(t)
            versions.setdefault(r["path"], set()).update(t.code_versions)
        for pt in r["planned"]:
            if isinstance(pt, dict) and isinstance(pt.get("key"), str) and pt["key"] not in seen_planned:
                seen_planned.add(pt["key"])
                planned.append(pt)
        for k in _COUNT_KEYS:
            counts[k] += int(r["counts"].get(k, 0) or 0)
        missing += r["missing"]
        missing_tests += r["missing_tests"]
    done = {t.key for t in trials}
    missing = [m for m in missing if m.get("key") not in done]  # one chunk's missing trial finished in another
    counts["missing_or_unfinished"] = len(missing)
    sweep = {"name": names[0], "experiment": recs[0].get("experiment"), "parent_run_id": None, "trials": planned,
             "merged_from": [r["path"] for r in recs]}
    data = {"trials": trials, "counts": counts, "missing": missing, "missing_tests": missing_tests,
            "experiment_id": None, "sources": [{"path": r["path"], "parent_run_id": r.get("parent_run_id"),
                                                "seeds": r.get("seeds"), "trials": len(r["runs"]),
                                                "code_versions": sorted(versions.get(r["path"], ()))}
                                               for r in recs]}
    return sweep, data


def version_warning(sources: list) -> str | None:
    """One line when merged chunks come from different code versions or from dirty checkouts (naming each
    chunk's), else None. A chunk whose records predate the version field counts as "unknown"."""
    all_versions = {v for s in sources for v in s.get("code_versions") or [UNKNOWN]}
    commits = {v.split(" ")[0] for v in all_versions}
    dirty = any(v.endswith("(dirty)") for v in all_versions)
    if len(commits) <= 1 and not dirty:
        return None
    why = " and ".join(w for w, on in (("different commits", len(commits) > 1), ("dirty checkouts", dirty)) if on)
    named = "; ".join(f"{s['path']}: {', '.join(s.get('code_versions') or [UNKNOWN])}" for s in sources)
    return f"rma3c-ray: warning: the merged chunks come from {why}: {named}"
