"""Finding a sweep (its ``sweep.json``) and reading its trial runs back from MLflow."""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from rma3c_ray.errors import UserError
from rma3c_ray.orchestration.sweep.spec import EVAL_METRIC_KEY

# test modes as MLflow metric keys (``sweep.spec.EVAL_METRIC_KEY``), in table order; a tag not listed here (a new
# attack) is found in the runs' metrics ``test/<tag>/mean`` and placed after these (``order_tags``)
TEST_MODES = ("none", "noise", "random_vertex", "own", "noise_own", "chistar", "noise_chistar", "chistar_random",
              "mad", "critic", "best_response")
CLEAN = "none"
WORST = "worst"  # the per-seed minimum over a trial's attacks (every test tag but the clean one)
# best response with restarts logs the strongest of R as best_response (each restart's selection mean as
# test/best_response/restart_select_mean_r<K>); runs from before held each restart as best_response_r<K>: inside
# best_response's minimum, never columns of their own
RESTART_RE = re.compile(r"^(?P<base>.+)_r\d+$")
THREAT_DEFAULTS = {"perturb_scope": "all", "d_units": "abs"}  # the paper's threat model: runs from before them
UNKNOWN = "unknown"
TEST_FIELDS = ("mean", "std_episodes", "std_runs", "episodes", "runs")
TRAIN_METRIC = "train/return_last1000"
TRAIN_EPISODES_METRIC = "train/episodes_last1000"
CURVE_Y = "episode_return_mean"
CURVE_X = "episodes_lifetime"
ALGO_LABELS = {"rma3c": "RMA3C", "maddpg": "MADDPG", "m3ddpg": "M3DDPG", "mappo": "MAPPO"}
ALGO_ORDER = ("rma3c", "maddpg", "m3ddpg", "mappo")
MODE_ORDER = ("none", "noise", "chi*", "random chi*")
RMA3C = "RMA3C"


def metric_key(mode: str) -> str:
    """A sweep eval mode's MLflow tag (``test/<tag>/...``): the spec's name, else the mode with '*' -> 'star' and
    '+', '-' -> '_' ("random-vertex" -> "random_vertex"), the rule the spec's names follow."""
    return EVAL_METRIC_KEY.get(mode) or mode.replace("*", "star").replace("+", "_").replace("-", "_")


def is_restart(tag: str) -> bool:
    return RESTART_RE.match(tag) is not None


def order_tags(tags) -> list:
    """Test tags in table order: the known ones (``TEST_MODES``) first, then any other in name order."""
    known = [t for t in TEST_MODES if t in tags]
    return known + sorted(t for t in tags if t not in TEST_MODES)


def one_line(e: BaseException) -> str:
    text = str(e).strip().splitlines()
    return (text[0] if text else type(e).__name__)[:200]


# ---------------------------------------------------------------------------------------------- sweep.json

def load_json(path: Path):
    """A JSON file's content; one-line UserError for a file that cannot be read or is not JSON."""
    try:
        return json.loads(path.read_text())
    except OSError as e:
        raise UserError(f"cannot read {path}: {e.strerror}") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise UserError(f"{path} is not valid JSON: {one_line(e)}") from None


def _read_sweep_json(path: Path) -> dict:
    data = load_json(path)
    if not isinstance(data, dict):
        raise UserError(f"{path} must hold a JSON object (the sweep record), got {type(data).__name__}")
    for key, kind in (("name", str), ("experiment", str), ("parent_run_id", str), ("trials", list)):
        if not isinstance(data.get(key), kind) or (kind is str and not data[key]):
            raise UserError(f"{path} lacks a valid {key!r} ({kind.__name__}); is it a sweep record of rma3c-ray?")
    if "tracking_uri" in data and not isinstance(data["tracking_uri"], str):
        raise UserError(f"{path}: 'tracking_uri' must be a string")
    for i, t in enumerate(data["trials"]):
        if not isinstance(t, dict) or not isinstance(t.get("key"), str):
            raise UserError(f"{path}: trial #{i} must be an object with a string 'key'")
    # a chunk's chi* sources (sweep --train-chi) have no tests and are reported by the chunk that tested them
    data["chi_only"] = [t["key"] for t in data["trials"] if t.get("chi_only")]
    data["trials"] = [t for t in data["trials"] if not t.get("chi_only")]
    return data


def resolve_sweep(arg: str, sweeps_out: str = "sweeps_out") -> dict:
    """The sweep record (``sweep.json``) named by ``arg``, with ``"dir"`` (its directory) added.

    ``arg`` is a sweep output directory, a ``sweep.json`` file, or the sweep YAML file (then only its
    top-level ``name:`` is read and the record is ``<sweeps_out>/<name>/sweep.json``)."""
    if not isinstance(arg, str) or not arg.strip():
        raise UserError("SWEEP must be a sweep output directory or a sweep YAML file")
    p = Path(arg).expanduser()
    if p.is_dir():
        record = p / "sweep.json"
        if not record.is_file():
            raise UserError(f"{arg} is not a sweep output directory (no sweep.json); has the sweep been started?")
    elif p.is_file():
        if p.suffix.lower() == ".json":
            record = p
        else:
            try:
                spec = yaml.safe_load(p.read_text())
            except OSError as e:
                raise UserError(f"cannot read sweep file {arg}: {e.strerror}") from None
            except (yaml.YAMLError, UnicodeDecodeError) as e:
                raise UserError(f"sweep file {arg} is not valid YAML: {one_line(e)}") from None
            name = spec.get("name") if isinstance(spec, dict) else None
            if not isinstance(name, str) or not name.strip() or "/" in name or name in (".", ".."):
                raise UserError(f"sweep file {arg} has no valid top-level 'name:'")
            record = Path(sweeps_out).expanduser() / name / "sweep.json"
            if not record.is_file():
                raise UserError(f"sweep {name!r} has no record at {record}; run the sweep first "
                                f"(or pass --sweeps-out)")
    else:
        raise UserError(f"no such sweep directory or file: {arg}")
    data = _read_sweep_json(record)
    data["dir"] = str(record.resolve().parent)
    return data


# ---------------------------------------------------------------------------------------------- MLflow

@dataclass
class TrialResult:
    """One FINISHED trial run, with the numbers the report uses."""
    key: str
    run_id: str
    group: str
    algo: str
    task: str
    seed: int
    train_mode: str
    d: float
    metrics: dict = field(default_factory=dict)
    curve: tuple | None = None  # (episodes_lifetime array, episode_return_mean array)
    adversary_collapsed: str | None = None  # RMA3C: "iteration N" when its adversary became a constant shift
    perturb_scope: str = THREAT_DEFAULTS["perturb_scope"]  # threat model: which coordinates an attack may move
    d_units: str = THREAT_DEFAULTS["d_units"]  # ... and whether d is absolute or times each coordinate's std
    git_commit: str = UNKNOWN  # the code version the training ran (``runs.tracking.code_version``)
    git_dirty: str = UNKNOWN
    resume_git_commit: str | None = None  # a resume by other code: that code's version
    resume_git_dirty: str | None = None

    @property
    def method(self) -> str:
        return method_label(self.algo, self.train_mode)

    @property
    def row_key(self) -> tuple:
        """(group, task, d, perturb_scope, d_units): trials of different threat models never share a row."""
        return (self.group, self.task, self.d, self.perturb_scope, self.d_units)

    @property
    def code_versions(self) -> list:
        """"<commit>" or "<commit> (dirty)" of its start, and of a resume by other code."""
        out = [_version(self.git_commit, self.git_dirty)]
        if self.resume_git_commit and (self.resume_git_commit, self.resume_git_dirty) != (self.git_commit,
                                                                                         self.git_dirty):
            out.append(_version(self.resume_git_commit, self.resume_git_dirty))
        return out

    def test_tags(self) -> list:
        """Tags of the tests it has (``test/<tag>/mean`` finite), restarts (``<tag>_r<K>``) left out."""
        tags = set()
        for k, v in self.metrics.items():
            parts = k.split("/")
            if len(parts) == 3 and parts[0] == "test" and parts[2] == "mean" and math.isfinite(v):
                tags.add(parts[1])
        return order_tags({t for t in tags if not is_restart(t)})

    def attack_tags(self) -> list:
        return [t for t in self.test_tags() if t != CLEAN]

    def worst(self) -> tuple[float, list] | None:
        """Its worst case: the minimum test mean over its attacks (every test but the clean one), and those
        tags; None without an attack test."""
        tags = self.attack_tags()
        if not tags:
            return None
        return min(self.metrics[f"test/{t}/mean"] for t in tags), tags

    def test(self, mode: str) -> dict | None:
        """The test results under ``mode`` (None if that evaluation was not done)."""
        mean = self.metrics.get(f"test/{mode}/mean")
        if mean is None or not math.isfinite(mean):
            return None
        return {f: self.metrics.get(f"test/{mode}/{f}") for f in TEST_FIELDS}


def _version(commit, dirty) -> str:
    commit = commit or UNKNOWN
    return f"{commit} (dirty)" if dirty == "true" else commit


def mode_kind(train_mode: str) -> str:
    m = (train_mode or "none").lower()
    if m in ("chi*-random", "adversary:random") or m.startswith("adversary:random:"):
        return "random chi*"
    if m.startswith("chi") or m.startswith("adversary"):  # the sweep tags "chi*"; plain train runs "adversary:..."
        return "chi*"
    if m.startswith("noise"):
        return "noise"
    return "none" if m in ("none", "") else m


def method_label(algo: str, train_mode: str, style: str = "ascii") -> str:
    """Method name: algo + training perturbation ('MADDPG w/ N', 'MADDPG w/ chi*'; LaTeX with style='tex')."""
    name = ALGO_LABELS.get(algo, algo.upper())
    kind = mode_kind(train_mode)
    if kind == "none":
        return name
    if style == "tex":
        suffix = {"noise": r"$\mathcal{N}$", "chi*": r"$\chi^*$", "random chi*": r"random $\chi^*$"}.get(kind, kind)
    else:
        suffix = {"noise": "N", "chi*": "chi*"}.get(kind, kind)
    return f"{name} w/ {suffix}"


def method_sort_key(algo: str, train_mode: str) -> tuple:
    kind = mode_kind(train_mode)
    a = ALGO_ORDER.index(algo) if algo in ALGO_ORDER else len(ALGO_ORDER)
    k = MODE_ORDER.index(kind) if kind in MODE_ORDER else len(MODE_ORDER)
    # RMA3C first, then the clean baselines, then w/ N, then w/ chi*
    return (0 if algo == "rma3c" and kind == "none" else 1, k, a, algo, train_mode)


def _check_store(uri: str) -> None:
    if uri.startswith("sqlite:///"):
        path = uri[len("sqlite:///"):]
        if path and path != ":memory:" and not Path(path).is_file():
            raise UserError(f"MLflow store {uri} does not exist (wrong --tracking-uri?)")


def open_client(uri: str):
    # MLflow here, not at the top: the CLI imports this module to build its parser (seconds of start-up)
    from mlflow.tracking import MlflowClient

    _check_store(uri)
    try:
        return MlflowClient(tracking_uri=uri)
    except Exception as e:  # noqa: BLE001
        raise UserError(f"MLflow tracking URI {uri!r} is not usable: {one_line(e)}") from None


def _search_all(client, experiment_ids: list[str], filter_string: str) -> list:
    from mlflow.entities import ViewType  # deferred: MLflow is slow to import

    runs, token = [], None
    while True:
        page = client.search_runs(experiment_ids, filter_string=filter_string, run_view_type=ViewType.ACTIVE_ONLY,
                                  max_results=1000, page_token=token)
        runs.extend(page)
        token = page.token
        if not token:
            return runs


def read_trials(client, sweep: dict, log=print) -> dict:
    """Trial runs of the sweep: {"trials": [TrialResult] (FINISHED, one per key), "parent": Run, "counts": {...},
    "missing": [{"key", "status"}], "experiment_id"}."""
    name = sweep["experiment"]
    try:
        exp = None
        if sweep.get("experiment_id"):
            try:
                exp = client.get_experiment(str(sweep["experiment_id"]))
            except Exception:  # noqa: BLE001 - fall back to the name
                exp = None
        if exp is None or exp.name != name:
            exp = client.get_experiment_by_name(name)
    except Exception as e:  # noqa: BLE001
        raise UserError(f"cannot read MLflow experiment {name!r}: {one_line(e)}") from None
    if exp is None:
        raise UserError(f"MLflow experiment {name!r} not found in the tracking store")
    parent_id = sweep["parent_run_id"]
    try:
        parent = client.get_run(parent_id)
    except Exception:  # noqa: BLE001
        raise UserError(f"parent run {parent_id} of sweep {sweep['name']!r} not found in MLflow") from None
    if parent.data.tags.get("rma3c.role") not in (None, "sweep"):
        raise UserError(f"run {parent_id} is not a sweep's parent run (rma3c.role="
                        f"{parent.data.tags.get('rma3c.role')!r})")
    flt = f"tags.`mlflow.parentRunId` = '{parent_id}' and tags.`rma3c.role` = 'trial'"
    try:
        runs = _search_all(client, [exp.experiment_id], flt)
    except Exception as e:  # noqa: BLE001
        raise UserError(f"cannot search the runs of sweep {sweep['name']!r}: {one_line(e)}") from None
    log(f"reading {len(runs)} trial runs of sweep {sweep['name']!r} (experiment {name!r}) ...")

    spec_trials = {t["key"]: t for t in sweep["trials"]}
    by_key: dict[str, list] = {}
    chi_only = 0
    for r in runs:
        key = r.data.tags.get("trial") or r.info.run_name or r.info.run_id
        if key in sweep.get("chi_only", ()):
            chi_only += 1
        else:
            by_key.setdefault(key, []).append(r)

    trials, missing, skipped, duplicates, missing_tests = [], [], [], 0, []
    for key in list(spec_trials) + sorted(k for k in by_key if k not in spec_trials):
        cands = by_key.get(key, [])
        finished = [r for r in cands if r.info.status == "FINISHED"]
        if not finished:
            status = ",".join(sorted({r.info.status for r in cands})) if cands else "NOT STARTED"
            missing.append({"key": key, "status": status})
            continue
        if len(finished) > 1:
            duplicates += 1
        run = max(finished, key=lambda r: (r.info.end_time or 0, r.info.start_time or 0))
        t = _trial_from_run(run, key, spec_trials.get(key, {}))
        if t is None:
            skipped.append(key)
            missing.append({"key": key, "status": "FINISHED (bad tags)"})
            continue
        trials.append(t)
        # a finished training whose evaluation did not run (or not for every mode) drops out of those test
        # tables: say which, rather than just show a smaller n
        for mode in spec_trials.get(key, {}).get("eval_modes") or ():
            k = metric_key(mode)
            if f"test/{k}/mean" not in run.data.metrics:
                missing_tests.append({"key": key, "mode": mode})
    counts = {"expected": len(spec_trials), "runs_found": len(runs) - chi_only, "chi_only_left_out": chi_only,
              "finished_used": len(trials),
              "tests_missing": len(missing_tests),
              "missing_or_unfinished": len(missing), "extra_not_in_sweep_json": sum(1 for k in by_key
                                                                                     if k not in spec_trials),
              "duplicate_finished": duplicates}
    return {"trials": trials, "parent": parent, "counts": counts, "missing": missing,
            "missing_tests": missing_tests, "experiment_id": exp.experiment_id}


def _trial_from_run(run, key: str, spec: dict) -> TrialResult | None:
    tags = run.data.tags

    def get(name):
        v = tags.get(name)
        return v if v not in (None, "") else spec.get(name)

    try:
        algo = str(get("algo")).lower()
        task = str(get("task")).lower()
        seed = int(get("seed"))
        d = float(get("d")) if get("d") is not None else math.nan
        d = d if math.isfinite(d) else math.nan  # one NaN object: trials without a budget share a row
        train_mode = str(get("train_mode") or "none")
        group = str(get("group") or "default")
    except (TypeError, ValueError):
        return None
    if algo in ("none", "") or task in ("none", ""):
        return None
    metrics = {k: float(v) for k, v in run.data.metrics.items()}
    planned = spec.get("eval_modes")
    # only the sweep's own tests: one logged by hand (``evaluate``, another protocol) is left out
    if planned is not None:
        keep = {metric_key(m) for m in planned}

        def planned_test(tag):
            r = RESTART_RE.match(tag)
            return tag in keep or (r is not None and r["base"] in keep)

        metrics = {k: v for k, v in metrics.items() if not k.startswith("test/") or planned_test(k.split("/")[1])}
    params, settings = run.data.params, spec.get("settings") or {}
    threat = {}
    for name, default in THREAT_DEFAULTS.items():  # a tag, else the run's param, else the sweep's setting
        v = tags.get(name) or params.get(name) or settings.get(name)
        threat[name] = str(v) if v not in (None, "") else default
    return TrialResult(key=key, run_id=run.info.run_id, group=group, algo=algo, task=task, seed=seed,
                 train_mode=train_mode, d=d, metrics=metrics, adversary_collapsed=tags.get("adversary_collapsed"),
                 git_commit=tags.get("git_commit") or UNKNOWN, git_dirty=tags.get("git_dirty") or UNKNOWN,
                 resume_git_commit=tags.get("resume_git_commit"), resume_git_dirty=tags.get("resume_git_dirty"),
                 **threat)


def read_curves(client, trials: list[TrialResult]) -> int:
    """Fill each trial's training curve from the metric histories; returns how many have one."""
    n = 0
    for t in trials:
        try:
            ys = {m.step: m.value for m in client.get_metric_history(t.run_id, CURVE_Y)}
            xs = {m.step: m.value for m in client.get_metric_history(t.run_id, CURVE_X)}
        except Exception:  # noqa: BLE001 - no curve for this run
            continue
        steps = sorted(s for s in ys if s in xs and math.isfinite(ys[s]) and math.isfinite(xs[s]))
        if len(steps) < 2:
            continue
        x = np.array([xs[s] for s in steps], dtype=float)
        y = np.array([ys[s] for s in steps], dtype=float)
        order = np.argsort(x, kind="stable")
        x, y = x[order], y[order]
        # one point per episode count (the last iteration that reached it)
        keep = np.r_[x[1:] != x[:-1], True]
        x, y = x[keep], y[keep]
        if x.size >= 2:
            t.curve = (x, y)
            n += 1
    return n
